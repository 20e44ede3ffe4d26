"""`autonav retrain` end to end: seed §3.1's protocol, with DAgger between BC and PPO, for one fixed architecture.

1. ``aux``: the standalone encoder on the auxiliary tasks (AN-Eq. 4-10) over frames from ``collect_frames``;
2. ``bc``: the GRU policy by behavioural cloning of shortest paths, encoder frozen (features precomputed);
3. ``dagger``: rounds of DAgger (:mod:`autonav.retrain.dagger`): the policy's own rollouts labelled by the
   expert, aggregated with the demonstrations, the policy retrained on them;
4. ``ppo``: the policy fine-tuned with recurrent PPO on AN-Eq. 1's reward, encoder still frozen, from the
   DAgger agent (or the BC agent when there was no DAgger stage).

Each stage writes its files under ``out_dir``, and a later stage reads an earlier one's output from
there, so ``--stages`` can run a subset (``aux,bc`` today, ``ppo`` tomorrow)::

    out_dir/
      config.yaml, run.json       the resolved experiment config and the run's flags (architecture, blind, ...)
      architecture.json           the architecture being retrained
      val_episodes.json.gz        the fixed validation episodes
      data/frames_train, frames_val, demos   Stage data (or under --data-dir, shareable between runs)
      aux/                        train_auxiliary's checkpoint.pt, encoder.pt, heads.pt, tb/, eval/
      bc/                         checkpoint.pt, features.pt (frozen features), validation.json, tb/, agent.pt
      dagger/                     round_XX/ (collector.pt, data/, train/, policy.pt), validation.json, tb/, agent.pt
      ppo/                        checkpoints/ppo_last.pt, validation.json, tb/, best/agent.pt, last/agent.pt,
                                  agent.pt (the one ``ppo.keep`` names)
      agent.pt                    the agent after the last stage reached (what `autonav eval` loads)
      retrain_summary.json        headline numbers and where everything is

A stage whose output exists is complete; one with only a checkpoint was interrupted. Without ``resume`` both
are errors (nothing is silently redone or overwritten); with it, complete stages are skipped and an
interrupted one continues from its checkpoint (BC resumes exactly; PPO as :func:`autonav.rl.train_ppo`
documents: same weights and optimiser, fresh episodes). :meth:`Retrain.staged_run` declares the stages to
:mod:`autonav.utils.staged_run`, which applies these rules; the PPO stage is
:func:`autonav.retrain.shared.run_ppo_stage`, shared with the topological agent.

**Under torchrun** (``torchrun --nproc-per-node K autonav retrain ...``; :mod:`autonav.utils.distributed`)
every rank runs every stage. Rank 0 alone collects the frames and demonstrations, generates the validation
episodes, caches the features and validates (its scores are handed to all, so every rank keeps the same
agent); the training is data-parallel (Stage 1's pairs, BC's lanes, each DAgger round's shards and its BC,
PPO's envs: ``retrain.ppo.num_envs`` is the total over the ranks) and rank 0 alone writes. Every rank
resumes from the same files.

Options: ``blind`` feeds the encoder zeros (the control agent; no Stage 1), and ``inherit_supernet`` takes
the encoder's weights from a search run's supernet (``RUN/stage1/encoder.pt``) instead of Stage 1.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from autonav.config import to_dict
from autonav.errors import ArchitectureError, ConfigError
from autonav.experiment import ExperimentConfig
from autonav.policy import IN_CHANNELS, RGBD, RecurrentPolicy
from autonav.policy.demos import DemoSet
from autonav.retrain.agent import (
    TrainedAgent,
    check_weights,
    frozen_view,
    load_agent,
    new_policy,
    save_agent,
    state_digest,
    view_dim,
)
from autonav.retrain.bc import BCTrainer, encode_demonstrations
from autonav.retrain.config import STAGES, RetrainConfig
from autonav.retrain.evaluate import (
    evaluate_agent,
    headline,
    make_episodes,
    task_config,
)
from autonav.retrain.shared import (
    RETRAIN,
    AgentStages,
    CachedEpisodes,
    cached_by_digest,
    publish_agent,
    run_dagger_stage,
    run_ppo_stage,
    spl_gain,
    summary_files,
    vector_env,
)
from autonav.search_space import (
    Architecture,
    build_encoder,
    build_supernet,
    save_architecture,
)
from autonav.sim.simulator import SimConfig
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint
from autonav.utils.distributed import broadcast_object, check_divisible, context, is_main, main_first, on_main
from autonav.utils.json_data import json_plain, json_safe
from autonav.utils.staged_run import Need, Stage, StagedResult, StagedRun, parse_stage_names

ACTION_EMBED_DIM = 32  # width of the previous-action embedding when ``retrain.prev_action`` is on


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


def parse_stages(text: str | None, blind: bool = False, inherit: bool = False) -> list[str]:
    """``"aux,bc,dagger,ppo"`` -> the stages in protocol order; None: all that apply (no aux if blind / inheriting)."""
    excluded = ({"aux": "--stages: a --blind agent has no Stage 1 (its encoder sees zeros); leave out aux"} if blind
                else {"aux": "--stages: --inherit-supernet replaces Stage 1; leave out aux"} if inherit else {})
    return parse_stage_names(text, STAGES, excluded=excluded)


def check_architecture(arch: Architecture, sim: SimConfig) -> None:
    """The architecture must take the frames ``sim`` renders: RGB-D at ``sim.height x sim.width``."""
    if arch.in_channels != IN_CHANNELS:
        raise ArchitectureError(f"in_channels: retraining uses RGB-D input ({IN_CHANNELS} channels), "
                                f"the architecture has {arch.in_channels}")
    size = (sim.height, sim.width)
    if tuple(arch.image_size) != size:
        raise ArchitectureError(f"image_size: the architecture is built for {list(arch.image_size)} but the config "
                                f"renders {list(size)} (sim.height, sim.width); export it at that size")


class _Layout:
    """Paths of one retrain folder (module docstring)."""

    def __init__(self, out: Path, data_dir: Path | None) -> None:
        self.out = out
        self.data = data_dir if data_dir is not None else out / "data"
        self.aux, self.bc, self.dagger, self.ppo = out / "aux", out / "bc", out / "dagger", out / "ppo"
        self.agent = out / "agent.pt"


def fresh_encoder(arch: Architecture, feature_dim: int, seed: int) -> nn.Module:
    """A standalone encoder initialised from ``seed`` alone (the global RNG is left as it was)."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return build_encoder(arch, feature_dim)


def fresh_policy(encoder: nn.Module, retrain: RetrainConfig, seed: int) -> RecurrentPolicy:
    """The GRU policy Stage 2 starts from, sized for what it reads of ``encoder`` (weights from ``seed``)."""
    return new_policy(view_dim(encoder, retrain.feature_source), retrain.hidden_size, seed,
                      action_embed_dim=ACTION_EMBED_DIM if retrain.prev_action else 0)


def make_agent(arch: Architecture, config: ExperimentConfig, encoder: nn.Module, policy: RecurrentPolicy, *,
               blind: bool, stage: str, provenance: dict[str, Any]) -> TrainedAgent:
    """A retrain's agent at ``stage``: its encoder and policy with the config and provenance ``agent.pt`` keeps."""
    return TrainedAgent(arch=arch, feature_dim=config.encoder.feature_dim, encoder=encoder, policy=policy,
                        channels=RGBD, blind=blind, stage=stage, config=json_plain(to_dict(config)),
                        provenance={"seed": config.seed, **provenance},
                        feature_source=config.retrain.feature_source)


def _freeze(encoder: nn.Module) -> nn.Module:
    encoder.requires_grad_(False)
    return encoder.eval()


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
    """Stage 1 of a retrain (either agent kind): ``train_auxiliary`` on a fresh standalone encoder of ``arch``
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
    return _freeze(encoder), f"stage 1 {path}"


def retrain_run_info(arch: Architecture, seed: int, blind: bool = False, inherit: Path | None = None) -> dict[str, Any]:
    """What a retrain folder's ``run.json`` records of its run (either kind adds its own keys)."""
    return {"arch_string": arch.to_string(), "image_size": list(arch.image_size), "blind": blind,
            "inherit_supernet": str(inherit) if inherit else None, "seed": seed}


class Retrain(AgentStages[TrainedAgent]):
    """One retrain folder and its stages (see the module docstring); :func:`run_retrain` drives it."""

    def __init__(self, arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *, blind: bool = False,
                 inherit_supernet: str | Path | None = None, data_dir: str | Path | None = None,
                 progress: bool = True) -> None:
        check_architecture(arch, config.sim)
        if blind and inherit_supernet is not None:
            raise ConfigError("--blind and --inherit-supernet exclude each other (a blind agent ignores its encoder)")
        self.arch, self.config, self.seed = arch, config, config.seed
        self.blind = blind
        self.inherit = Path(inherit_supernet) if inherit_supernet is not None else None
        self.layout = _Layout(Path(out_dir), Path(data_dir) if data_dir is not None else None)
        self.out = self.layout.out
        self.progress = progress
        self.feature_dim = config.encoder.feature_dim
        self.task = task_config(config.sim, config.retrain)
        val = config.retrain.validation
        self._val_episodes = CachedEpisodes(self.layout.out / "val_episodes.json.gz", lambda: make_episodes(
            "val", val.episodes, val.seed, config.sim, val.bands, val.episodes_per_scene), config.sim)

    def check_world(self, stages: Sequence[str]) -> None:
        """Under torchrun, the batches of the requested stages must split evenly over the ranks: one-line
        refusals before anything runs (a single process accepts everything)."""
        world = context().world_size
        if world == 1:
            return
        retrain = self.config.retrain
        if "aux" in stages:
            check_divisible("auxiliary.batch_size", self.config.auxiliary.batch_size, world)
        if "bc" in stages or "dagger" in stages:
            check_divisible("retrain.bc.lanes", retrain.bc.lanes, world)
        if "ppo" in stages:
            local = rank_envs(retrain.ppo.num_envs, retrain.ppo.env_groups)
            if retrain.ppo.num_minibatches > local:
                raise ConfigError(f"retrain.ppo.num_minibatches = {retrain.ppo.num_minibatches} is more than the "
                                  f"{local} envs of each of {world} ranks (minibatches hold whole envs); lower it or "
                                  "raise retrain.ppo.num_envs")

    @property
    def run_info(self) -> dict[str, Any]:
        return retrain_run_info(self.arch, self.seed, self.blind, self.inherit)

    def staged_run(self) -> StagedRun:
        """This folder's stages, as :class:`autonav.utils.staged_run.StagedRun` declares them."""
        bc_agent = Need("bc", "starts from the BC agent")
        encoder = () if self.blind or self.inherit is not None else (
            Need("aux", "needs Stage 1's encoder", " (or pass --inherit-supernet RUN_DIR)"),)
        stages = [
            Stage("aux", self.stage_aux, done="aux/encoder.pt", started=("aux/checkpoint.pt",)),
            Stage("bc", self.stage_bc, done="bc/agent.pt", started=("bc/checkpoint.pt", "bc/features.pt"),
                  needs=encoder),
            Stage("dagger", self.stage_dagger, done="dagger/agent.pt", started=("dagger/round_*/collector.pt",),
                  needs=(bc_agent,)),
            Stage("ppo", self.stage_ppo, done="ppo/agent.pt", started=("ppo/checkpoints/ppo_last.pt",),
                  needs=(bc_agent,)),
        ]
        assert [s.name for s in stages] == list(STAGES)
        return StagedRun(self.layout.out, RETRAIN, self.config, self.seed, stages, run_info=self.run_info,
                         encode=json_safe)

    # -- stage 1 ---------------------------------------------------------------------------------------
    def _frames(self) -> tuple[Path, Path]:
        return stage1_frames(self.config, self.layout.data, self.progress)

    def stage_aux(self) -> dict[str, Any]:
        """Stage 1 on the standalone encoder: ``train_auxiliary`` over this run's frames."""
        return train_stage1(self.arch, self.config, self.layout.data, self.layout.aux, self.progress)

    # -- the frozen encoder -----------------------------------------------------------------------------
    def frozen_encoder(self) -> tuple[nn.Module, str]:
        """The encoder Stages 2-3 look through, and where its weights came from."""
        if self.blind:
            return _freeze(fresh_encoder(self.arch, self.feature_dim, self.seed)), "blind (random init, zero input)"
        if self.inherit is not None:
            path = self.inherit / "stage1" / "encoder.pt"
            state = load_checkpoint(path)
            few_shot = any(k.startswith("subnets.") for k in state.get("model", {}))  # a few-shot search's supernet
            supernet = build_supernet(self.arch.space, self.arch.in_channels, self.feature_dim, self.arch.image_size,
                                      few_shot=few_shot)
            check_weights(supernet, state.get("model", {}), "supernet", str(path))
            return _freeze(supernet.extract(self.arch)), f"supernet {path}"
        return stage1_encoder(self.arch, self.feature_dim, self.layout.aux, "stage bc",
                              " (or pass --inherit-supernet RUN_DIR)")

    # -- validation -------------------------------------------------------------------------------------
    def validation_episodes(self) -> list:
        """The fixed ``val`` episodes (generated once, kept in ``val_episodes.json.gz``)."""
        return main_first(self._val_episodes)

    def validate(self, agent: TrainedAgent) -> dict[str, float]:
        """Success / SPL / ... means of ``agent`` on the validation episodes, acting as it will be evaluated
        (``retrain.temperature``; the sampled actions are seeded per episode, so this is reproducible)."""
        val = self.config.retrain.validation
        episodes = self.validation_episodes()
        return on_main(lambda: headline(evaluate_agent(  # one rank validates; every rank gets its scores
            agent, episodes, self.task, temperature=self.config.retrain.temperature, workers=val.workers,
            envs=val.envs, split="val").summary))

    def paired_gain(self, agent: TrainedAgent, reference: TrainedAgent) -> dict[str, float]:
        """SPL of ``agent`` minus ``reference`` on the same validation episodes: mean, 95% CI (``low``, ``high``)."""
        val, temperature = self.config.retrain.validation, self.config.retrain.temperature
        episodes = self.validation_episodes()

        def gain() -> dict[str, float]:
            spl = [[r.spl for r in evaluate_agent(a, episodes, self.task, temperature=temperature,
                                                  workers=val.workers, envs=val.envs, split="val").records]
                   for a in (agent, reference)]
            return spl_gain(*spl)

        return on_main(gain)

    def _agent(self, encoder: nn.Module, policy: Any, stage: str, provenance: dict[str, Any]) -> TrainedAgent:
        return make_agent(self.arch, self.config, encoder, policy, blind=self.blind, stage=stage,
                          provenance=provenance)

    # -- stage 2 ---------------------------------------------------------------------------------------
    def _demos(self) -> Path:
        """The demonstration store of this run's data folder (collected, or reused when complete)."""
        from autonav.policy.demos import collect_demonstrations

        d = self.config.demos
        return main_first(lambda: collect_demonstrations(
            self.layout.data / "demos", num_episodes=d.episodes, num_scenes=d.scenes, sim=self.config.sim,
            seed=self.seed, bands=d.bands, action_noise=d.action_noise, max_steps=d.max_steps, workers=d.workers,
            progress=self.progress))

    def collect_data(self) -> Path:
        """Collect the stage data into the data folder (the frames unless blind or inheriting, and the
        demonstrations) exactly as the stages would, and return the folder.

        For runs sharing one ``data_dir`` in parallel (benchmarks/evidence/compare.py ``--ray``): the collections
        have no lock, so one job collects first and the runs then find the data complete and reuse it.
        """
        if not self.blind and self.inherit is None:
            self._frames()
        self._demos()
        return self.layout.data

    def _features(self, view: nn.Module) -> DemoSet:
        """Frozen features of every demonstration, computed once and cached in ``bc/features.pt``."""
        from autonav.policy import Demonstration
        from autonav.policy.demos import load_demonstrations

        def read(cached: dict[str, Any]) -> DemoSet:
            demos = [Demonstration(**{k: v.numpy() for k, v in d.items()}) for d in cached["demos"]]
            return DemoSet(demos, cached["scenes"].numpy())

        def compute() -> tuple[DemoSet, dict[str, Any]]:
            store = self._demos()
            features = encode_demonstrations(view, load_demonstrations(store), self.config.retrain.bc.feature_batch)
            return features, {"scenes": torch.from_numpy(features.scenes), "demos": [
                {k: torch.from_numpy(np.asarray(getattr(demo, k))) for k in ("observation", "goal", "action", "label")}
                for demo in features.demos]}

        digest = f"{state_digest(view)}/{self.config.retrain.feature_source}/blind={self.blind}"
        return main_first(lambda: cached_by_digest(self.layout.bc / "features.pt", digest, read, compute))

    def stage_bc(self) -> dict[str, Any]:
        """Stage 2: behavioural cloning of a fresh GRU policy on the frozen encoder's features."""
        from torch.utils.tensorboard import SummaryWriter

        encoder, source = self.frozen_encoder()
        retrain = self.config.retrain
        view = frozen_view(encoder, self.blind, retrain.feature_source)
        demos = self._features(view)
        policy = fresh_policy(encoder, retrain, self.seed)
        draft = self._agent(encoder, policy, "bc", {})

        def validate(iteration: int) -> dict[str, float]:
            summary = self.validate(draft)
            if is_main():
                atomic_write_json(self.layout.bc / "validation.json",
                                  json_safe([*trainer.validations, {"iteration": iteration, **summary}]))
            return summary

        writer = SummaryWriter(str(self.layout.bc / "tb")) if is_main() else None
        try:
            trainer = BCTrainer(policy, demos, retrain.bc, self.seed, self.layout.bc, writer, validate,
                                retrain.validation.every, self.progress)
            result = trainer.run(resume=True)
        finally:
            if writer is not None:
                writer.close()
        steps = int(sum(len(d) for d in demos.demos))
        agent = self._agent(encoder, policy, "bc", {
            "encoder_source": source, "encoder_digest": state_digest(encoder), "bc_iterations": result.iterations,
            "demonstrations": len(demos), "demonstration_steps": steps, "bc_loss": result.loss,
            "bc_accuracy": result.accuracy, "validation": result.validations[-1] if result.validations else None})
        self._save_agent(self.layout.bc / "agent.pt", agent)
        return {"iterations": result.iterations, "loss": result.loss, "accuracy": result.accuracy,
                "demonstrations": len(demos), "steps": steps, "encoder_source": source,
                "validation": result.validations[-1] if result.validations else None}

    # -- the agent-kind interface (:class:`autonav.retrain.shared.AgentStages`) ------------------------
    def _save_agent(self, path: Path, agent: TrainedAgent) -> None:
        """Rank 0 writes a stage's agent and copies it to ``agent.pt``; every rank returns once it is there."""
        publish_agent(save_agent, path, agent, self.layout.agent)

    def save(self, path: Path, record: TrainedAgent) -> None:
        save_agent(path, record)

    def load(self, path: Path) -> TrainedAgent:
        return load_agent(path)

    def start(self, stage: str) -> TrainedAgent:
        """The agent a later stage starts from: DAgger's if that stage is done (PPO only), else BC's."""
        dagger_path, bc_path = self.layout.dagger / "agent.pt", self.layout.bc / "agent.pt"
        path = dagger_path if stage == "ppo" and dagger_path.is_file() else bc_path
        if not path.is_file():
            raise ConfigError(f"{bc_path}: stage {stage} starts from the BC agent; run --stages bc first")
        agent = load_agent(path)
        if agent.arch.ops != self.arch.ops or agent.blind != self.blind:
            raise ConfigError(f"{path}: holds another architecture or blind flag than this run; use another --out")
        _freeze(agent.encoder)
        agent.config = json_plain(to_dict(self.config))  # what this stage runs under (e.g. its retrain.temperature)
        return agent

    # -- DAgger (:func:`autonav.retrain.shared.run_dagger_stage`; rollouts in :mod:`autonav.retrain.dagger`)
    def stage_dagger(self) -> dict[str, Any]:
        """DAgger rounds from the BC agent, validating after each round."""
        return run_dagger_stage(self, self.config.retrain.dagger)

    def policy(self, record: TrainedAgent) -> nn.Module:
        return record.policy

    def demonstrations(self, record: TrainedAgent) -> DemoSet:
        return self._features(record.view)

    def dagger_round(self, record: TrainedAgent, round_index: int, beta: float, folder: Path,
                     finished: bool) -> DemoSet:
        """The round's episodes walked by the mixture in PointNav envs, labelled by the shortest-path expert."""
        from autonav.retrain import dagger

        cfg, temperature = self.config.retrain.dagger, self.config.retrain.temperature
        spec = dagger.RoundSpec(round_index, cfg.episodes, cfg.episodes_per_scene, tuple(cfg.bands), beta, self.seed,
                                cfg.workers, temperature, cfg.envs, cfg.groups)
        # Rollouts end at dagger.max_steps (Ross et al. roll out T steps; our T is shorter than the task's limit)
        task = dagger.task_fields(dataclasses.replace(self.task, max_steps=min(cfg.max_steps, self.task.max_steps)))
        data, collector = folder / "data", folder / "collector.pt"
        if finished:
            if not broadcast_object(dagger.round_ready(data)):  # deleted or torn since
                dagger.recollect_round(data, spec, collector, task, self.config.sim)
        else:
            digest = on_main(lambda: dagger.save_collector(collector, record))
            bar = _ShardBar(f"dagger round {round_index}", self.progress)
            try:
                dagger.collect_round(data, spec, collector, digest, task, self.config.sim, progress=bar.update)
            finally:
                bar.close()
        return dagger.load_round(data)

    def dagger_train(self, record: TrainedAgent, sets: list[Any], round_index: int, folder: Path) -> dict[str, Any]:
        from autonav.retrain import dagger

        retrain = self.config.retrain
        aggregate = dagger.concat(sets)
        bc_cfg = dataclasses.replace(retrain.bc, iterations=retrain.dagger.iterations,
                                     lr=retrain.dagger.lr or retrain.bc.lr)
        result = BCTrainer(record.policy, aggregate, bc_cfg, self.seed + round_index, folder / "train", writer=None,
                           progress=self.progress).run(resume=True)
        return {"rollouts": dagger.round_outcomes(folder / "data"), "demonstrations": len(aggregate),
                "steps": int(sum(len(d) for d in aggregate.demos)), "loss": result.loss, "accuracy": result.accuracy}

    def dagger_record(self, record: TrainedAgent, rounds: list[dict[str, Any]], kept: int,
                      validation: dict[str, float]) -> TrainedAgent:
        record.stage = "dagger"
        record.provenance.update({"dagger_rounds": self.config.retrain.dagger.rounds, "dagger": json_safe(rounds),
                                  "dagger_kept_round": kept, "validation": validation})
        return record

    # -- stage 3 (:func:`autonav.retrain.shared.run_ppo_stage`) ----------------------------------------
    def ppo_env(self) -> Any:
        from autonav.envs import PointNavEnv

        ppo = self.config.retrain.ppo
        cfg = dataclasses.replace(self.task, num_scenes=ppo.scenes, episodes_per_scene=ppo.episodes_per_scene)
        fns = [partial(PointNavEnv, cfg, "train") for _ in range(rank_envs(ppo.num_envs, ppo.env_groups))]
        return vector_env(fns, ppo, ppo.env_groups)

    def ppo_trainee(self, record: TrainedAgent) -> Any:
        from autonav.policy import Agent

        return Agent(record.view, record.policy, record.channels, freeze_encoder=True)

    def ppo_info(self, record: TrainedAgent, started_from: str) -> dict[str, Any]:
        return {"ppo_started_from": started_from, "encoder_digest_after_ppo": state_digest(record.encoder)}

    def stage_ppo(self) -> dict[str, Any]:
        """Stage 3: PPO fine-tuning from the DAgger (or BC) agent, encoder frozen, validated in a callback
        under ``retrain.ppo.keep``. The starting policy is validated too (update 0), so ``ppo.keep: best``
        never hands on a policy that validated worse than the one PPO started from.
        """
        retrain = self.config.retrain
        outcome = run_ppo_stage(self, retrain.ppo, retrain.validation.ppo_every)
        final = outcome.final
        assert final is not None
        return {"updates": outcome.updates, "steps": outcome.steps, "started_from": outcome.started_from,
                "kept": retrain.ppo.keep, "kept_update": int(final["update"]), "validation": final,
                "gain_over_start": outcome.gain, "validation_start": outcome.start_validation,
                "train_window": outcome.train_window, "last_update": outcome.last_update}

def rank_envs(num_envs: int, groups: int = 1) -> int:
    """This rank's share of ``retrain.ppo.num_envs`` (all of them for one process), in whole env groups."""
    world = context().world_size
    check_divisible("retrain.ppo.num_envs", num_envs, world)
    if (num_envs // world) % groups:
        raise ConfigError(f"retrain.ppo.num_envs = {num_envs} over {world} ranks leaves {num_envs // world} envs per "
                          f"rank, which retrain.ppo.env_groups = {groups} does not divide")
    return num_envs // world


class _ShardBar:
    """A tqdm bar over shards fed by ``update(done, total)`` callbacks."""

    def __init__(self, desc: str, enabled: bool) -> None:
        self.desc, self.enabled, self.bar = desc, enabled, None

    def update(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc=self.desc, unit="shard", leave=False)
        else:
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_retrain(
    arch: Architecture,
    config: ExperimentConfig,
    out_dir: str | Path,
    *,
    stages: Sequence[str] | None = None,
    blind: bool = False,
    inherit_supernet: str | Path | None = None,
    data_dir: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> RetrainOutcome:
    """Run (or continue) the requested stages of a retrain and return where its results are."""
    stages = list(stages) if stages is not None else parse_stages(None, blind, inherit_supernet is not None)
    run = Retrain(arch, config, out_dir, blind=blind, inherit_supernet=inherit_supernet, data_dir=data_dir,
                  progress=progress)
    run.check_world(stages)
    staged = run.staged_run()
    out = run.layout.out
    result = staged.run(stages, resume=resume,
                        on_new=lambda: save_architecture(arch, out / "architecture.json",
                                                         feature_dim=config.encoder.feature_dim),
                        header=lambda: {**_complexity(out, arch), "blind": blind, "seed": run.seed},
                        closing=lambda result: {"files": summary_files(staged, run.layout.agent)})
    return retrain_outcome(staged, arch, result, run.layout.agent, ("bc", "dagger", "ppo"))


def _complexity(out: Path, arch: Architecture) -> dict[str, Any]:
    """The summary's head: the architecture and its size from ``architecture.json``."""
    record = json.loads((out / "architecture.json").read_text())
    return {"arch_string": arch.to_string(), "params": record["params"], "macs": record["macs"]}


def retrain_outcome(staged: StagedRun, arch: Architecture, result: StagedResult, agent: Path,
                    validated: Sequence[str]) -> RetrainOutcome:
    """The outcome of a retrain (either agent) from its staged run; ``validated``: stages that validate."""
    summary = result.summary
    validation = {s: summary[s]["validation"] for s in validated
                  if isinstance(summary.get(s), dict) and summary[s].get("validation")}
    return RetrainOutcome(out_dir=staged.out, arch_string=arch.to_string(), params=int(summary["params"]),
                          macs=int(summary["macs"]), stages_run=result.ran, stages_skipped=result.skipped,
                          stage_reached=result.reached, agent_path=agent if agent.is_file() else None,
                          validation=validation)


__all__ = ["Retrain", "RetrainOutcome", "check_architecture", "fresh_encoder", "fresh_policy", "make_agent",
           "parse_stages", "retrain_outcome", "retrain_run_info", "run_retrain", "stage1_encoder", "stage1_frames",
           "train_stage1"]
