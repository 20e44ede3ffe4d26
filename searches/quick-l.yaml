# A short Auto-Navigator-L search (7 layers x 9 ops) for a 2-core CPU: the quick world and data with fewer
# Stage 1 and Stage 2 steps than quick.yaml, as an L step costs 2-3x an S step (about 20 minutes quiet).
# Every key mirrors autonav/search/config.py (and autonav/auxiliary/config.py for `auxiliary`);
# omitted keys keep their defaults.
seed: 0
sim:
  width: 64
  height: 64
encoder:
  space: L
  feature_dim: 256
frames:
  train_scenes: 8
  train_frames: 4096
  val_scenes: 2
  val_frames: 256
  workers: 2
auxiliary:
  iterations: 250
  batch_size: 32
  lr: 0.0005
  checkpoint_every: 100
  log_every: 10
  eval_frames: 256
demos:
  episodes: 160
  scenes: 16
  val_fraction: 0.3
  action_noise: 0.1
  workers: 2
search:
  iterations: 250
  warmup_iterations: 60
  arch_every: 1
  arch_lr: 0.03
  chunk_len: 16
  lanes: 8
  hidden_size: 256
  checkpoint_every: 50
  log_every: 10
  eval_random_archs: 20
