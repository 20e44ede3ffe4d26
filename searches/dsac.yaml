# The target-driven siamese actor-critic (seed imitating-shortest-paths-dsac; Zhu et al. 2017) on fixed scenes and
# targets: `autonav retrain --agent dsac --arch A.json --config searches/dsac.yaml --out runs/dsac`, then
# `autonav eval --checkpoint runs/dsac/agent.pt --episodes-file runs/dsac/episodes/eval.json.gz --split train`.
# A.json: any RGB-D architecture at 32x32 (`autonav export --baseline --in-channels 4 --image-size 32`).
# The world is THOR-like: 0.5 m steps and 45-degree turns (the seed: 0.5 m and 90; the shortest-path expert loops
# at 90 degrees here), 32x32 views. Sized for one CPU core (see the README for the measured wall time); the
# seed's values are in comments.
seed: 0
sim:
  width: 32
  height: 32
  forward_step: 0.5
  turn_degrees: 45
encoder:
  feature_dim: 128        # the trunk's embedding (seed: ResNet-50's 2048, frozen)
dsac:
  scenes: [0, 8, 10, 5]   # four training scenes (seed: 4 THOR scenes), the smallest of the first eleven
  targets_per_scene: 5    # seed: 5
  task:
    max_steps: 500        # seed: success within 500 steps
    success_distance: 0.3
    min_start_distance: 1.0
    max_start_distance: 4.0   # seed: anywhere in a one-room THOR scene (shortest paths 13-18 steps); ours have
                              # several rooms, so starts lie within 4 m (geodesic) of the target: ~15 steps
  model:
    head: feedforward     # or lstm, the trajectory-aware heads (seed §4.2)
    trunk: trained
    fusion_dim: 256       # seed: 512
    hidden_dim: 128       # seed: 512
  dagger:
    rounds: 12
    demo_episodes: 40
    episodes: 80          # per round, 4 per target
    beta: 0.5
    beta_decay: 0.5
    max_steps: 150
    iterations: 600
    batch_size: 64
    lr: 0.001
    symmetry: false       # true: the seed's symmetry (§5.2), for new targets
  a2c:
    total_steps: 0        # > 0 adds the A2C stage (start: fresh is the A3C baseline, dagger fine-tunes)
    num_envs: 20          # one per scene-target pair, as the seed's threads
    num_steps: 5          # A3C's t_max
  validation:
    episodes_per_target: 2
    eval_episodes_per_target: 10
  temperature: 1.0        # sampled actions (argmax loops where views look alike)
