# The topological-memory agent on ImageNav (seed topological-memory-navigation §3, supplement §5), sized for
# a 2-core CPU: `autonav retrain --agent topological --arch A.json --config searches/imagenav-topological.yaml`.
# The world, Stage 1 data and F_vis's auxiliary budget are those of searches/compare.yaml, so F_vis can be
# adopted from a compare run (--vis-from runs/compare/runs/<agent>/seed<k>); the seed's values are in comments.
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
topological:
  task:
    max_steps: 150        # seed: 500; a 3-5 m episode takes about 35 actions here
    bands: [medium]       # 3-5 m, the seed's evaluation range
    success_distance: 1.0 # seed §4.1: STOP within 1 m (geodesic) is success (also the default of this kind)
    reward:               # seed: lambda (d_{t-1} - d_t) - 0.01; see TopologicalTaskConfig for the bonus
      success_bonus: 2.5
  memory:
    max_nodes: 100        # supplement / issue default
    threshold: 0.75
  navigation:
    hidden_dim: 128       # seed: 512
    gcn_layers: 3
    heads: 4
  pairs:
    scenes: 16
    triplets: 768
  localization:
    iterations: 300
    batch_size: 32
  demos:
    demos: 64             # supplement: 200 per environment
    scenes: 16
    goals_per_demo: 3
    bands: [medium]
  il:
    iterations: 800
    chunk_len: 16
    lanes: 8
    lr: 0.001
  dagger:                 # rounds on the agent's own multi-goal rollouts, labelled by the expert
    rounds: 2
    demos: 32
    goals_per_demo: 3
    bands: [medium]
    iterations: 400
  ppo:
    total_steps: 2048     # supplement: 10M frames
    num_envs: 2
    num_minibatches: 2
    lr: 0.0001
  stop: policy            # who calls STOP: policy (its own STOP logit) or goal_head (the goal-reached head)
  goal_head:              # trained at the start of il on the demonstrations, label: geodesic < success_distance
    threshold: 0.5        # STOP when its probability exceeds this (with stop: goal_head)
    iterations: 400
  validation:
    episodes: 6
    every: 300
    ppo_every: 8
