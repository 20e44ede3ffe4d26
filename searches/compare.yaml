# The budget of benchmarks/compare.py (the seed's Table 1 on our world) for a 2-core CPU: the quick search's
# world and data (64x64 RGB-D, 4096 Stage 1 frames, 160 demonstrations) with a shorter retrain, so that
# 6 agents x 3 seeds fit in about an hour and a half; episodes are cut at 200 steps (the seed: 500).
# Searches are not run from this file; the searched architectures come from `autonav search --config searches/quick.yaml` (S) and searches/quick-l.yaml (L).
seed: 0
sim:
  width: 64
  height: 64
encoder:
  space: S
  feature_dim: 256
frames:
  train_scenes: 8
  train_frames: 4096
  val_scenes: 2
  val_frames: 256
  workers: 2
auxiliary:
  iterations: 200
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
retrain:
  max_steps: 200
  bc:
    iterations: 300
    checkpoint_every: 100
  ppo:
    total_steps: 2048
    num_envs: 2
    num_minibatches: 2
    checkpoint_interval: 4
  validation:
    episodes: 6
    every: 300
    ppo_every: 8
