"""What every agent kind's retrain shares: the run kinds, Stage 1, the agent-kind interface
(:class:`AgentStages`), the one stage driver (:class:`StagedRetrain`: aux -> imitation -> DAgger -> PPO
with one keep-best rule, :func:`best_of`), and the DAgger and PPO stages written once for every kind
(:func:`run_dagger_stage`, :func:`run_ppo_stage`), with the cached validation episodes and frozen features.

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

import dataclasses
import json
import math
import shutil
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

import torch
from torch import nn

from autonav.errors import ArchitectureError, ConfigError
from autonav.episodes import generate_episodes
from autonav.experiment import ExperimentConfig, config_difference
from autonav.metrics import mean_ci95
from autonav.policy import IN_CHANNELS
from autonav.retrain.agent import check_weights
from autonav.retrain.config import RetrainPPOConfig
from autonav.retrain.evaluate import headline
from autonav.retrain.rounds import mixing_rate
from autonav.search_space import Architecture, build_encoder, save_architecture
from autonav.sim.simulator import SimConfig
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint, save_checkpoint
from autonav.utils.distributed import barrier, broadcast_object, check_divisible, context, is_main, main_first, on_main
from autonav.utils.json_data import json_safe
from autonav.utils.staged_run import Need, RunKind, Stage, StagedResult, StagedRun

T = TypeVar("T")

RETRAIN = RunKind("retrain", noun="retrain", owner="this retrain folder", difference=config_difference,
                  summary="retrain_summary.json", agent_key="agent", default_agent="gru")
"""`autonav retrain`'s folders (the GRU agent)."""
RETRAIN_TOPOLOGICAL = RunKind("retrain-topological", noun="retrain", owner="this retrain folder",
                              difference=config_difference, summary="retrain_summary.json", agent_key="agent",
                              default_agent="gru")
"""`autonav retrain --agent topological`'s folders."""


@dataclass
class RetrainOutcome:
    """Where a retrain put its results, and the headline numbers."""

    out_dir: Path
    arch_string: str
    params: int
    macs: int
    stages_run: list[str]
    stages_skipped: list[str]
    stage_reached: str | None
    """Last stage whose output exists (``aux``, ``bc`` or ``ppo``), or None."""
    agent_path: Path | None
    """``agent.pt`` if a policy exists yet."""
    validation: dict[str, dict[str, float]] = field(default_factory=dict)
    """Final validation means per stage (``bc``, ``ppo``)."""


def retrain_outcome(staged: StagedRun, arch: Architecture, result: StagedResult, agent: Path,
                    validated: Sequence[str]) -> RetrainOutcome:
    """The outcome of a retrain (any agent kind) from its staged run; ``validated``: stages that validate."""
    summary = result.summary
    validation = {s: summary[s]["validation"] for s in validated
                  if isinstance(summary.get(s), dict) and summary[s].get("validation")}
    return RetrainOutcome(out_dir=staged.out, arch_string=arch.to_string(), params=int(summary["params"]),
                          macs=int(summary["macs"]), stages_run=result.ran, stages_skipped=result.skipped,
                          stage_reached=result.reached, agent_path=agent if agent.is_file() else None,
                          validation=validation)


def retrain_run_info(arch: Architecture, seed: int, blind: bool = False, inherit: Path | None = None) -> dict[str, Any]:
    """What a retrain folder's ``run.json`` records of its run (either kind adds its own keys)."""
    return {"arch_string": arch.to_string(), "image_size": list(arch.image_size), "blind": blind,
            "inherit_supernet": str(inherit) if inherit else None, "seed": seed}


def summary_files(staged: StagedRun, agent: Path) -> dict[str, Any]:
    """The summary's ``files``: the run's current agent and the stages' TensorBoard folders."""
    return {"agent": str(agent) if agent.is_file() else None,
            "tensorboard": [str(staged.out / s / "tb") for s in staged.names if (staged.out / s / "tb").is_dir()]}


def check_architecture(arch: Architecture, sim: SimConfig) -> None:
    """The architecture must take the frames ``sim`` renders: RGB-D at ``sim.height x sim.width``."""
    if arch.in_channels != IN_CHANNELS:
        raise ArchitectureError(f"in_channels: retraining uses RGB-D input ({IN_CHANNELS} channels), "
                                f"the architecture has {arch.in_channels}")
    size = (sim.height, sim.width)
    if tuple(arch.image_size) != size:
        raise ArchitectureError(f"image_size: the architecture is built for {list(arch.image_size)} but the config "
                                f"renders {list(size)} (sim.height, sim.width); export it at that size")


# -- Stage 1, the same for every kind ----------------------------------------------------------------------
def freeze(module: nn.Module) -> nn.Module:
    """``module`` frozen for the stages after it: no gradients, eval mode (no BatchNorm statistics updates)."""
    module.requires_grad_(False)
    return module.eval()


def fresh_encoder(arch: Architecture, feature_dim: int, seed: int) -> nn.Module:
    """A standalone encoder initialised from ``seed`` alone (the global RNG is left as it was)."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return build_encoder(arch, feature_dim)


def stage1_frames(config: ExperimentConfig, data: Path, progress: bool) -> tuple[Path, Path]:
    """Stage 1's ``train`` and ``val`` frame stores in ``data``: collected on rank 0 (the other ranks find
    them complete), reused when complete."""

    def collect() -> tuple[Path, Path]:
        from autonav.auxiliary.collect import collect_frames

        frames, sim = config.frames, config.sim
        size = (sim.height, sim.width)
        train = collect_frames(data / "frames_train", "train", frames.train_scenes, frames.train_frames, size,
                               frames.workers, config.seed, sim_config=sim, progress=progress)
        val = collect_frames(data / "frames_val", "val", frames.val_scenes, frames.val_frames, size, frames.workers,
                             config.seed + 1, sim_config=sim, progress=progress)
        return train, val

    return main_first(collect)


def train_stage1(arch: Architecture, config: ExperimentConfig, data: Path, out: Path, progress: bool) -> dict[str, Any]:
    """Stage 1 of a retrain (any agent kind): ``train_auxiliary`` on a fresh standalone encoder of ``arch``
    over the frames in ``data``, resumed in ``out`` (``RUN/aux``); the stage's summary."""
    from autonav.auxiliary.trainer import train_auxiliary

    train_frames, val_frames = stage1_frames(config, data, progress)
    aux = config.auxiliary
    iterations = config.retrain.aux_iterations or aux.iterations
    aux = dataclasses.replace(aux, seed=config.seed, iterations=iterations, progress=aux.progress and progress)
    encoder = fresh_encoder(arch, config.encoder.feature_dim, config.seed)
    result = train_auxiliary(encoder, aux, train_frames, out, resume=True, eval_data=val_frames)
    last_eval = result.evaluations[-1] if result.evaluations else {}
    return {"iterations": result.iterations, "losses": result.losses,
            "eval": {k: v for k, v in last_eval.items() if isinstance(v, (int, float))}}


def stage1_encoder(arch: Architecture, feature_dim: int, aux: Path, needed_by: str, hint: str = "") -> tuple[nn.Module, str]:
    """The frozen encoder Stage 1 left in ``aux/encoder.pt``, checked against ``arch``, and where it came from;
    a missing file is one ConfigError naming the stage that needs it (``hint`` ends the message)."""
    path = aux / "encoder.pt"
    if not path.is_file():
        raise ConfigError(f"{path}: {needed_by} needs Stage 1's encoder; run --stages aux first{hint}")
    encoder = build_encoder(arch, feature_dim)
    check_weights(encoder, load_checkpoint(path).get("model", {}), f"encoder ({arch.to_string()})", str(path))
    return freeze(encoder), f"stage 1 {path}"


# -- the keep rules ----------------------------------------------------------------------------------------
def best_of(candidates: Sequence[tuple[int, dict[str, Any]]]) -> tuple[int, dict[str, Any]]:
    """The one keep-best rule of every stage: of ``(step, validation)`` candidates (a DAgger round, a PPO
    update; the stage's start is step 0), the highest validation SPL, the earliest step on a tie."""
    return max(candidates, key=lambda c: (c[1]["spl"], -c[0]))


def spl_gain(spl: list[float], reference: list[float]) -> dict[str, float]:
    """SPL of an agent minus a reference's, paired on the same validation episodes: mean, 95% CI, its bounds
    (``low``, ``high``) and ``n`` (PPO's ``keep: significant`` rule reads ``low``)."""
    stats = mean_ci95([a - b for a, b in zip(spl, reference, strict=True)])
    return {k: stats[k] for k in ("mean", "ci95", "low", "high", "n")}


def kept_dagger_round(keep: str, rounds: list[dict[str, Any]], start_validation: Path, folder: Path,
                      start_policy: dict[str, Any]) -> tuple[int, dict[str, float], dict[str, Any] | None]:
    """DAgger's keep rule, one for every agent kind: the round kept, its validation, and the policy state to
    load (None: the last round's, which the agent already holds).

    ``keep="last"``: the last round. ``keep="best"``: :func:`best_of` the starting agent (round 0, its
    validation in ``start_validation``) and every round; a round's policy is read from
    ``folder/round_XX/policy.pt``.
    """
    if keep != "best":
        return len(rounds), rounds[-1]["validation"], None
    kept, validation = best_of([(0, json.loads(start_validation.read_text())),
                                *((r["round"], r["validation"]) for r in rounds)])
    state = start_policy if kept == 0 else load_checkpoint(folder / f"round_{kept:02d}" / "policy.pt")["policy"]
    return kept, validation, state


def publish_agent(save: Callable[[Path, T], None], path: Path, agent: T, run_agent: Path) -> None:
    """Rank 0 writes a stage's agent to ``path`` with ``save`` and copies it to the run's ``agent.pt``
    (``run_agent``: the agent after the last stage reached, what `autonav eval` loads); every rank returns
    once it is there. Every kind's stages end this way."""
    if is_main():
        save(path, agent)
        shutil.copyfile(path, run_agent)
    barrier()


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
    :class:`StagedRetrain` writes most of it once more, for a kind whose stages are aux -> imitation ->
    DAgger -> PPO.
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


# -- the one stage driver ----------------------------------------------------------------------------------
class StagedRetrain(AgentStages[T]):
    """One retrain folder of an agent kind whose stages are aux -> (its own) -> imitation -> DAgger -> PPO:
    the stage declarations, Stage 1, the imitation stage's loop, validation, the starting records, DAgger's
    retraining, PPO's envs and the run itself, written once.

    A kind sets the class attributes and writes what differs (the ``hooks`` below, with
    :class:`AgentStages`' ``save``, ``load``, ``policy``, ``demonstrations``, ``dagger_round`` and
    ``ppo_trainee``): its records, its imitation data and trainer, its validation run, its DAgger rollout.
    """

    section: ClassVar[str]
    """The experiment config's section of the kind (``retrain``, ``topological``): its ``validation``, its
    imitation stage's config (named like the stage), ``dagger`` and ``ppo``."""
    imitation: ClassVar[str]
    """The imitation stage's name (``bc``, ``il``), between Stage 1 and DAgger."""
    imitation_noun: ClassVar[str]
    """How the refusals name its agent (``BC``: "stage dagger starts from the BC agent")."""
    start_why: ClassVar[str] = ""
    """The reason DAgger's and PPO's refusals give for needing the imitation stage (default: "needs stage ...")."""
    imitation_reports: ClassVar[tuple[str, ...]] = ()
    """Keys of the imitation stage's extra provenance its summary repeats."""
    run_kind: ClassVar[RunKind]
    env: ClassVar[Callable[..., Any]]
    """The training env class: ``env(task, "train")``."""
    validate_in_loop: ClassVar[bool] = True
    """:func:`run_ppo_stage`'s argument: whether validation can run inside ``train_ppo``'s loop."""

    def __init__(self, arch: Architecture, config: ExperimentConfig, out_dir: str | Path,
                 data_dir: str | Path | None, progress: bool, task: Any) -> None:
        check_architecture(arch, config.sim)
        self.arch, self.config, self.seed, self.task = arch, config, config.seed, task
        self.out = Path(out_dir)
        self.data = Path(data_dir) if data_dir is not None else self.out / "data"
        self.progress, self.feature_dim = progress, config.encoder.feature_dim
        val = self.settings.validation
        self._val_episodes = CachedEpisodes(self.out / "val_episodes.json.gz", lambda: generate_episodes(
            "val", val.episodes, seed=val.seed, bands=list(val.bands), episodes_per_scene=val.episodes_per_scene,
            sim_config=config.sim), config.sim)

    @property
    def settings(self) -> Any:
        """The kind's config section (:attr:`section`)."""
        return getattr(self.config, self.section)

    # -- hooks a kind writes ---------------------------------------------------------------------------
    @abstractmethod
    def record_at(self, record: T, stage: str, provenance: dict[str, Any]) -> T:
        """``record``'s agent as the record of ``stage``, with ``provenance`` (the run's seed first)."""

    @abstractmethod
    def imitation_start(self) -> tuple[T, Any, dict[str, Any]]:
        """The imitation stage's draft record (frozen perception, fresh policy), its demonstrations as the
        policy reads them, and what its provenance records first (e.g. where the encoder came from)."""

    @abstractmethod
    def imitation_trainer(self, record: T, demos: Any, config: Any, seed: int, folder: Path, writer: Any = None,
                          validate: Callable[[int], dict[str, float]] | None = None, every: int = 0) -> Any:
        """The kind's imitation trainer of ``record``'s policy on ``demos`` in ``folder`` (its ``run(resume)``
        returns ``iterations``, ``loss``, ``accuracy``, ``validations``); DAgger's retraining uses it too."""

    @abstractmethod
    def evaluation(self, record: T, episodes: list) -> Any:
        """``record`` scored on ``episodes`` as it will be evaluated (an :class:`autonav.evaluation.EvalResult`)."""

    @abstractmethod
    def aggregate(self, sets: list[Any]) -> Any:
        """DAgger's ``D <- D u D_i``: the demonstrations and every round's data, as one set."""

    @abstractmethod
    def round_outcomes(self, data: Path) -> dict[str, float]:
        """The closed-loop outcome means of the DAgger round collected in ``data``."""

    def started(self, record: T, stage: str, path: Path) -> T:
        """``record`` (loaded from ``path``) prepared as ``stage``'s start."""
        return record

    def own_stages(self) -> list[Stage]:
        """The kind's stages between Stage 1 and the imitation stage (e.g. the topological ``loc``)."""
        return []

    def imitation_needs(self) -> tuple[Need, ...]:
        """The stages the imitation stage needs (default: Stage 1's encoder)."""
        return (Need("aux"),)

    def summary_head(self) -> dict[str, Any]:
        """What the summary adds beside the architecture (e.g. ``blind``)."""
        return {}

    def write_records(self) -> None:
        """Records a new folder gets beside ``architecture.json``."""

    def check_world(self, stages: Sequence[str]) -> None:
        """One-line refusals, before anything runs, of what the requested ``stages`` cannot do under torchrun."""

    @property
    def run_info(self) -> dict[str, Any]:
        return retrain_run_info(self.arch, self.seed)

    # -- the stages ------------------------------------------------------------------------------------
    def staged_run(self) -> StagedRun:
        """This folder's stages, as :class:`autonav.utils.staged_run.StagedRun` declares them."""
        first, start = self.imitation, Need(self.imitation, self.start_why)
        stages = [
            Stage("aux", self.stage_aux, done="aux/encoder.pt", started=("aux/checkpoint.pt",)),
            *self.own_stages(),
            Stage(first, getattr(self, f"stage_{first}"), done=f"{first}/agent.pt",
                  started=(f"{first}/checkpoint.pt", f"{first}/features.pt"), needs=self.imitation_needs()),
            Stage("dagger", self.stage_dagger, done="dagger/agent.pt", started=("dagger/round_*/collector.pt",),
                  needs=(start,)),
            Stage("ppo", self.stage_ppo, done="ppo/agent.pt", started=("ppo/checkpoints/ppo_last.pt",), needs=(start,)),
        ]
        return StagedRun(self.out, self.run_kind, self.config, self.seed, stages, run_info=self.run_info,
                         encode=json_safe)

    def run(self, stages: Sequence[str], resume: bool) -> RetrainOutcome:
        """Run (or continue) the requested stages of this folder and return where its results are."""
        self.check_world(stages)
        staged, agent = self.staged_run(), self.out / "agent.pt"

        def records() -> None:
            save_architecture(self.arch, self.out / "architecture.json", feature_dim=self.feature_dim)
            self.write_records()

        def header() -> dict[str, Any]:
            record = json.loads((self.out / "architecture.json").read_text())
            return {**self.summary_head(), "arch_string": self.arch.to_string(), "params": record["params"],
                    "macs": record["macs"], "seed": self.seed}

        result = staged.run(stages, resume=resume, on_new=records, header=header,
                            closing=lambda result: {"files": summary_files(staged, agent)})
        return retrain_outcome(staged, self.arch, result, agent, (self.imitation, "dagger", "ppo"))

    def stage_aux(self) -> dict[str, Any]:
        """Stage 1 on the standalone encoder: ``train_auxiliary`` over this run's frames."""
        return train_stage1(self.arch, self.config, self.data, self.out / "aux", self.progress)

    def stage_imitation(self) -> dict[str, Any]:
        """The imitation stage: a fresh policy on the frozen perception, trained on the kind's demonstrations
        and validated every ``validation.every`` updates (``<stage>/validation.json``)."""
        from torch.utils.tensorboard import SummaryWriter

        stage, folder = self.imitation, self.out / self.imitation
        draft, demos, provenance = self.imitation_start()

        def validate(iteration: int) -> dict[str, float]:
            summary = self.validate(draft)
            if is_main():
                atomic_write_json(folder / "validation.json",
                                  json_safe([*trainer.validations, {"iteration": iteration, **summary}]))
            return summary

        writer = SummaryWriter(str(folder / "tb")) if is_main() else None
        try:
            trainer = self.imitation_trainer(draft, demos, getattr(self.settings, stage), self.seed, folder, writer,
                                             validate, self.settings.validation.every)
            result = trainer.run(resume=True)
        finally:
            if writer is not None:
                writer.close()
        steps, last = sum(len(d) for d in demos), result.validations[-1] if result.validations else None
        self.publish(stage, self.record_at(draft, stage, {
            **provenance, f"{stage}_iterations": result.iterations, "demonstrations": len(demos),
            "demonstration_steps": steps, f"{stage}_loss": result.loss, f"{stage}_accuracy": result.accuracy,
            "validation": last}))
        return {"iterations": result.iterations, "loss": result.loss, "accuracy": result.accuracy,
                "demonstrations": len(demos), "steps": steps, **{k: provenance[k] for k in self.imitation_reports},
                "validation": last}

    def stage_dagger(self) -> dict[str, Any]:
        """DAgger rounds from the imitation agent, validating after each (:func:`run_dagger_stage`)."""
        return run_dagger_stage(self, self.settings.dagger)

    def stage_ppo(self) -> dict[str, Any]:
        """PPO fine-tuning from the DAgger (else the imitation) agent, perception frozen
        (:func:`run_ppo_stage`): the start is validated too (update 0), and ``ppo.keep`` says which agent
        is handed on."""
        ppo = self.settings.ppo
        outcome = run_ppo_stage(self, ppo, self.settings.validation.ppo_every, self.validate_in_loop)
        final = outcome.final
        assert final is not None
        return {"updates": outcome.updates, "steps": outcome.steps, "started_from": outcome.started_from,
                "kept": ppo.keep, "kept_update": int(final["update"]), "validation": final,
                "gain_over_start": outcome.gain, "validation_start": outcome.start_validation,
                "train_window": outcome.train_window, "last_update": outcome.last_update}

    # -- what the drivers call -------------------------------------------------------------------------
    def start(self, stage: str) -> T:
        """The record a later stage starts from: DAgger's if that stage is done (PPO only), else the
        imitation stage's."""
        first, dagger = self.out / self.imitation / "agent.pt", self.out / "dagger" / "agent.pt"
        path = dagger if stage == "ppo" and dagger.is_file() else first
        if not path.is_file():
            raise ConfigError(f"{first}: stage {stage} starts from the {self.imitation_noun} agent; "
                              f"run --stages {self.imitation} first")
        return self.started(self.load(path), stage, path)

    def validation_episodes(self) -> list:
        """The fixed ``val`` episodes (generated once, kept in ``val_episodes.json.gz``)."""
        return main_first(self._val_episodes)

    def validate(self, record: T) -> dict[str, float]:
        """Success / SPL / ... means of ``record`` on the validation episodes, acting as it will be evaluated;
        one rank validates and every rank gets its scores."""
        episodes = self.validation_episodes()
        return on_main(lambda: headline(self.evaluation(record, episodes).summary))

    def paired_gain(self, record: T, reference: T) -> dict[str, float]:
        """SPL of ``record`` minus ``reference`` on the same validation episodes: mean, 95% CI (``low``, ``high``)."""
        episodes = self.validation_episodes()
        return on_main(lambda: spl_gain(*[[r.spl for r in self.evaluation(c, episodes).records]
                                          for c in (record, reference)]))

    def dagger_train(self, record: T, sets: list[Any], round_index: int, folder: Path) -> dict[str, Any]:
        dagger, base = self.settings.dagger, getattr(self.settings, self.imitation)
        demos = self.aggregate(sets)
        config = dataclasses.replace(base, iterations=dagger.iterations, lr=dagger.lr or base.lr)
        trainer = self.imitation_trainer(record, demos, config, self.seed + round_index, folder / "train")
        result = trainer.run(resume=True)
        return {"rollouts": self.round_outcomes(folder / "data"), "demonstrations": len(demos),
                "steps": int(sum(len(d) for d in demos)), "loss": result.loss, "accuracy": result.accuracy}

    def dagger_record(self, record: T, rounds: list[dict[str, Any]], kept: int,
                      validation: dict[str, float]) -> T:
        return self.record_at(record, "dagger", {  # type: ignore[attr-defined]
            **record.provenance, "dagger_rounds": self.settings.dagger.rounds, "dagger": json_safe(rounds),
            "dagger_kept_round": kept, "validation": validation})

    def ppo_env(self) -> Any:
        ppo = self.settings.ppo
        task = dataclasses.replace(self.task, num_scenes=ppo.scenes, episodes_per_scene=ppo.episodes_per_scene)
        fns = [partial(self.env, task, "train") for _ in range(rank_envs(ppo.num_envs, ppo.env_groups))]
        return vector_env(fns, ppo, ppo.env_groups)


def rank_envs(num_envs: int, groups: int = 1) -> int:
    """This rank's share of ``ppo.num_envs`` (all of them for one process), in whole env groups."""
    world = context().world_size
    check_divisible("retrain.ppo.num_envs", num_envs, world)
    if (num_envs // world) % groups:
        raise ConfigError(f"retrain.ppo.num_envs = {num_envs} over {world} ranks leaves {num_envs // world} envs per "
                          f"rank, which retrain.ppo.env_groups = {groups} does not divide")
    return num_envs // world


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
        return best_of([(int(v["update"]), v) for v in self.items])[1]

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


__all__ = ["RETRAIN", "RETRAIN_TOPOLOGICAL", "AgentStages", "CachedEpisodes", "PPOOutcome", "RetrainOutcome",
           "StagedRetrain", "best_of", "cached_by_digest", "check_architecture", "freeze", "fresh_encoder",
           "kept_dagger_round", "publish_agent", "rank_envs", "retrain_outcome", "retrain_run_info",
           "run_dagger_stage", "run_ppo_stage", "spl_gain", "stage1_encoder", "stage1_frames", "summary_files",
           "train_stage1", "vector_env"]
