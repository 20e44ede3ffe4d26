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
# The retrain protocol: the compare.yaml settings (500-step episodes, BC, three DAgger rounds, PPO 16k steps)
# on this file's Stage 1 and demonstration budget; Stage 1 (3,000 steps) dominates, about 10 minutes for S,
# so one agent's retrain is sized for at most 30 minutes on a quiet 2-core CPU.
retrain:
  max_steps: 500
  bc:
    iterations: 4000
    lanes: 16
    lr: 0.001
    checkpoint_every: 500
    log_every: 50
  dagger:
    rounds: 3
    episodes: 96
    episodes_per_scene: 4
    iterations: 1000
    workers: 2
  ppo:
    total_steps: 16384
    num_envs: 4
    num_minibatches: 2
    checkpoint_interval: 4
  validation:
    episodes: 30
    episodes_per_scene: 3
    every: 2000
    ppo_every: 8
    workers: 2
