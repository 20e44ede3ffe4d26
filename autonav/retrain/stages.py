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
documents: same weights and optimiser, fresh episodes). The stages are declared, and the imitation, DAgger and PPO
stages run, by the one stage driver every kind shares (:class:`autonav.retrain.shared.StagedRetrain`, on
:mod:`autonav.utils.staged_run`, which applies these rules); :class:`Retrain` writes only what is the GRU
agent's own.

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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from autonav.config import to_dict
from autonav.envs import PointNavEnv
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.policy import RGBD, RecurrentPolicy
from autonav.policy.demos import DemoSet
from autonav.retrain import dagger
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
from autonav.retrain.evaluate import evaluate_agent, task_config
from autonav.retrain.shared import (  # RetrainOutcome, check_architecture, fresh_encoder: imported from here too
    RETRAIN,
    RetrainOutcome,
    StagedRetrain,
    cached_by_digest,
    check_architecture,
    freeze,
    fresh_encoder,
    rank_envs,
    retrain_run_info,
    stage1_encoder,
    stage1_frames,
)
from autonav.search_space import Architecture, build_supernet
from autonav.utils.checkpoint import load_checkpoint
from autonav.utils.distributed import broadcast_object, check_divisible, context, main_first, on_main
from autonav.utils.json_data import json_plain
from autonav.utils.staged_run import Need, parse_stage_names

ACTION_EMBED_DIM = 32  # width of the previous-action embedding when ``retrain.prev_action`` is on


def parse_stages(text: str | None, blind: bool = False, inherit: bool = False) -> list[str]:
    """``"aux,bc,dagger,ppo"`` -> the stages in protocol order; None: all that apply (no aux if blind / inheriting)."""
    excluded = ({"aux": "--stages: a --blind agent has no Stage 1 (its encoder sees zeros); leave out aux"} if blind
                else {"aux": "--stages: --inherit-supernet replaces Stage 1; leave out aux"} if inherit else {})
    return parse_stage_names(text, STAGES, excluded=excluded)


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


class Retrain(StagedRetrain[TrainedAgent]):
    """One retrain folder of the GRU agent (module docstring); what the shared stage driver
    (:class:`~autonav.retrain.shared.StagedRetrain`) leaves to the kind."""

    section, imitation, imitation_noun, start_why = "retrain", "bc", "BC", "starts from the BC agent"
    imitation_reports, run_kind, env = ("encoder_source",), RETRAIN, PointNavEnv

    def __init__(self, arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *, blind: bool = False,
                 inherit_supernet: str | Path | None = None, data_dir: str | Path | None = None,
                 progress: bool = True) -> None:
        super().__init__(arch, config, out_dir, data_dir, progress, task_config(config.sim, config.retrain))
        if blind and inherit_supernet is not None:
            raise ConfigError("--blind and --inherit-supernet exclude each other (a blind agent ignores its encoder)")
        self.blind = blind
        self.inherit = Path(inherit_supernet) if inherit_supernet is not None else None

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

    def imitation_needs(self) -> tuple[Need, ...]:
        return () if self.blind or self.inherit is not None else (
            Need("aux", "needs Stage 1's encoder", " (or pass --inherit-supernet RUN_DIR)"),)

    def summary_head(self) -> dict[str, Any]:
        return {"blind": self.blind}

    # -- the frozen encoder -----------------------------------------------------------------------------
    def frozen_encoder(self) -> tuple[nn.Module, str]:
        """The encoder Stages 2-3 look through, and where its weights came from."""
        if self.blind:
            return freeze(fresh_encoder(self.arch, self.feature_dim, self.seed)), "blind (random init, zero input)"
        if self.inherit is not None:
            path = self.inherit / "stage1" / "encoder.pt"
            state = load_checkpoint(path)
            few_shot = any(k.startswith("subnets.") for k in state.get("model", {}))  # a few-shot search's supernet
            supernet = build_supernet(self.arch.space, self.arch.in_channels, self.feature_dim, self.arch.image_size,
                                      few_shot=few_shot)
            check_weights(supernet, state.get("model", {}), "supernet", str(path))
            return freeze(supernet.extract(self.arch)), f"supernet {path}"
        return stage1_encoder(self.arch, self.feature_dim, self.out / "aux", "stage bc",
                              " (or pass --inherit-supernet RUN_DIR)")

    # -- stage 2 ---------------------------------------------------------------------------------------
    def _demos(self) -> Path:
        """The demonstration store of this run's data folder (collected, or reused when complete)."""
        from autonav.policy.demos import collect_demonstrations

        d = self.config.demos
        return main_first(lambda: collect_demonstrations(
            self.data / "demos", num_episodes=d.episodes, num_scenes=d.scenes, sim=self.config.sim,
            seed=self.seed, bands=d.bands, action_noise=d.action_noise, max_steps=d.max_steps, workers=d.workers,
            progress=self.progress))

    def collect_data(self) -> Path:
        """Collect the stage data into the data folder (the frames unless blind or inheriting, and the
        demonstrations) exactly as the stages would, and return the folder.

        For runs sharing one ``data_dir`` in parallel (benchmarks/evidence/compare.py ``--ray``): the collections
        have no lock, so one job collects first and the runs then find the data complete and reuse it.
        """
        if not self.blind and self.inherit is None:
            stage1_frames(self.config, self.data, self.progress)
        self._demos()
        return self.data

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
        return main_first(lambda: cached_by_digest(self.out / "bc" / "features.pt", digest, read, compute))

    def imitation_start(self) -> tuple[TrainedAgent, DemoSet, dict[str, Any]]:
        """Stage 2 (behavioural cloning) starts a fresh GRU policy on the frozen encoder's features."""
        encoder, source = self.frozen_encoder()
        demos = self._features(frozen_view(encoder, self.blind, self.config.retrain.feature_source))
        draft = make_agent(self.arch, self.config, encoder, fresh_policy(encoder, self.config.retrain, self.seed),
                           blind=self.blind, stage="bc", provenance={})
        return draft, demos, {"encoder_source": source, "encoder_digest": state_digest(encoder)}

    stage_bc = StagedRetrain.stage_imitation

    def imitation_trainer(self, record: TrainedAgent, demos: DemoSet, config: Any, seed: int, folder: Path,
                          writer: Any = None, validate: Any = None, every: int = 0) -> BCTrainer:
        return BCTrainer(record.policy, demos, config, seed, folder, writer, validate, every, self.progress)

    # -- the agent-kind interface (:class:`autonav.retrain.shared.AgentStages`) ------------------------
    def record_at(self, record: TrainedAgent, stage: str, provenance: dict[str, Any]) -> TrainedAgent:
        return make_agent(self.arch, self.config, record.encoder, record.policy, blind=self.blind, stage=stage,
                          provenance=provenance)

    save, load = staticmethod(save_agent), staticmethod(load_agent)

    def started(self, agent: TrainedAgent, stage: str, path: Path) -> TrainedAgent:
        if agent.arch.ops != self.arch.ops or agent.blind != self.blind:
            raise ConfigError(f"{path}: holds another architecture or blind flag than this run; use another --out")
        freeze(agent.encoder)
        agent.config = json_plain(to_dict(self.config))  # what this stage runs under (e.g. its retrain.temperature)
        return agent

    def evaluation(self, agent: TrainedAgent, episodes: list) -> Any:
        """``agent`` acting as it will be evaluated (``retrain.temperature``; the sampled actions are seeded
        per episode, so this is reproducible)."""
        val = self.config.retrain.validation
        return evaluate_agent(agent, episodes, self.task, temperature=self.config.retrain.temperature,
                              workers=val.workers, envs=val.envs, split="val")

    # -- DAgger (:func:`autonav.retrain.shared.run_dagger_stage`; rollouts in :mod:`autonav.retrain.dagger`)
    def policy(self, record: TrainedAgent) -> nn.Module:
        return record.policy

    def demonstrations(self, record: TrainedAgent) -> DemoSet:
        return self._features(record.view)

    def dagger_round(self, record: TrainedAgent, round_index: int, beta: float, folder: Path,
                     finished: bool) -> DemoSet:
        """The round's episodes walked by the mixture in PointNav envs, labelled by the shortest-path expert."""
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
            dagger.collect_round(data, spec, collector, digest, task, self.config.sim, progress=self.progress)
        return dagger.load_round(data)

    aggregate, round_outcomes = staticmethod(dagger.concat), staticmethod(dagger.round_outcomes)

    # -- stage 3 (:func:`autonav.retrain.shared.run_ppo_stage`) ----------------------------------------
    def ppo_trainee(self, record: TrainedAgent) -> Any:
        from autonav.policy import Agent

        return Agent(record.view, record.policy, record.channels, freeze_encoder=True)

    def ppo_info(self, record: TrainedAgent, started_from: str) -> dict[str, Any]:
        return {"ppo_started_from": started_from, "encoder_digest_after_ppo": state_digest(record.encoder)}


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
    return Retrain(arch, config, out_dir, blind=blind, inherit_supernet=inherit_supernet, data_dir=data_dir,
                   progress=progress).run(stages, resume)


__all__ = ["Retrain", "RetrainOutcome", "check_architecture", "fresh_encoder", "fresh_policy", "make_agent",
           "parse_stages", "run_retrain"]
