"""The siamese-reward agent (seed ``siamese-reward-mapless-navigation``): image-goal navigation with no
localisation, a DQN rewarded by a Siamese CNN's visual distance between the view and the goal picture.

Modules, lowest first:

* :mod:`~autonav.siamese.config` -- the ``siamese:`` section (no torch);
* :mod:`~autonav.siamese.geometry` -- "the same place" from the simulator's exact geometry (view overlap by
  depth reprojection, geodesic radius);
* :mod:`~autonav.siamese.images` -- the SCNN's image sets, pair labels, balanced pair sampling, the seed's
  Fig. 12 probe set;
* :mod:`~autonav.siamese.episodes` -- short (1-3 m) image-goal episodes;
* :mod:`~autonav.siamese.networks` -- the SCNN (Table 2), the contrastive loss, the Q-network (Table 3), the
  architecture JSON as either's backbone;
* :mod:`~autonav.siamese.scnn` -- the SCNN's training and its measurements (threshold sweep, Spearman rho);
* :mod:`~autonav.siamese.reward` -- the gymnasium wrapper: image-only observation, reward ``1 / d̂``;
* :mod:`~autonav.siamese.dqn` -- stable-baselines3's DQN with the seed's Table 1, trained in resumable chunks;
* :mod:`~autonav.siamese.agent` -- ``agent.pt`` and the epsilon-greedy policy;
* :mod:`~autonav.siamese.evaluate` -- `autonav eval`'s evaluation;
* :mod:`~autonav.siamese.stages` -- `autonav retrain --agent siamese-reward` (stages scnn -> dqn).

Importing the package imports nothing heavy; import the module you need.
"""
