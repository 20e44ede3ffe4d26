# The README's main job: a small Auto-Navigator-S search on the embedded world, <= 10 minutes on 2 CPU cores.
# Every key mirrors autonav/search/config.py (and autonav/auxiliary/config.py for `auxiliary`);
# omitted keys keep their defaults.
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
  iterations: 700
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
  iterations: 700
  warmup_iterations: 150
  arch_every: 1
  arch_lr: 0.03
  chunk_len: 16
  lanes: 8
  hidden_size: 256
  checkpoint_every: 50
  log_every: 10
  eval_random_archs: 20
# The retrain protocol (autonav retrain --config searches/quick.yaml): 500-step episodes as in the seed,
# BC on this file's 160 demonstrations, three DAgger rounds of the agent's own rollouts, then PPO; sized for
# about 20 minutes on a quiet 2-core CPU (stage times measured at the compare.yaml budget: aux 150 s,
# BC 240 s per 4,000 updates, DAgger 400 s, PPO 270 s).
retrain:
  max_steps: 500
  bc:
    iterations: 2000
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
