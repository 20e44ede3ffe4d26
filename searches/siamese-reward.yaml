# The siamese-reward agent (seed siamese-reward-mapless-navigation; issue 30), sized so that a whole retrain
# runs in about a quarter of an hour on one CPU core:
#   autonav retrain --agent siamese-reward --arch A.json --config searches/siamese-reward.yaml --out runs/siamese
# (--arch is the backbone of a network set to `backbone: arch` below; with the seed's networks it is only
# checked, so SplitNet's `autonav export --reference splitnet` at 32x32 serves.) The seed's values are noted.
seed: 0
sim:
  width: 32               # the seed's Q-network: 32 x 32 x 32 = 32768 inputs to its linear layer (Table 3)
  height: 32
  turn_degrees: 30        # a coarse turn, so an epsilon-greedy walk covers a room in a 200-step episode
siamese:
  scnn:
    backbone: seed        # Table 2: conv3x3 16-32, max pool, conv3x3 16-8
    input: rgb
    epochs: 120           # seed: 120
    batch_size: 2         # seed: 2
    lr: 0.0001            # seed: 1e-4
    margin: 1.0
    images:
      images: 89          # seed: 89 images
      scenes: 4
      group_size: 8
      group_radius: 2.0
      yaw_spread: 45
    validation: {images: 48, scenes: 2, split: val}
    labels:
      radius: 1.0         # the same place: within 1 m (geodesic) ...
      min_overlap: 0.4    # ... and each view sees >= 40% of the other's pixels (exact reprojection)
  reward:
    threshold: 0.6        # seed Table 4: the best threshold
    max_reward: 10.0
  dqn:                    # seed Table 1
    gamma: 0.999
    epsilon: 0.6
    lr: 0.0001
    batch_size: 4
    target_update: 10     # seed: 10, read as episodes (of max_steps steps); see DqnConfig.target_update_unit
    steps: 100000
    buffer_size: 10000
    learning_starts: 200
    train_freq: 4
    backbone: seed        # Table 3: conv5x5 16, conv5x5 32, linear -> 3 Q-values
    input: rgb
    eval_epsilon: null    # chosen among eval_epsilons on the validation episodes (best SPL)
    eval_epsilons: [0.0, 0.1, 0.2, 0.3]
    checkpoint_every: 20000
  task:
    min_distance: 1.0     # 1-3 m: a goal in the same room or the next
    max_distance: 3.0
    success_distance: 0.5
    max_steps: 200        # seed Table 1: 200 steps per epoch
    scenes: 16
    episodes: 400
  validation: {episodes: 20, episodes_per_scene: 2}
