"""What the PointNav retrain (:mod:`autonav.retrain.stages`) and the topological agent's
(:mod:`autonav.topological.stages`) share: their run kinds, the agent-kind interface
(:class:`AgentStages`) and the two stage drivers written once for every kind - DAgger
(:func:`run_dagger_stage`) and PPO (:func:`run_ppo_stage`) - and the cached validation episodes and
frozen features.

**The PPO stage** (:func:`run_ppo_stage`): fine-tune the agent a stage before left (``kind.start("ppo")``),
perception frozen, under :func:`autonav.rl.train_ppo`; validate it on the fixed validation episodes every
``validate_every`` updates and after the last, into ``ppo/validation.json`` and TensorBoard ``ppo/tb``;
then save ``ppo/agent.pt`` and copy it to the run's ``agent.pt``. With a ``keep`` rule (``retrain.ppo.keep``)
the starting agent is validated too (update 0), the best validated one is kept in ``ppo/best/agent.pt``
as it appears and the trained one in ``ppo/last/agent.pt``, and ``ppo/agent.pt`` is the one the rule
names: ``last``; ``best`` (highest SPL, earliest on ties); or ``significant``, the best only if its paired
SPL gain over the start has a 95% CI above 0 (``ppo/keep.json``), else the start. Without one the trained
agent is kept.

An agent whose validation would disturb its rollout state (the topological agent: one memory for all
envs) is validated between :func:`train_ppo` calls that each continue the checkpoint up to the next
validation (``validate_in_loop=False``), instead of in ``train_ppo``'s callback; with a decaying learning
rate (``anneal_lr``) the schedule spans the call, so it is then validated at the end only.
"""

from __future__ import annotations

import json
import math
import shutil
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Generic, TypeVar

from autonav.experiment import config_difference
from autonav.metrics import mean_ci95
from autonav.retrain.agent import check_weights
from autonav.retrain.config import RetrainPPOConfig
from autonav.retrain.rounds import mixing_rate
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint, save_checkpoint
from autonav.utils.distributed import barrier, broadcast_object, is_main, on_main
from autonav.utils.json_data import json_safe
from autonav.utils.staged_run import RunKind, StagedRun

T = TypeVar("T")

RETRAIN = RunKind("retrain", noun="retrain", owner="this retrain folder", difference=config_difference,
                  summary="retrain_summary.json", agent_key="agent", default_agent="gru")
"""`autonav retrain`'s folders (the GRU agent)."""
RETRAIN_TOPOLOGICAL = RunKind("retrain-topological", noun="retrain", owner="this retrain folder",
                              difference=config_difference, summary="retrain_summary.json", agent_key="agent",
                              default_agent="gru")
"""`autonav retrain --agent topological`'s folders."""


def summary_files(staged: StagedRun, agent: Path) -> dict[str, Any]:
    """The summary's ``files``: the run's current agent and the stages' TensorBoard folders."""
    return {"agent": str(agent) if agent.is_file() else None,
            "tensorboard": [str(staged.out / s / "tb") for s in staged.names if (staged.out / s / "tb").is_dir()]}


def publish_agent(save: Callable[[Path, T], None], path: Path, agent: T, run_agent: Path) -> None:
    """Rank 0 writes a stage's agent to ``path`` with ``save`` and copies it to the run's ``agent.pt``
    (``run_agent``: the agent after the last stage reached, what `autonav eval` loads); every rank returns
    once it is there. Both agent kinds' stages end this way."""
    if is_main():
        save(path, agent)
        shutil.copyfile(path, run_agent)
    barrier()


def spl_gain(spl: list[float], reference: list[float]) -> dict[str, float]:
    """SPL of an agent minus a reference's, paired on the same validation episodes: mean, 95% CI, its bounds
    (``low``, ``high``) and ``n`` (PPO's ``keep: significant`` rule reads ``low``)."""
    stats = mean_ci95([a - b for a, b in zip(spl, reference, strict=True)])
    return {k: stats[k] for k in ("mean", "ci95", "low", "high", "n")}


def kept_dagger_round(keep: str, rounds: list[dict[str, Any]], start_validation: Path, folder: Path,
                      start_policy: dict[str, Any]) -> tuple[int, dict[str, float], dict[str, Any] | None]:
    """DAgger's keep rule, one for both agent kinds: the round kept, its validation, and the policy state to
    load (None: the last round's, which the agent already holds).

    ``keep="last"``: the last round. ``keep="best"``: of the starting agent (round 0, its validation in
    ``start_validation``) and every round, the one with the highest validation SPL, the earlier on a tie;
    a round's policy is read from ``folder/round_XX/policy.pt``.
    """
    kept, validation = len(rounds), rounds[-1]["validation"]
    if keep != "best":
        return kept, validation, None
    candidates = [(0, json.loads(start_validation.read_text())), *((r["round"], r["validation"]) for r in rounds)]
    kept, validation = max(candidates, key=lambda c: (c[1]["spl"], -c[0]))
    state = start_policy if kept == 0 else load_checkpoint(folder / f"round_{kept:02d}" / "policy.pt")["policy"]
    return kept, validation, state


# -- caches ------------------------------------------------------------------------------------------------
class CachedEpisodes:
    """A run's fixed episode set: made once by ``make``, kept in ``path`` (``val_episodes.json.gz``)."""

    def __init__(self, path: Path, make: Callable[[], list], sim_config: Any) -> None:
        self.path, self.make, self.sim_config = path, make, sim_config
        self._episodes: list | None = None

    def __call__(self) -> list:
        if self._episodes is None:
            from autonav.episodes import load_episodes, save_episodes

            if self.path.is_file():
                self._episodes = load_episodes(self.path, sim_config=self.sim_config)
            else:
                self._episodes = self.make()
                save_episodes(self.path, self._episodes)
        return self._episodes


def cached_by_digest(path: Path, digest: str, read: Callable[[dict[str, Any]], T | None],
                     compute: Callable[[], tuple[T, dict[str, Any]]]) -> T:
    """What ``compute`` returns, kept in ``path`` under ``digest`` (e.g. the frozen encoder's state digest).

    A file with another digest, or that ``read`` cannot use (returns None), is recomputed; ``compute``
    returns the value and the payload saved beside the digest.
    """
    if path.is_file():
        cached = load_checkpoint(path)
        if cached.get("digest") == digest:
            value = read(cached)
            if value is not None:
                return value
    value, payload = compute()
    save_checkpoint(path, {"digest": digest, **payload})
    return value


# -- the agent-kind interface ------------------------------------------------------------------------------
class AgentStages(ABC, Generic[T]):
    """What one agent kind implements so that the shared drivers run its DAgger and PPO stages
    (:func:`run_dagger_stage`, :func:`run_ppo_stage`); ``T`` is its saved record (``.stage``, ``.provenance``).

    A kind writes only what differs: where a stage's starting record comes from and how records are saved,
    loaded and validated; DAgger's data (its rollout and labels) and trainer; PPO's trainee and envs. The
    drivers own the loops, the resume rules and the keep rules (:func:`kept_dagger_round`, ``ppo.keep``).
    """

    out: Path
    """The run folder: stage ``s`` writes ``out/s/agent.pt`` and copies it to ``out/agent.pt``."""
    seed: int
    progress: bool
    dagger_tags: tuple[str, str] = ("val/", "rollouts/")
    """TensorBoard prefixes of a DAgger round's validation means and rollout outcomes."""

    @abstractmethod
    def start(self, stage: str) -> T:
        """The record ``stage`` (``dagger``, ``ppo``) starts from, loaded afresh; a missing stage before it is
        one ConfigError naming it."""

    @abstractmethod
    def save(self, path: Path, record: T) -> None:
        """Write ``record`` to ``path`` (rank 0 only calls it)."""

    @abstractmethod
    def load(self, path: Path) -> T:
        """Read a record :meth:`save` wrote."""

    @abstractmethod
    def validate(self, record: T) -> dict[str, float]:
        """Validation means (``success``, ``spl``, ...) on the run's fixed validation episodes; every rank gets
        the same."""

    @abstractmethod
    def paired_gain(self, record: T, reference: T) -> dict[str, float]:
        """SPL of ``record`` minus ``reference`` on the same validation episodes (:func:`spl_gain`)."""

    def publish(self, stage: str, record: T) -> None:
        """Save ``record`` as ``out/<stage>/agent.pt`` and copy it to the run's ``agent.pt``."""
        publish_agent(self.save, self.out / stage / "agent.pt", record, self.out / "agent.pt")

    # DAgger
    @abstractmethod
    def policy(self, record: T) -> Any:
        """The module DAgger trains (an ``nn.Module``; each round saves and reloads its state)."""

    @abstractmethod
    def demonstrations(self, record: T) -> Any:
        """The imitation stage's demonstrations as the policy reads them (DAgger's first set)."""

    @abstractmethod
    def dagger_round(self, record: T, round_index: int, beta: float, folder: Path, finished: bool) -> Any:
        """Round ``round_index``'s data, collected into ``folder/data`` with ``record`` as the learner of the
        mixture (``beta``: the expert's share) and labelled by the expert, or resumed; ``finished``: the round
        was trained before, so only make sure its data are whole. Returns the round's set."""

    @abstractmethod
    def dagger_train(self, record: T, sets: list[Any], round_index: int, folder: Path) -> dict[str, Any]:
        """Retrain :meth:`policy` on the aggregate of ``sets`` in ``folder/train`` (resuming exactly); the
        round's ``rollouts`` (closed-loop outcome means), ``demonstrations``, ``steps``, ``loss``, ``accuracy``."""

    @abstractmethod
    def dagger_record(self, record: T, rounds: list[dict[str, Any]], kept: int,
                      validation: dict[str, float]) -> T:
        """The DAgger stage's record (its policy already the kept round's), with its provenance."""

    # PPO
    @abstractmethod
    def ppo_trainee(self, record: T) -> Any:
        """What :func:`autonav.rl.train_ppo` trains, sharing the record's policy."""

    @abstractmethod
    def ppo_env(self) -> Any:
        """The training vector env (:func:`vector_env`), or a list of env groups."""

    def ppo_info(self, record: T, started_from: str) -> dict[str, Any]:
        """Provenance entries after PPO, beside ``ppo_updates`` / ``ppo_steps``."""
        return {}

    def before_ppo(self, record: T) -> None:
        """Called before each ``train_ppo`` call (e.g. clearing the agent's memory)."""


def vector_env(fns: list[Callable[[], Any]], ppo: RetrainPPOConfig, groups: int = 1) -> Any:
    """PPO's training envs from ``fns`` as ``ppo.vec_env`` names them (``dummy``, ``subproc``, or the shared-memory
    vector env, in ``groups`` env groups), with threads x processes kept within the cores."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from autonav.envs.vector import make_vec_env, make_vec_env_groups
    from autonav.utils.threads import configure_threads

    if ppo.vec_env == "dummy":
        return DummyVecEnv(fns)
    if ppo.vec_env == "subproc":
        configure_threads(processes=1 + ppo.num_envs)
        return SubprocVecEnv(fns, start_method="spawn")
    workers = min(ppo.env_workers, len(fns))
    configure_threads(processes=1 + workers)  # the learner beside its env workers
    if groups > 1:
        return make_vec_env_groups(fns, workers, groups, start_method="spawn")
    return make_vec_env(fns, num_workers=workers, start_method="spawn")


# -- the DAgger stage --------------------------------------------------------------------------------------
def run_dagger_stage(kind: AgentStages[T], cfg: Any) -> dict[str, Any]:
    """DAgger for any agent kind: rounds from the imitation agent, each collected by the kind
    (:meth:`AgentStages.dagger_round`), trained on the aggregate and validated; the kept round is
    :func:`kept_dagger_round`'s (``cfg.keep``). A finished round (``round_XX/policy.pt``) is reloaded, an
    interrupted one resumes. ``cfg``: the kind's DAgger config (``rounds``, ``beta``, ``beta_decay``, ``keep``).
    Under torchrun rank 0 decides every branch and alone writes."""
    from torch.utils.tensorboard import SummaryWriter

    record, folder = kind.start("dagger"), kind.out / "dagger"
    policy = kind.policy(record)
    sets = [kind.demonstrations(record)]
    start_path = folder / "start_validation.json"
    if cfg.keep == "best" and not broadcast_object(start_path.is_file()):  # the start is a candidate (round 0)
        start = kind.validate(record)
        if is_main():
            atomic_write_json(start_path, json_safe(start))
    start_policy = {k: v.clone() for k, v in policy.state_dict().items()}
    rounds: list[dict[str, Any]] = []
    writer = SummaryWriter(str(folder / "tb")) if is_main() else None
    try:
        for r in range(1, cfg.rounds + 1):
            round_dir, beta = folder / f"round_{r:02d}", mixing_rate(r, cfg.beta, cfg.beta_decay)
            finished = round_dir / "policy.pt"
            if broadcast_object(finished.is_file()):  # rank 0's view: the ranks take the same branch
                state = load_checkpoint(finished)
                check_weights(policy, state["policy"], "policy", str(finished))
                sets.append(kind.dagger_round(record, r, beta, round_dir, finished=True))
                rounds.append(state["summary"])
                continue
            sets.append(kind.dagger_round(record, r, beta, round_dir, finished=False))
            summary = {"round": r, "beta": beta, **kind.dagger_train(record, sets, r, round_dir),
                       "validation": kind.validate(record)}
            rounds.append(summary)
            if writer is not None:  # rank 0
                _log_round(writer, kind.dagger_tags, summary)
                save_checkpoint(finished, {"policy": policy.state_dict(), "summary": json_safe(summary)})
                atomic_write_json(folder / "validation.json", json_safe(rounds))
    finally:
        if writer is not None:
            writer.close()
    barrier()  # the rounds' files are written before any rank reads the kept one
    kept, validation, policy_state = kept_dagger_round(cfg.keep, rounds, start_path, folder, start_policy)
    if policy_state is not None:
        policy.load_state_dict(policy_state)
    kind.publish("dagger", kind.dagger_record(record, rounds, kept, validation))
    return {"rounds": json_safe(rounds), "kept_round": kept, "validation": validation}


def _log_round(writer: Any, tags: tuple[str, str], summary: dict[str, Any]) -> None:
    for name, value in summary["validation"].items():
        writer.add_scalar(f"{tags[0]}{name}", value, summary["round"])
    for name, value in summary["rollouts"].items():
        writer.add_scalar(f"{tags[1]}{name}", value, summary["round"])


# -- the PPO stage -----------------------------------------------------------------------------------------
@dataclass
class PPOOutcome(Generic[T]):
    """What :func:`run_ppo_stage` trained and kept."""

    updates: int
    steps: int
    started_from: str
    validations: list[dict[str, Any]]
    kept: T
    final: dict[str, Any] | None
    """The kept agent's validation."""
    gain: dict[str, Any] | None
    """The paired gain the ``significant`` rule tested, or None."""
    train: dict[str, Any]
    """:func:`train_ppo`'s summary."""

    @property
    def start_validation(self) -> dict[str, Any]:
        return next(v for v in self.validations if int(v["update"]) == 0)

    @property
    def train_window(self) -> dict[str, Any]:
        return {k: self.train.get(k) for k in ("episode_return", "success", "spl")}

    @property
    def last_update(self) -> dict[str, Any]:
        stats = self.train.get("stats", {})
        return {k: stats.get(k) for k in ("approx_kl", "clip_fraction", "explained_variance")}


class _Validations(Generic[T]):
    """PPO's validation history (``ppo/validation.json``): each validated update's means, and with a keep
    rule the best one's agent in ``ppo/best/agent.pt`` as it appears. Rank 0 alone writes."""

    def __init__(self, kind: AgentStages[T], folder: Path, keep: str | None, writer: Any) -> None:
        self.kind, self.folder, self.keep, self.writer = kind, folder, keep, writer
        self.path = folder / "validation.json"
        self.items: list[dict[str, Any]] = on_main(
            lambda: json.loads(self.path.read_text()) if self.path.is_file() else [])

    def has(self, update: int) -> bool:
        return any(int(v["update"]) == update for v in self.items)

    def best(self) -> dict[str, Any]:
        return max(self.items, key=lambda v: (v["spl"], -v["update"]))

    def record(self, record: T, update: int, global_step: int) -> None:
        means = self.kind.validate(record)
        self.items[:] = [v for v in self.items if int(v["update"]) != update]
        self.items.append({"update": update, "global_step": global_step, **means})
        if self.writer is None:  # not rank 0
            return
        for name, value in means.items():
            self.writer.add_scalar(f"val/{name}", value, global_step)
        if self.keep is not None and self.best()["update"] == update:
            self.kind.save(self.folder / "best" / "agent.pt", record)
        atomic_write_json(self.path, json_safe(self.items))


def run_ppo_stage(kind: AgentStages[T], ppo: RetrainPPOConfig, validate_every: int,
                  validate_in_loop: bool = True) -> PPOOutcome[T]:
    """Stage 3 for any agent kind (module docstring); resumes from ``ppo/checkpoints/ppo_last.pt``."""
    from torch.utils.tensorboard import SummaryWriter

    from autonav.rl import train_ppo

    record = kind.start("ppo")
    started_from, record.stage = record.stage, "ppo"
    folder, config = kind.out / "ppo", ppo.ppo_config(kind.seed)
    batch = ppo.num_envs * config.num_steps
    num_updates = math.ceil(ppo.total_steps / batch)
    writer = SummaryWriter(str(folder / "tb")) if is_main() else None  # under torchrun rank 0 alone writes
    validations = _Validations(kind, folder, ppo.keep, writer)
    if ppo.keep is not None and not validations.has(0):
        validations.record(record, 0, 0)  # the start is a candidate: PPO never hands on a worse-validated policy
    trainee, env = kind.ppo_trainee(record), kind.ppo_env()
    train = partial(train_ppo, trainee, env, config, out_dir=folder, resume=True, writer=writer)
    try:
        if validate_in_loop:
            summary = train(num_updates * batch, progress=kind.progress, callback=partial(validations.record, record),
                            callback_every=validate_every)
            if not validations.has(num_updates):  # resumed after the last update
                validations.record(record, num_updates, int(summary["global_step"]))
        else:
            summary = _train_between_validations(kind, record, train, validations, num_updates, batch,
                                                 num_updates if config.anneal_lr else validate_every)
    finally:
        for group in env if isinstance(env, list) else [env]:
            group.close()
        if writer is not None:
            writer.close()
    barrier()  # rank 0's best/ and last/ agents are written before any rank reads them
    info = {"ppo_updates": num_updates, "ppo_steps": num_updates * batch, **kind.ppo_info(record, started_from)}
    kept, final, gain = _kept_ppo_agent(kind, ppo.keep, record, validations, info, num_updates)
    kind.publish("ppo", kept)
    return PPOOutcome(updates=num_updates, steps=num_updates * batch, started_from=started_from,
                      validations=validations.items, kept=kept, final=final, gain=gain, train=summary)


def _train_between_validations(kind: AgentStages[T], record: T, train: Callable[..., dict[str, Any]],
                               validations: _Validations[T], num_updates: int, batch: int,
                               every: int) -> dict[str, Any]:
    """PPO for an agent whose validation would disturb its rollout state: one ``train_ppo`` call up to each
    validation boundary not validated yet (module docstring); ``train_ppo``'s last summary."""
    summary: dict[str, Any] = {}
    for update in sorted({*range(every, num_updates, every), num_updates}):
        if validations.has(update):
            continue
        kind.before_ppo(record)
        summary = train(update * batch, progress=kind.progress)
        validations.record(record, update, update * batch)
    if not summary:  # every boundary was validated before an interruption: load the trained policy back
        kind.before_ppo(record)
        summary = train(num_updates * batch, progress=False)
    return summary


def _kept_ppo_agent(kind: AgentStages[T], keep: str | None, record: T, validations: _Validations[T],
                    info: dict[str, Any], num_updates: int) -> tuple[T, dict[str, Any] | None, dict[str, Any] | None]:
    """PPO's keep rule (module docstring): the agent handed on, its validation and the paired gain tested;
    writes ``ppo/last/agent.pt`` and ``ppo/keep.json``, and the provenance of the kept agent."""
    final = validations.items[-1] if validations.items else None
    if keep is None:
        record.provenance.update({**info, "validation": final})
        return record, final, None
    kept, gain, folder = record, None, kind.out / "ppo"
    record.provenance.update({**info, "ppo_kept_update": num_updates, "validation": final})
    if is_main():
        kind.save(folder / "last" / "agent.pt", record)
    barrier()
    best = validations.best()
    if keep != "last":
        kept, final = kind.load(folder / "best" / "agent.pt"), best
    if keep == "significant" and int(best["update"]) != 0:
        start = kind.start("ppo")
        gain = {**kind.paired_gain(kept, start), "candidate_update": int(best["update"])}
        if not gain["low"] > 0:  # not shown better than where PPO started: hand the start on
            start.stage = "ppo"
            kept, final = start, next(v for v in validations.items if int(v["update"]) == 0)
        if is_main():
            atomic_write_json(folder / "keep.json", json_safe(gain))
    assert final is not None
    kept.provenance.update({**info, "ppo_gain_over_start": gain, "ppo_kept_update": int(final["update"]),
                            "validation": final})
    return kept, final, gain


__all__ = ["RETRAIN", "RETRAIN_TOPOLOGICAL", "AgentStages", "CachedEpisodes", "PPOOutcome", "cached_by_digest",
           "kept_dagger_round", "publish_agent", "run_dagger_stage", "run_ppo_stage", "spl_gain", "summary_files",
           "vector_env"]
