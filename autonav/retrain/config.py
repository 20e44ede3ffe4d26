"""Settings of Stage 3 retraining (`autonav retrain`): the ``retrain:`` section of an experiment YAML.

The same ``searches/<name>.yaml`` that ran the search carries these, so a retrain reuses the search's
``sim`` (image size), ``encoder.feature_dim``, ``frames`` and ``auxiliary`` (Stage 1 of the standalone
encoder) and ``demos`` (the shortest-path demonstrations for behavioural cloning); this section adds the
policy, BC, PPO and validation knobs. Every field has a default sized so that ``searches/quick.yaml``
retrains in a few minutes on 2 CPU cores; the seed's values (§4.1) are the defaults where it gives them:
Adam 2.5e-4 with betas (0.5, 0.999), weight decay 1e-3 in PPO (BC trains without it, see
``RetrainBCConfig.weight_decay``), gamma 0.99, GAE tau 0.95,
clip 0.2, 128-step rollouts, 4 epochs.

The top-level ``seed`` of the experiment config (or ``--seed``) fixes every random choice of the retrain;
``ppo.seed`` is overwritten with it, as ``auxiliary.seed`` is in :class:`~autonav.experiment.ExperimentConfig`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from autonav.config import ConfigValueError, bounded, check_bands, check_bounds, seed_field
from autonav.envs.config import RewardConfig
from autonav.episodes import BANDS
from autonav.rl.config import PPOConfig
from autonav.utils.threads import EVAL_ENVS
from autonav.utils.training import TruncatedBPTTConfig

STAGES: tuple[str, ...] = ("aux", "bc", "dagger", "ppo")
"""The stages in order: §3.1's auxiliary pretraining, behavioural cloning and PPO fine-tuning, with DAgger
(Ross et al. 2011) between BC and PPO."""


LR_DECAYS: tuple[str, ...] = ("linear", "constant")
"""Learning-rate schedules of BC and DAgger's retraining (:attr:`RetrainBCConfig.lr_decay`)."""


@dataclass
class RetrainBCConfig(TruncatedBPTTConfig):
    """Stage 2 of the retrain: behavioural cloning of the GRU policy on frozen-encoder features.

    ``iterations``, ``chunk_len``, ``lanes``, ``grad_clip``, ``checkpoint_every`` (``bc/checkpoint.pt``) and
    ``log_every`` come from :class:`~autonav.utils.training.TruncatedBPTTConfig`."""

    lr: float = bounded(2.5e-4, gt=0.0)
    """Adam learning rate (seed §4.1)."""
    lr_decay: str = "linear"
    """``linear``: the learning rate falls linearly from ``lr`` to 0 over ``iterations`` (as CleanRL anneals
    PPO's); ``constant``: ``lr`` throughout. At a constant rate the last iterate is a noisy draw around the
    optimum, and which round or seed happened to stop well decided most of the spread between agents. At
    ``compare.yaml`` (3 seeds, 200 test episodes each, paired; ``benchmarks/evidence/compare.py --out
    runs/nav7 --versus runs/nav6``) the decay moved test SPL after BC from 0.722 to 0.740 (seed 1: 0.685
    to 0.747) and after DAgger from 0.733 to 0.756 (+0.023 ± 0.025). DAgger's
    retraining inherits it, decaying over each round's ``dagger.iterations``."""
    betas: tuple[float, float] = (0.5, 0.999)
    """Adam betas (seed §4.1)."""
    weight_decay: float = bounded(0.0, ge=0.0)
    """Adam's (L2) weight decay. The seed (§4.1) uses 0.001 in both stages; here that held the GRU policy
    far from its demonstrations (seed 0: final BC loss 0.56 against 0.46 without it; the soft labels' own
    entropy is 0.19), and `benchmarks/evidence/compare.py` at ``compare.yaml`` measured test SPL after BC
    0.631 with it and 0.722 without (3 seeds). So BC and DAgger's retraining use none."""
    feature_batch: int = bounded(256, ge=1)
    """Frames per encoder forward when the frozen features are precomputed."""
    prev_action_dropout: float = bounded(0.0, ge=0.0, le=1.0)
    """Probability that a step's previous-action input is replaced by "no previous action" in training
    (a remedy for copycat causal confusion when the policy has that input)."""
    inflection_weighting: bool = False
    """Weight the loss of *inflection* steps (where repeating the last action is not among the expert's
    best, :func:`autonav.policy.is_inflection`) by steps / inflections over the training data
    (Wijmans et al. 2019), so "keep going" steps do not drown the few that decide a path. DAgger's
    retraining inherits it. Off by default: in the one run that tried it (issue 11 note) BC navigated no
    better with it."""
    blocked_weight: float = bounded(10.0, ge=1.0, le=1000.0)
    """Loss weight of *blocked* steps, those after a forward action that did not move the agent
    (:class:`autonav.policy.BlockedWeights`); 1 turns it off. Demonstrations have none, so this acts in
    DAgger's retraining, whose rollouts are the only data with them. At ``compare.yaml``, weight 10 against 1
    changed test SPL after DAgger by +0.008 ± 0.024 (3 seeds, 600 episodes paired;
    ``benchmarks/evidence/compare.py --out runs/nav6 --versus runs/nav5``): not harmful, not shown to help."""

    def __post_init__(self) -> None:
        check_bounds(self)
        if self.lr_decay not in LR_DECAYS:
            raise ConfigValueError("lr_decay", f"expected one of {list(LR_DECAYS)}, got {self.lr_decay!r}")
        if not all(0.0 <= b < 1.0 for b in self.betas):
            raise ConfigValueError("betas", f"expected two values in [0, 1), got {list(self.betas)}")


@dataclass
class RetrainDaggerConfig:
    """DAgger between BC and PPO (:mod:`autonav.retrain.dagger`): rounds of mixture rollouts, expert labels
    at every visited state, aggregation and retraining. The BC trainer's other settings (chunk length,
    lanes, Adam betas, weight decay, clipping) come from ``bc``."""

    rounds: int = bounded(3, ge=1)
    """Collection + retraining rounds."""
    episodes: int = bounded(96, ge=1)
    """``train`` episodes rolled out per round."""
    episodes_per_scene: int = bounded(4, ge=1)
    """Episodes per scene in a round (rounds spread over ``ceil(episodes / episodes_per_scene)`` scenes)."""
    beta: float = bounded(0.5, ge=0.0, le=1.0)
    """beta_1: the expert's share of executed actions in round 1 (0: pure learner rollouts)."""
    beta_decay: float = bounded(0.5, ge=0.0, le=1.0)
    """beta_i = beta * beta_decay ** (i - 1)."""
    iterations: int = bounded(1000, ge=1)
    """Policy updates on the aggregate after each round."""
    max_steps: int = bounded(100, ge=1)
    """Step limit of a DAgger rollout (the task's own limit if that is lower). A learner that fails spends
    hundreds of steps pushing one wall, and those near-identical states then outweigh the rest of the
    aggregate (in one 5-round run, 19 of 192 round-3 episodes held 40% of its steps). The expert's longest
    demonstration at the compare.yaml budget is 97 steps; the issue 11 note has the measurements."""
    lr: float | None = bounded(None, gt=0.0)
    """Adam learning rate of the retraining (None: ``bc.lr``)."""
    workers: int = bounded(2, ge=0)
    """Collection worker processes (one torch thread each; 0 or 1: in the training process)."""
    envs: int = bounded(EVAL_ENVS, ge=0)
    """Envs stepped side by side by the workers, with the learner's batched forward in the training process
    (0: each worker walks whole shards with one env and a batch-1 forward)."""
    groups: int = bounded(1, ge=1)
    """With ``envs > 0``: env groups stepped as a pipeline, one group's forward while the others render
    (:func:`autonav.evaluation.drive_slots`; at most ``workers``)."""
    bands: list[str] = field(default_factory=lambda: list(BANDS))
    """Difficulty bands of the rolled-out episodes."""
    keep: Literal["best", "last"] = "best"
    """Which policy becomes ``dagger/agent.pt``: the best by validation SPL over the rounds (the BC agent,
    validated first, included) or the last round's. Every round still collects with the latest policy.
    Measured: 6 rounds ended far below round 3 on test scenes (SPL 0.40 against 0.68), so "last" is unsafe."""

    def __post_init__(self) -> None:
        check_bounds(self)
        check_bands(self.bands, BANDS)


@dataclass
class RetrainPPOConfig(PPOConfig):
    """Stage 3: recurrent PPO (every :class:`~autonav.rl.PPOConfig` field) plus the run's size and envs."""

    total_steps: int = bounded(16384, ge=1)
    """Environment steps in total over all envs (rounded up to whole rollouts)."""
    # Fine-tuning an imitation policy, not learning from scratch: a smaller step, a smaller trust region and
    # almost no entropy bonus (which would only flatten the imitated action distribution), a critic fitted
    # before the first policy update, and an unclipped value loss (returns of 4-12 against a clip of 0.1).
    lr: float = bounded(1e-4, gt=0.0)  # a field redefined here keeps PPOConfig's bounds only if it repeats them
    """Adam learning rate (PPOConfig's 2.5e-4 is for a policy trained from scratch)."""
    clip_coef: float = bounded(0.1, gt=0.0)
    """Clipping range of the probability ratio."""
    entropy_coef: float = bounded(0.001, ge=0.0)
    """Weight of the entropy bonus."""
    clip_value_loss: bool = False
    """Clip the value update too (off: the critic must be free to reach returns far from its start)."""
    critic_warmup_updates: int = bounded(4, ge=0, integer=True)
    """Value-only rollouts before the first policy update."""
    num_envs: int = bounded(2, ge=1)
    """Parallel PointNav environments (one ``SubprocVecEnv`` worker process each; the seed uses 16)."""
    scenes: int = bounded(0, ge=0)
    """Self-sampled training episodes come from the first this many ``train`` scenes (0: all of them)."""
    episodes_per_scene: int = bounded(10, ge=1)
    """Episodes an env draws in a scene before it builds another (scene builds cost ~0.2 s)."""
    vec_env: Literal["shared", "subproc", "dummy"] = "shared"
    """``shared``: :class:`autonav.envs.vector.SharedMemoryVecEnv` (``env_workers`` processes, several envs each,
    observations in shared memory); ``subproc``: SB3 ``SubprocVecEnv`` (one process per env); ``dummy``: all
    envs in this process."""
    env_workers: int = bounded(2, ge=1)
    """Worker processes of the ``shared`` vector env (at most ``num_envs``); 2 was the best on 2 cores."""
    env_groups: int = bounded(1, ge=1)
    """``shared`` only: split the envs (and workers) into this many vector envs stepped as a pipeline, so
    the learner's encoder forward for one group overlaps the other group's rendering
    (:class:`autonav.rl.RolloutCollector`). At most ``env_workers``; ``num_envs`` must divide by it. 1 is
    the default: at 2 workers x 2 envs (compare.yaml) two groups gained nothing (392 against 392 env
    steps/s), at 2 x 4 about 5 % (``benchmarks/speed/rollout_speed.py --checkpoint``)."""
    keep: Literal["significant", "best", "last"] = "significant"
    """Which PPO agent becomes ``ppo/agent.pt``. ``best``: the best by validation SPL (the starting policy,
    validated before the first update, included); ``significant``: that best only if its SPL gain over the
    starting policy, paired on the same validation episodes, has a 95% CI above 0, else the starting
    policy; ``last``: the last. ``ppo/best`` and ``ppo/last`` hold the other two. Why ``significant`` is the
    default: picking the maximum of five noisy validation means favours a lucky draw. Under ``best`` the
    searched agent's PPO won by 0.027, 0.003 and 0.024 SPL on validation (paired CIs about +-0.06) and
    changed test SPL by -0.020, -0.024 and -0.006; the rule keeps the start there. It is conservative: the
    blind agent's +0.104 +- 0.065 (seed 0) passes and held on test (+0.054), its +0.044 +- 0.074 (seed 1)
    does not, though it held too (+0.056). So PPO never hands on a policy it has not shown to be better."""

    def __post_init__(self) -> None:
        super().__post_init__()  # check_bounds: this class's fields too
        if self.env_groups > min(self.env_workers, self.num_envs) or self.num_envs % self.env_groups:
            raise ConfigValueError("env_groups", f"expected at most env_workers={self.env_workers}, dividing "
                                   f"num_envs={self.num_envs}, got {self.env_groups}")
        if self.num_minibatches > self.num_envs:
            raise ConfigValueError("num_minibatches", f"minibatches hold whole envs, so at most num_envs="
                                   f"{self.num_envs}, got {self.num_minibatches}")
        updates = -(-self.total_steps // (self.num_envs * self.num_steps))
        if self.actor_warmup_updates > updates:
            raise ConfigValueError("actor_warmup_updates", f"{self.actor_warmup_updates} is longer than the run's "
                                   f"{updates} PPO updates (total_steps {self.total_steps} over {self.num_envs} "
                                   f"envs x {self.num_steps} steps)")

    def ppo_config(self, seed: int) -> PPOConfig:
        """The plain :class:`PPOConfig` that :func:`autonav.rl.train_ppo` takes, with the run's seed."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(PPOConfig)}
        return PPOConfig(**{**values, "seed": seed})


@dataclass
class ValidationConfig:
    """Periodic validation during BC and PPO: Success / SPL on a small, fixed set of ``val`` episodes."""

    episodes: int = bounded(30, ge=1)
    """Validation episodes (generated once from ``seed``, the same for every run and every seed)."""
    every: int = bounded(200, ge=1)
    """BC: validate every this many policy updates (and at the end)."""
    ppo_every: int = bounded(32, ge=1)
    """PPO: validate every this many PPO updates (and at the end)."""
    bands: list[str] = field(default_factory=lambda: list(BANDS))
    """Difficulty bands of the validation episodes."""
    episodes_per_scene: int = bounded(3, ge=1)
    """Validation episodes per ``val`` scene: few per scene, so that the score is not one scene's (scene-to-scene
    variance dominates small sets); the defaults spread 30 episodes over 10 scenes."""
    workers: int = bounded(0, ge=0)
    """Worker processes of the validation (0: in the training process)."""
    envs: int = bounded(EVAL_ENVS, ge=0)
    """Envs played side by side, with one batched forward per step (0: one episode at a time per worker)."""
    seed: int = seed_field()
    """Seed of the validation episodes (deliberately not the run's seed, so runs compare on one set)."""

    def __post_init__(self) -> None:
        check_bounds(self)
        check_bands(self.bands, BANDS)


@dataclass
class RetrainConfig:
    """Retraining a fixed architecture: §3.1's protocol (auxiliary -> BC -> PPO) with DAgger between BC and PPO."""

    hidden_size: int = bounded(256, ge=1)
    """GRU state size of the policy (SplitNet uses 256)."""
    feature_source: Literal["map", "projection"] = "map"
    """What the policy reads from the frozen encoder. ``map``: the flattened conv map, so BC, DAgger and
    PPO train the projection (the policy's first layer), as SplitNet does; ``projection``: the encoder's
    own projection f(o_t), trained in Stage 1 by the feature-prediction loss alone (AN-Eq. 8) and frozen."""
    prev_action: bool = False
    """Feed the previous action to the GRU. Off by default: under behavioural cloning it invites copycat
    causal confusion (the blind agent learned to repeat its last turn forever); the seed's actor has none."""
    max_steps: int = bounded(500, ge=1)
    """Episode step limit in PPO, validation and ``autonav eval`` (seed §4.1: 500)."""
    temperature: float = bounded(1.0, ge=0.0, le=10.0)
    """How the agent acts in validation, DAgger collection and evaluation: actions sampled from
    ``softmax(logits / temperature)``; 0 takes the argmax. Sampled by default: an argmax GRU policy facing
    an unchanging frame (pushed against a door jamb) repeats the same action to the step limit, and on
    200 test episodes sampling raised success from 0.58 to 0.83 for the same DAgger agent. PPO trains
    the sampled policy (temperature 1), so that is also what it improves. Recorded in ``agent.pt``, and
    the default of ``autonav eval``."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """AN-Eq. 1: ``d_{t-1} - d_t + slack``, plus ``success_bonus`` on success."""
    aux_iterations: int | None = bounded(None, ge=1)
    """Stage 1 steps of the standalone encoder; None: the search's ``auxiliary.iterations``."""
    bc: RetrainBCConfig = field(default_factory=RetrainBCConfig)
    dagger: RetrainDaggerConfig = field(default_factory=RetrainDaggerConfig)
    ppo: RetrainPPOConfig = field(default_factory=RetrainPPOConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)

    def __post_init__(self) -> None:
        check_bounds(self)


__all__ = ["STAGES", "RetrainBCConfig", "RetrainConfig", "RetrainDaggerConfig", "RetrainPPOConfig",
           "ValidationConfig"]
