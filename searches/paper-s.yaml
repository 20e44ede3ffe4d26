# The seed's settings for Auto-Navigator-S (§4.1), for users with GPUs: 256x256 RGB-D, Adam 5e-4 and
# batch 32 for the auxiliary stage, Adam 2.5e-4 with betas (0.5, 0.999) for the policy, GRU 256.
# The seed trains 200 epochs of auxiliary data and 100M steps; the sizes below are the closest this
# pipeline's units allow (updates, not env steps). Not meant for a CPU.
seed: 0
sim:
  width: 256
  height: 256
encoder:
  space: S
  feature_dim: 512
frames:
  train_scenes: 800
  train_frames: 400000
  val_scenes: 50
  val_frames: 10000
  workers: 16
auxiliary:
  iterations: 2500000
  batch_size: 32
  lr: 0.0005
  checkpoint_every: 5000
  eval_every: 50000
  eval_frames: 2048
demos:
  episodes: 50000
  scenes: 800
  val_fraction: 0.3
  split_by_scene: true
  action_noise: 0.1
  workers: 16
search:
  iterations: 400000
  warmup_iterations: 50000
  chunk_len: 64
  lanes: 32
  hidden_size: 256
  policy_lr: 0.00025
  policy_betas: [0.5, 0.999]
  checkpoint_every: 5000
  log_every: 100
  eval_random_archs: 20
retrain:
  # The seed's 16 PPO envs and a BC batch of 32 lanes, totals over the ranks: they split evenly over
  # 1, 2, 4, 8 or 16 torchrun ranks (2 nodes x 8 GPUs: one env and two lanes per GPU; README "Scaling out").
  bc:
    lanes: 32
  ppo:
    num_envs: 16
    num_minibatches: 1
