# A larger Auto-Navigator-S search for a 2-core CPU (about an hour): more scenes, frames and updates.
seed: 0
sim:
  width: 64
  height: 64
encoder:
  space: S
  feature_dim: 256
frames:
  train_scenes: 40
  train_frames: 20000
  val_scenes: 5
  val_frames: 1024
  workers: 2
auxiliary:
  iterations: 3000
  batch_size: 32
  lr: 0.0005
  checkpoint_every: 250
  eval_every: 1000
  eval_frames: 512
demos:
  episodes: 600
  scenes: 60
  val_fraction: 0.3
  split_by_scene: true
  action_noise: 0.1
  workers: 2
search:
  iterations: 2500
  warmup_iterations: 500
  chunk_len: 32
  lanes: 8
  hidden_size: 256
  checkpoint_every: 100
  log_every: 20
  eval_random_archs: 20
