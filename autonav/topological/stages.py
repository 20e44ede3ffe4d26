"""`autonav retrain --agent topological`: the topological-memory agent trained around a given F_vis.

Stages, each resumable and each writing under ``out_dir``::

    aux   F_vis (the architecture JSON given) on the auxiliary tasks - the same Stage 1 as `autonav retrain`
    loc   the localisation network F_CNN + F_Loc on simulator triplets (memory agent only)
    il    imitation learning of the navigation module on multi-goal demonstrations, perception frozen
    dagger  rounds of multi-goal mixture rollouts labelled by the expert, aggregated and retrained on
          (:mod:`autonav.topological.dagger`)
    ppo   PPO fine-tuning on ImageNav with the seed's reward, perception frozen (from the DAgger agent if
          that stage is done, else from the imitation agent)

    out_dir/
      config.yaml, run.json, architecture.json (F_vis), loc_architecture.json (F_CNN's backbone)
      data/            frames_train, frames_val (Stage 1), triplets_train, triplets_val, multigoal_demos
      aux/             encoder.pt ... (as `autonav retrain`)
      loc/             checkpoint.pt, localization.pt, eval.json, tb/
      il/              features.pt, checkpoint.pt, validation.json, agent.pt, tb/
      dagger/          start_validation.json, round_XX/{collector.pt, data/, train/, policy.pt},
                       validation.json, agent.pt, tb/
      ppo/             checkpoints/ppo_last.pt, validation.json, agent.pt, tb/
      agent.pt         the agent after the last stage reached (`autonav eval` loads it)
      retrain_summary.json

``memory=False`` trains the memory-less baseline (the same actor and recurrent cell, no graph; seed
Table 1's "LSTM"); it has no ``loc`` stage.

The stages are declared, and Stage 1, imitation, DAgger and PPO run, by the stage driver every kind shares
(:class:`autonav.retrain.shared.StagedRetrain`, on :mod:`autonav.utils.staged_run`, which owns the folder
checks, the resume rules and the summary), as for `autonav retrain`; :class:`TopologicalRetrain` writes the
``loc`` stage, the adoption of another folder's perception, and its records, demonstrations and rollouts.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from autonav.config import to_dict
from autonav.envs import ImageNavEnv
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.policy import IN_CHANNELS
from autonav.retrain import rounds
from autonav.retrain.shared import (
    RETRAIN_TOPOLOGICAL,
    RetrainOutcome,
    StagedRetrain,
    cached_by_digest,
    check_architecture,
    freeze,
    retrain_run_info,
    stage1_encoder,
)
from autonav.search_space import Architecture, architecture_to_dict, baseline_architecture
from autonav.sim.agent import NUM_ACTIONS
from autonav.sim.simulator import SimConfig
from autonav.topological import dagger
from autonav.topological.agent import TopologicalAgent
from autonav.topological.checkpoint import (
    TopologicalCheckpoint,
    build_agent,
    load_topological_agent,
    save_topological_agent,
)
from autonav.topological.config import STAGES
from autonav.topological.evaluate import evaluate_topological
from autonav.topological.localization import HIDDEN_DIM, build_localization_net
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint
from autonav.utils.json_data import json_plain, json_safe
from autonav.utils.staged_run import Need, Stage, parse_stage_names


def _same_architecture(path: Path, arch: Architecture, flag: str, other: str) -> None:
    """Adopted weights must come from ``arch`` itself (parameter-free ops make shapes alone ambiguous)."""
    from autonav.search_space import load_architecture

    if not path.is_file():
        raise ConfigError(f"{path}: {flag} needs the folder's architecture record to check it against {other}")
    theirs = load_architecture(path)
    if theirs.to_string() != arch.to_string() or tuple(theirs.image_size) != tuple(arch.image_size):
        raise ConfigError(f"{path}: {flag} holds {theirs.to_string()} at {list(theirs.image_size)}, but this run "
                          f"uses {arch.to_string()} at {list(arch.image_size)} ({other})")


def parse_topological_stages(text: str | None, memory: bool = True) -> list[str]:
    """``"aux,loc,il,dagger,ppo"`` -> the stages in order; None: all that apply (no ``loc`` without memory)."""
    excluded = {} if memory else {"loc": "--stages: the memory-less agent has no localisation network; leave out loc"}
    return parse_stage_names(text, STAGES, excluded=excluded, owner=" for the topological agent")


def loc_architecture(loc_arch: Architecture | None, sim: SimConfig, memory: bool) -> Architecture | None:
    """F_CNN's architecture: ``loc_arch``, else the SplitNet baseline, checked against the frames ``sim``
    renders; None for the memory-less agent, which has no localisation network."""
    if not memory:
        return None
    arch = loc_arch or baseline_architecture(IN_CHANNELS, (sim.height, sim.width))
    check_architecture(arch, sim)
    return arch


def fresh_agent(arch: Architecture, loc_arch: Architecture | None, config: ExperimentConfig,
                memory: bool) -> TopologicalAgent:
    """An untrained agent as a retrain of ``config`` builds it: weights from ``config.seed`` alone (the global
    RNG is left as it was), a navigation step budget that covers the task's step limit."""
    topo = config.topological
    navigation = dataclasses.replace(topo.navigation, use_memory=memory,
                                     max_time=max(topo.navigation.max_time, topo.task.max_steps + 1))
    with torch.random.fork_rng():
        torch.manual_seed(config.seed)
        return build_agent(arch, loc_arch, config.encoder.feature_dim, topo.localization.embed_dim,
                           HIDDEN_DIM if memory else 0, topo.capacity(), NUM_ACTIONS, topo.memory.threshold,
                           navigation)


def checkpoint_of(agent: TopologicalAgent, arch: Architecture, loc_arch: Architecture | None,
                  config: ExperimentConfig, stage: str, provenance: dict[str, Any]) -> TopologicalCheckpoint:
    """``agent`` at ``stage`` with what ``agent.pt`` keeps beside it: both architectures, config, provenance."""
    return TopologicalCheckpoint(agent=agent, vis_arch=arch, loc_arch=loc_arch, feature_dim=config.encoder.feature_dim,
                                 stage=stage, config=json_plain(to_dict(config)),
                                 provenance={"seed": config.seed, **provenance})


class TopologicalRetrain(StagedRetrain[TopologicalCheckpoint]):
    """One retrain folder of the topological agent (module docstring); what the shared stage driver
    (:class:`~autonav.retrain.shared.StagedRetrain`) leaves to the kind."""

    section, imitation, imitation_noun, run_kind = "topological", "il", "imitation", RETRAIN_TOPOLOGICAL
    imitation_reports = ("goal_head",)
    env, validate_in_loop = ImageNavEnv, False  # one memory for all envs: validated between train_ppo calls
    dagger_tags = ("dagger/", "dagger/rollouts_")

    def __init__(self, arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *, memory: bool = True,
                 loc_arch: Architecture | None = None, data_dir: str | Path | None = None,
                 vis_from: str | Path | None = None, loc_from: str | Path | None = None,
                 progress: bool = True) -> None:
        super().__init__(arch, config, out_dir, data_dir, progress, config.topological.task.env_config(config.sim))
        self.topo = config.topological
        if self.topo.task.panorama:
            raise ConfigError("topological.task.panorama: the retrain builds encoders for single views "
                              f"({config.sim.height}x{config.sim.width}); panorama training is not supported yet")
        self.memory = memory
        self.loc_arch = loc_architecture(loc_arch, config.sim, memory)
        self.vis_from = Path(vis_from) if vis_from is not None else None
        self.loc_from = Path(loc_from) if loc_from is not None else None
        if self.loc_from is not None and not memory:
            raise ConfigError("--loc-from: the memory-less agent has no localisation network")

    @property
    def run_info(self) -> dict[str, Any]:
        return {**retrain_run_info(self.arch, self.seed), "agent": "topological", "memory": self.memory,
                "vis_from": str(self.vis_from) if self.vis_from else None,
                "loc_from": str(self.loc_from) if self.loc_from else None,
                "loc_arch_string": self.loc_arch.to_string() if self.loc_arch else None}

    def own_stages(self) -> list[Stage]:
        return [Stage("loc", self.stage_loc, done="loc/localization.pt", started=("loc/checkpoint.pt",))]

    def imitation_needs(self) -> tuple[Need, ...]:
        return (Need("aux"), *((Need("loc"),) if self.memory else ()))

    def summary_head(self) -> dict[str, Any]:
        return {"agent": "topological", "memory": self.memory}

    def write_records(self) -> None:
        if self.loc_arch is not None:
            atomic_write_json(self.out / "loc_architecture.json", architecture_to_dict(self.loc_arch))

    # -- perception --------------------------------------------------------------------------------------
    def stage_aux(self) -> dict[str, Any]:
        """Stage 1 of F_vis, exactly as `autonav retrain` does it - or adopted from ``vis_from``."""
        if self.vis_from is None:
            return super().stage_aux()
        from autonav.retrain.agent import check_weights
        from autonav.search_space import build_encoder

        source = self.vis_from / "aux" / "encoder.pt"
        if not source.is_file():
            raise ConfigError(f"{source}: --vis-from needs a retrain folder whose Stage 1 is complete")
        _same_architecture(self.vis_from / "architecture.json", self.arch, "--vis-from", "--arch")
        check_weights(build_encoder(self.arch, self.feature_dim), load_checkpoint(source).get("model", {}),
                      f"F_vis ({self.arch.to_string()})", str(source))
        (self.out / "aux").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, self.out / "aux" / "encoder.pt")
        return {"adopted_from": str(source)}

    def _localization(self) -> Any:
        assert self.loc_arch is not None
        return build_localization_net(self.loc_arch, self.feature_dim, self.topo.localization.embed_dim)

    def stage_loc(self) -> dict[str, Any]:
        """F_CNN + F_Loc on triplets of ``train`` scenes; scored on ``val`` triplets (``loc/eval.json``)."""
        from torch.utils.tensorboard import SummaryWriter

        from autonav.topological.loc_train import evaluate_localization, train_localization
        from autonav.topological.pairs import collect_triplets

        if self.loc_from is not None:
            return self._adopt_localization(self.loc_from)
        pairs = dataclasses.replace(self.topo.pairs, seed=self.seed)
        train = collect_triplets(pairs, self.config.sim, self.data / "triplets_train", resume=True,
                                 progress=self.progress)
        val_pairs = dataclasses.replace(pairs, split="val", scenes=min(4, pairs.scenes),
                                        triplets=max(64, pairs.triplets // 4), seed=self.seed + 1)
        val = collect_triplets(val_pairs, self.config.sim, self.data / "triplets_val", resume=True,
                               progress=self.progress)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            net = self._localization()
        loc_config = dataclasses.replace(self.topo.localization, seed=self.seed)
        writer = SummaryWriter(str(self.out / "loc" / "tb"))
        try:
            result = train_localization(net, train, loc_config, self.out / "loc", resume=True, writer=writer,
                                        progress=self.progress)
        finally:
            writer.close()
        scores = evaluate_localization(net, val, threshold=self.topo.memory.threshold)
        atomic_write_json(self.out / "loc" / "eval.json", json_safe(scores))
        return {"iterations": result["iterations"], "losses": result["losses"], "val": scores}

    def _adopt_localization(self, folder: Path) -> dict[str, Any]:
        """Reuse another topological folder's trained localisation network (same architecture and sizes)."""
        from autonav.topological.loc_train import load_localization

        source = folder / "loc" / "localization.pt"
        if not source.is_file():
            raise ConfigError(f"{source}: --loc-from needs a topological retrain folder whose loc stage is complete")
        assert self.loc_arch is not None
        _same_architecture(folder / "loc_architecture.json", self.loc_arch, "--loc-from", "--loc-arch")
        load_localization(self._localization(), source)  # checks sizes and every tensor
        (self.out / "loc").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, self.out / "loc" / "localization.pt")
        scores = {}
        if (folder / "loc" / "eval.json").is_file():
            shutil.copyfile(folder / "loc" / "eval.json", self.out / "loc" / "eval.json")
            scores = json.loads((folder / "loc" / "eval.json").read_text())
        return {"adopted_from": str(source), "val": scores}

    def new_agent(self) -> TopologicalAgent:
        """A fresh navigation module on the frozen F_vis (Stage 1) and localisation network (none without memory)."""
        from autonav.topological.loc_train import load_localization

        vis, _ = stage1_encoder(self.arch, self.feature_dim, self.out / "aux", "stage il")
        loc = None
        if self.memory:
            path = self.out / "loc" / "localization.pt"
            if not path.is_file():
                raise ConfigError(f"{path}: stage il needs the localisation network; run --stages loc first")
            loc = freeze(load_localization(self._localization(), path))
        agent = fresh_agent(self.arch, self.loc_arch, self.config, self.memory)
        agent.encoder["vis"].load_state_dict(vis.state_dict())
        if loc is not None:
            agent.encoder["loc"].load_state_dict(loc.state_dict())
        freeze(agent.encoder)
        return agent

    # -- imitation (the driver's stage_imitation) --------------------------------------------------------
    def _encoded_demos(self, agent: TopologicalAgent) -> list:
        """Frozen perception of every multi-goal demonstration, cached in ``il/features.pt``."""
        from autonav.retrain.agent import state_digest
        from autonav.topological.demos import collect_multigoal_demos, load_multigoal_demos
        from autonav.topological.imitation import EncodedDemo, encode_multigoal_demos

        def read(cached: dict[str, Any]) -> list | None:
            names = {f.name for f in dataclasses.fields(EncodedDemo)}
            if not all(set(d) == names for d in cached["demos"]):
                return None
            return [EncodedDemo(**d) for d in cached["demos"]]

        def compute() -> tuple[list, dict[str, Any]]:
            demos_config = dataclasses.replace(self.topo.demos, seed=self.seed,
                                               success_distance=self.topo.task.success_distance,
                                               panorama=self.topo.task.panorama)
            store = collect_multigoal_demos(demos_config, self.config.sim, self.data / "multigoal_demos",
                                            resume=True, progress=self.progress)
            encoded = encode_multigoal_demos(agent, load_multigoal_demos(store.root), self.topo.il.feature_batch)
            return encoded, {"demos": [dataclasses.asdict(d) for d in encoded]}

        return cached_by_digest(self.out / "il" / "features.pt", state_digest(agent.encoder), read, compute)

    def imitation_start(self) -> tuple[TopologicalCheckpoint, list, dict[str, Any]]:
        """Imitation learning starts a fresh navigation module on the frozen perception."""
        agent = self.new_agent()
        demos = self._encoded_demos(agent)
        report = self._goal_head(agent, demos)
        return checkpoint_of(agent, self.arch, self.loc_arch, self.config, "il", {}), demos, {"goal_head": report}

    def _goal_head(self, agent: TopologicalAgent, demos: list) -> dict[str, float] | None:
        """The goal-reached head on the encoded demonstrations, labels from their geodesic distances
        (:func:`~autonav.topological.goal_head.fit_agent_goal_head`); the STOP rule of ``topological.stop``."""
        from autonav.topological.demos import load_multigoal_demos
        from autonav.topological.goal_head import fit_agent_goal_head

        if self.topo.goal_head.iterations == 0:
            return None
        geodesics = [d.geodesic for d in load_multigoal_demos(self.data / "multigoal_demos").demos]
        report = fit_agent_goal_head(agent, demos, geodesics, self.topo.task.success_distance, self.topo.goal_head,
                                     self.seed)
        agent.stop_rule, agent.stop_threshold = self.topo.stop, self.topo.goal_head.threshold
        return report

    stage_il = StagedRetrain.stage_imitation

    def imitation_trainer(self, record: TopologicalCheckpoint, demos: list, config: Any, seed: int, folder: Path,
                          writer: Any = None, validate: Any = None, every: int = 0) -> Any:
        from autonav.topological.imitation import ImitationTrainer

        return ImitationTrainer(record.agent, demos, config, seed, folder, writer, validate, every, self.progress)

    # -- the agent-kind interface (:class:`autonav.retrain.shared.AgentStages`) --------------------------
    def record_at(self, record: TopologicalCheckpoint, stage: str, provenance: dict[str, Any]) -> TopologicalCheckpoint:
        return checkpoint_of(record.agent, self.arch, self.loc_arch, self.config, stage, provenance)

    save, load = staticmethod(save_topological_agent), staticmethod(load_topological_agent)

    def started(self, record: TopologicalCheckpoint, stage: str, path: Path) -> TopologicalCheckpoint:
        if stage == "ppo":
            record.provenance["ppo_start"] = str(path.relative_to(self.out))
        return record

    def evaluation(self, record: TopologicalCheckpoint, episodes: list) -> Any:
        result = evaluate_topological(record.agent, episodes, self.topo, self.config.sim,
                                      workers=self.topo.validation.workers, split="val")
        record.agent.reset_memory()
        return result

    # -- DAgger (:func:`autonav.retrain.shared.run_dagger_stage`; rollouts in :mod:`autonav.topological.dagger`)
    def policy(self, record: TopologicalCheckpoint) -> Any:
        return record.agent.policy

    def demonstrations(self, record: TopologicalCheckpoint) -> list:
        return self._encoded_demos(record.agent)

    def dagger_round(self, record: TopologicalCheckpoint, round_index: int, beta: float, folder: Path,
                     finished: bool) -> list:
        """Multi-goal mixture rollouts labelled by the shortest-path expert (:func:`.dagger.rollout`)."""
        if not finished:
            cfg, agent = self.topo.dagger, record.agent
            folder.mkdir(parents=True, exist_ok=True)
            collector = folder / "collector.pt"
            digest = rounds.save_collector(collector, dagger.agent_digest(agent),
                                    lambda path: dagger.agent_digest(load_topological_agent(path).agent),
                                    lambda path: save_topological_agent(
                                        path, self.record_at(record, "dagger", {"round": round_index})))
            spec = dagger.RolloutSpec(round_index, beta, self.seed, cfg.goals_per_demo, tuple(cfg.bands),
                                      self.topo.demos.stop_distance, self.topo.task.success_distance,
                                      cfg.max_steps_per_goal, cfg.temperature)
            dagger.collect_round(folder / "data", cfg, spec, collector, digest, self.config.sim, self.progress)
        return dagger.load_round(folder / "data")

    aggregate, round_outcomes = staticmethod(dagger.aggregate), staticmethod(dagger.round_outcomes)

    # -- PPO (:func:`autonav.retrain.shared.run_ppo_stage`) ----------------------------------------------
    def ppo_trainee(self, record: TopologicalCheckpoint) -> Any:
        return record.agent

    def before_ppo(self, record: TopologicalCheckpoint) -> None:
        record.agent.reset_memory()


def run_topological_retrain(
    arch: Architecture,
    config: ExperimentConfig,
    out_dir: str | Path,
    *,
    stages: Sequence[str] | None = None,
    memory: bool = True,
    loc_arch: Architecture | None = None,
    data_dir: str | Path | None = None,
    vis_from: str | Path | None = None,
    loc_from: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> RetrainOutcome:
    """Run (or continue) the requested stages of a topological-agent retrain.

    ``vis_from`` / ``loc_from``: folders whose complete Stage 1 (``aux/encoder.pt``, e.g. a PointNav
    `autonav retrain` of the same architecture) or localisation network (``loc/localization.pt``) this run
    adopts instead of training its own - how a comparison shares the perception between agents.
    """
    stages = list(stages) if stages is not None else parse_topological_stages(None, memory)
    return TopologicalRetrain(arch, config, out_dir, memory=memory, loc_arch=loc_arch, data_dir=data_dir,
                              vis_from=vis_from, loc_from=loc_from, progress=progress).run(stages, resume)


__all__ = ["TopologicalRetrain", "checkpoint_of", "fresh_agent", "loc_architecture", "parse_topological_stages",
           "run_topological_retrain"]
