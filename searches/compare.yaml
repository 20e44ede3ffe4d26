# The budget of benchmarks/evidence/compare.py (the seed's Table 1 on our world, and the retrain protocol's measurement):
# one agent's whole retrain (aux -> BC -> DAgger -> PPO) in at most 30 minutes on a quiet 2-core CPU, with
# 500-step episodes as in the seed. Stage 1 and the demonstrations follow the calibration run that first
# reached test SPL 0.62 with BC alone (8,192 frames, 700 steps; 1,200 demonstrations over 120 scenes);
# DAgger then trains on the agent's own mistakes, and PPO fine-tunes gently from there.
# Searches are not run from this file; the searched architectures come from `autonav search --config
# searches/quick.yaml` (S) and searches/quick-l.yaml (L).
seed: 0
sim:
  width: 64
  height: 64
encoder:
  space: S
  feature_dim: 256
frames:
  train_scenes: 16
  train_frames: 8192
  val_scenes: 2
  val_frames: 256
  workers: 2
auxiliary:
  iterations: 700
  batch_size: 32
  lr: 0.0005
  checkpoint_every: 100
  log_every: 50
  eval_frames: 256
demos:
  episodes: 1200
  scenes: 120
  val_fraction: 0.1
  action_noise: 0.1
  workers: 2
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
    # DAgger and PPO keep their best policy by validation SPL; on 30 episodes the rounds' differences
    # (0.05-0.1) were inside the noise, so the choice was close to random.
    episodes: 100
    episodes_per_scene: 3
    every: 2000
    ppo_every: 8
    workers: 2
