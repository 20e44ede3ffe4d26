# The tiny experiment of the tests: 32x32 images, a handful of frames, episodes and steps.
# tests/stand_ins.py reads its search sections (TINY_SEARCH), tests/test_retrain.py all of it (TINY),
# and benchmarks/tools/ray_fault.py runs a compare on it.
seed: 3
sim:
  width: 32
  height: 32
encoder:
  space: S
  feature_dim: 32
frames:
  train_scenes: 1
  train_frames: 96
  val_scenes: 1
  val_frames: 32
  workers: 1
auxiliary:
  iterations: 6
  batch_size: 4
  checkpoint_every: 3
  log_every: 3
  eval_frames: 16
  decoder_width: 8
  head_hidden: 16
  progress: false
demos:
  episodes: 6
  scenes: 2
  workers: 1
  max_steps: 60
  bands:
  - easy
retrain:
  hidden_size: 16
  max_steps: 40
  bc:
    iterations: 8
    chunk_len: 8
    lanes: 2
    checkpoint_every: 4
    log_every: 2
  dagger:
    rounds: 2
    episodes: 3
    episodes_per_scene: 3
    iterations: 4
    workers: 0
    bands:
    - easy
  ppo:
    total_steps: 64
    num_envs: 2
    num_steps: 16
    num_epochs: 2
    scenes: 2
  validation:
    episodes: 2
    every: 4
    ppo_every: 1
    bands:
    - easy
