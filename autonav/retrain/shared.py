"""What the PointNav retrain (:mod:`autonav.retrain.stages`) and the topological agent's
(:mod:`autonav.topological.stages`) share: their run kinds, the PPO stage, and the cached validation
episodes and frozen features.

**The PPO stage** (:func:`run_ppo_stage`): fine-tune the agent a stage before left (loaded by ``start``),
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from autonav.experiment import config_difference
from autonav.metrics import mean_ci95
from autonav.retrain.config import RetrainPPOConfig
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint, save_checkpoint
from autonav.utils.distributed import barrier, is_main, on_main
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


# -- the PPO stage -----------------------------------------------------------------------------------------
@dataclass
class PPOStage(Generic[T]):
    """How one agent kind runs Stage 3; ``T`` is its saved record (``.stage``, ``.provenance``)."""

    folder: Path
    """``RUN/ppo``."""
    agent_file: Path
    """``RUN/agent.pt``, which gets a copy of the kept agent."""
    ppo: RetrainPPOConfig
    seed: int
    validate_every: int
    start: Callable[[], T]
    """Load the record PPO starts from (afresh on every call; refusing when the stage before is missing)."""
    trainee: Callable[[T], Any]
    """What :func:`train_ppo` trains (sharing the record's policy)."""
    make_env: Callable[[], Any]
    """The training vector env, or a list of env groups."""
    validate: Callable[[T], dict[str, float]]
    """Validation means (``success``, ``spl``, ...) of a record on the run's validation episodes."""
    save: Callable[[Path, T], None]
    info: Callable[[T, str], dict[str, Any]] = lambda record, started_from: {}
    """Provenance entries after training, beside ``ppo_updates`` / ``ppo_steps`` (record, the stage PPO
    started from)."""
    keep: str | None = None
    """``retrain.ppo.keep`` (``significant`` / ``best`` / ``last``); None: no candidates, the trained agent."""
    load: Callable[[Path], T] | None = None
    """Read a saved candidate (with ``keep``)."""
    paired_gain: Callable[[T, T], dict[str, float]] | None = None
    """SPL of one record minus another on the same episodes: ``mean``, ``ci95``, ``low``, ``high``, ``n``
    (``keep: significant``)."""
    validate_in_loop: bool = True
    """Validate in ``train_ppo``'s callback; False: between ``train_ppo`` calls (module docstring)."""
    before_train: Callable[[T], None] | None = None
    """Called before each ``train_ppo`` call (e.g. clearing the agent's memory)."""
    progress: bool = True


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


def run_ppo_stage(stage: PPOStage[T]) -> PPOOutcome[T]:
    """Stage 3 for any agent kind (module docstring); resumes from ``ppo/checkpoints/ppo_last.pt``."""
    from torch.utils.tensorboard import SummaryWriter

    from autonav.rl import train_ppo

    record = stage.start()
    started_from = record.stage
    record.stage = "ppo"
    ppo = stage.ppo
    config = ppo.ppo_config(stage.seed)
    batch = ppo.num_envs * config.num_steps
    num_updates = math.ceil(ppo.total_steps / batch)
    history = stage.folder / "validation.json"
    validations: list[dict[str, Any]] = on_main(lambda: json.loads(history.read_text()) if history.is_file() else [])
    best_dir, last_dir = stage.folder / "best", stage.folder / "last"
    main = is_main()  # under torchrun rank 0 alone writes; every rank trains and gets the same validations
    writer = SummaryWriter(str(stage.folder / "tb")) if main else None
    save = stage.save if main else (lambda path, record: None)

    def best_validation() -> dict[str, Any]:
        return max(validations, key=lambda v: (v["spl"], -v["update"]))

    def record_validation(update: int, global_step: int) -> None:
        means = stage.validate(record)
        validations[:] = [v for v in validations if int(v["update"]) != update]
        validations.append({"update": update, "global_step": global_step, **means})
        if writer is not None:
            for name, value in means.items():
                writer.add_scalar(f"val/{name}", value, global_step)
        if stage.keep is not None and best_validation()["update"] == update:
            save(best_dir / "agent.pt", record)
        if main:
            atomic_write_json(history, json_safe(validations))

    if stage.keep is not None and not any(int(v["update"]) == 0 for v in validations):
        record_validation(0, 0)  # the start is a candidate: PPO never hands on a worse-validated policy
    trainee = stage.trainee(record)
    env = stage.make_env()
    try:
        if stage.validate_in_loop:
            summary = train_ppo(trainee, env, config, num_updates * batch, stage.folder, resume=True, writer=writer,
                                progress=stage.progress, callback=record_validation,
                                callback_every=stage.validate_every)
            if not any(int(v["update"]) == num_updates for v in validations):  # resumed after the last update
                record_validation(num_updates, int(summary["global_step"]))
        else:
            every = num_updates if config.anneal_lr else stage.validate_every
            done = {int(v["update"]) for v in validations}
            summary = {}
            for update in sorted({*range(every, num_updates, every), num_updates}):
                if update in done:
                    continue
                if stage.before_train is not None:
                    stage.before_train(record)
                summary = train_ppo(trainee, env, config, update * batch, stage.folder, resume=True, writer=writer,
                                    progress=stage.progress)
                record_validation(update, update * batch)
            if not summary:  # every boundary was validated before an interruption: load the trained policy back
                if stage.before_train is not None:
                    stage.before_train(record)
                summary = train_ppo(trainee, env, config, num_updates * batch, stage.folder, resume=True,
                                    writer=writer, progress=False)
    finally:
        for group in env if isinstance(env, list) else [env]:
            group.close()
        if writer is not None:
            writer.close()
    barrier()  # rank 0's best/ and last/ agents are written before any rank reads them

    info = {"ppo_updates": num_updates, "ppo_steps": num_updates * batch, **stage.info(record, started_from)}
    kept, final, gain = record, validations[-1] if validations else None, None
    if stage.keep is not None:
        assert stage.load is not None
        record.provenance.update({**info, "ppo_kept_update": num_updates, "validation": validations[-1]})
        save(last_dir / "agent.pt", record)
        barrier()
        best = best_validation()
        if stage.keep != "last":
            kept, final = stage.load(best_dir / "agent.pt"), best
        if stage.keep == "significant" and int(best["update"]) != 0:
            assert stage.paired_gain is not None
            start = stage.start()
            gain = stage.paired_gain(kept, start)
            gain["candidate_update"] = int(best["update"])
            if not gain["low"] > 0:  # not shown better than where PPO started: hand the start on
                start.stage = "ppo"
                kept, final = start, next(v for v in validations if int(v["update"]) == 0)
            if main:
                atomic_write_json(stage.folder / "keep.json", json_safe(gain))
        info["ppo_gain_over_start"] = gain
        assert final is not None
        kept.provenance.update({**info, "ppo_kept_update": int(final["update"]), "validation": final})
    else:
        kept.provenance.update({**info, "validation": final})
    publish_agent(stage.save, stage.folder / "agent.pt", kept, stage.agent_file)
    return PPOOutcome(updates=num_updates, steps=num_updates * batch, started_from=started_from,
                      validations=validations, kept=kept, final=final, gain=gain, train=summary)


__all__ = ["RETRAIN", "RETRAIN_TOPOLOGICAL", "CachedEpisodes", "PPOOutcome", "PPOStage", "cached_by_digest",
           "kept_dagger_round", "publish_agent", "run_ppo_stage", "spl_gain", "summary_files"]
