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

The stages are declared to :mod:`autonav.utils.staged_run` (:meth:`TopologicalRetrain.staged_run`), which
owns the folder checks, the resume rules and the summary, as for `autonav retrain`; PPO is
:func:`autonav.retrain.shared.run_ppo_stage`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import torch

from autonav.config import to_dict
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.policy import IN_CHANNELS
from autonav.retrain.evaluate import headline
from autonav.retrain.shared import (
    RETRAIN_TOPOLOGICAL,
    AgentStages,
    CachedEpisodes,
    cached_by_digest,
    run_dagger_stage,
    run_ppo_stage,
    spl_gain,
    summary_files,
    vector_env,
)
from autonav.retrain.stages import (
    RetrainOutcome,
    check_architecture,
    retrain_outcome,
    retrain_run_info,
    stage1_encoder,
    train_stage1,
)
from autonav.search_space import Architecture, architecture_to_dict, baseline_architecture, save_architecture
from autonav.topological.agent import TopologicalAgent
from autonav.topological.checkpoint import (
    TopologicalCheckpoint,
    build_agent,
    load_topological_agent,
    save_topological_agent,
)
from autonav.topological.config import STAGES, TopologicalConfig
from autonav.sim.agent import NUM_ACTIONS
from autonav.sim.simulator import SimConfig
from autonav.topological.evaluate import episodes_for, evaluate_topological
from autonav.topological.localization import HIDDEN_DIM
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint
from autonav.utils.json_data import json_plain, json_safe
from autonav.utils.staged_run import Need, Stage, StagedRun, parse_stage_names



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


class TopologicalRetrain(AgentStages[TopologicalCheckpoint]):
    """One retrain folder of the topological agent (module docstring); :func:`run_topological_retrain` drives it."""

    def __init__(self, arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *, memory: bool = True,
                 loc_arch: Architecture | None = None, data_dir: str | Path | None = None,
                 vis_from: str | Path | None = None, loc_from: str | Path | None = None,
                 progress: bool = True) -> None:
        check_architecture(arch, config.sim)
        self.arch, self.config, self.seed = arch, config, config.seed
        self.topo: TopologicalConfig = config.topological
        if self.topo.task.panorama:
            raise ConfigError("topological.task.panorama: the retrain builds encoders for single views "
                              f"({config.sim.height}x{config.sim.width}); panorama training is not supported yet")
        self.memory = memory
        self.loc_arch = loc_architecture(loc_arch, config.sim, memory)
        self.out = Path(out_dir)
        self.data = Path(data_dir) if data_dir is not None else self.out / "data"
        self.progress = progress
        self.feature_dim = config.encoder.feature_dim
        self.vis_from = Path(vis_from) if vis_from is not None else None
        self.loc_from = Path(loc_from) if loc_from is not None else None
        if self.loc_from is not None and not memory:
            raise ConfigError("--loc-from: the memory-less agent has no localisation network")
        val = self.topo.validation
        self._val_episodes = CachedEpisodes(self.out / "val_episodes.json.gz", lambda: episodes_for(
            self.topo, config.sim, "val", val.episodes, val.seed, val.bands, val.episodes_per_scene), config.sim)

    @property
    def run_info(self) -> dict[str, Any]:
        return {**retrain_run_info(self.arch, self.seed), "agent": "topological", "memory": self.memory,
                "vis_from": str(self.vis_from) if self.vis_from else None,
                "loc_from": str(self.loc_from) if self.loc_from else None,
                "loc_arch_string": self.loc_arch.to_string() if self.loc_arch else None}

    def staged_run(self) -> StagedRun:
        """This folder's stages, as :class:`autonav.utils.staged_run.StagedRun` declares them."""
        il_agent = Need("il")
        stages = [
            Stage("aux", self.stage_aux, done="aux/encoder.pt", started=("aux/checkpoint.pt",)),
            Stage("loc", self.stage_loc, done="loc/localization.pt", started=("loc/checkpoint.pt",)),
            Stage("il", self.stage_il, done="il/agent.pt", started=("il/checkpoint.pt",),
                  needs=(Need("aux"), *((Need("loc"),) if self.memory else ()))),
            Stage("dagger", self.stage_dagger, done="dagger/agent.pt", started=("dagger/round_01/collector.pt",),
                  needs=(il_agent,)),
            Stage("ppo", self.stage_ppo, done="ppo/agent.pt", started=("ppo/checkpoints/ppo_last.pt",),
                  needs=(il_agent,)),
        ]
        assert [s.name for s in stages] == list(STAGES)
        return StagedRun(self.out, RETRAIN_TOPOLOGICAL, self.config, self.seed, stages, run_info=self.run_info,
                         encode=json_safe)

    # -- stages ----------------------------------------------------------------------------------------
    def stage_aux(self) -> dict[str, Any]:
        """Stage 1 of F_vis, exactly as `autonav retrain` does it - or adopted from ``vis_from``."""
        if self.vis_from is None:
            return train_stage1(self.arch, self.config, self.data, self.out / "aux", self.progress)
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
        from autonav.topological.localization import LocalizationNet
        from autonav.search_space import build_encoder

        assert self.loc_arch is not None
        return LocalizationNet(build_encoder(self.loc_arch, self.feature_dim), self.feature_dim,
                               self.topo.localization.embed_dim)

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

    def _perception(self) -> tuple[Any, Any, str]:
        """Frozen F_vis (Stage 1) and the trained localisation network (None without memory)."""
        from autonav.topological.loc_train import load_localization

        vis, source = stage1_encoder(self.arch, self.feature_dim, self.out / "aux", "stage il")
        loc = None
        if self.memory:
            path = self.out / "loc" / "localization.pt"
            if not path.is_file():
                raise ConfigError(f"{path}: stage il needs the localisation network; run --stages loc first")
            loc = load_localization(self._localization(), path)
            loc.requires_grad_(False)
            loc.eval()
        return vis, loc, source

    def new_agent(self) -> TopologicalAgent:
        vis, loc, _ = self._perception()
        agent = fresh_agent(self.arch, self.loc_arch, self.config, self.memory)
        agent.encoder["vis"].load_state_dict(vis.state_dict())
        if loc is not None:
            agent.encoder["loc"].load_state_dict(loc.state_dict())
        agent.encoder.requires_grad_(False)
        agent.encoder.eval()
        return agent

    def validation_episodes(self) -> list:
        """The fixed ``val`` episodes (generated once, kept in ``val_episodes.json.gz``)."""
        return self._val_episodes()

    def validate(self, record: TopologicalCheckpoint) -> dict[str, float]:
        return self._validate_agent(record.agent)

    def _validate_agent(self, agent: TopologicalAgent) -> dict[str, float]:
        return headline(self._validation(agent).summary)

    def _validation(self, agent: TopologicalAgent) -> Any:
        result = evaluate_topological(agent, self.validation_episodes(), self.topo, self.config.sim,
                                      workers=self.topo.validation.workers, split="val")
        agent.reset_memory()
        return result

    def paired_gain(self, record: TopologicalCheckpoint, reference: TopologicalCheckpoint) -> dict[str, float]:
        """SPL of ``record`` minus ``reference`` on the same validation episodes: mean, 95% CI (PPO's keep rule)."""
        return spl_gain(*[[r.spl for r in self._validation(c.agent).records] for c in (record, reference)])

    def save(self, path: Path, record: TopologicalCheckpoint) -> None:
        save_topological_agent(path, record)

    def load(self, path: Path) -> TopologicalCheckpoint:
        return load_topological_agent(path)

    def start(self, stage: str) -> TopologicalCheckpoint:
        """DAgger starts from the imitation agent; PPO from the DAgger agent if that stage is done, else the
        imitation agent."""
        il_path, dagger_path = self.out / "il" / "agent.pt", self.out / "dagger" / "agent.pt"
        path = dagger_path if stage == "ppo" and dagger_path.is_file() else il_path
        if not path.is_file():
            raise ConfigError(f"{il_path}: stage {stage} starts from the imitation agent; run --stages il first")
        loaded = load_topological_agent(path)
        if stage == "ppo":
            loaded.provenance["ppo_start"] = str(path.relative_to(self.out))
        return loaded

    def _checkpoint(self, agent: TopologicalAgent, stage: str, provenance: dict[str, Any]) -> TopologicalCheckpoint:
        return checkpoint_of(agent, self.arch, self.loc_arch, self.config, stage, provenance)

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

    def stage_il(self) -> dict[str, Any]:
        """Imitation learning of a fresh navigation module on the frozen perception."""
        from torch.utils.tensorboard import SummaryWriter

        from autonav.topological.imitation import ImitationTrainer

        agent = self.new_agent()
        demos = self._encoded_demos(agent)
        history = self.out / "il" / "validation.json"

        def validate(iteration: int) -> dict[str, float]:
            summary = self._validate_agent(agent)
            atomic_write_json(history, json_safe([*trainer.validations, {"iteration": iteration, **summary}]))
            return summary

        writer = SummaryWriter(str(self.out / "il" / "tb"))
        try:
            trainer = ImitationTrainer(agent, demos, self.topo.il, self.seed, self.out / "il", writer, validate,
                                       self.topo.validation.every, self.progress)
            result = trainer.run(resume=True)
        finally:
            writer.close()
        steps = int(sum(len(d) for d in demos))
        last = result.validations[-1] if result.validations else None
        ckpt = self._checkpoint(agent, "il", {"il_iterations": result.iterations, "demonstrations": len(demos),
                                              "demonstration_steps": steps, "il_loss": result.loss,
                                              "il_accuracy": result.accuracy, "validation": last})
        self.publish("il", ckpt)
        return {"iterations": result.iterations, "loss": result.loss, "accuracy": result.accuracy,
                "demonstrations": len(demos), "steps": steps, "validation": last}

    # -- DAgger (:func:`autonav.retrain.shared.run_dagger_stage`; rollouts in :mod:`autonav.topological.dagger`)
    dagger_tags = ("dagger/", "dagger/rollouts_")

    def stage_dagger(self) -> dict[str, Any]:
        """DAgger rounds from the imitation agent, validating after each."""
        return run_dagger_stage(self, self.topo.dagger)

    def policy(self, record: TopologicalCheckpoint) -> Any:
        return record.agent.policy

    def demonstrations(self, record: TopologicalCheckpoint) -> list:
        return self._encoded_demos(record.agent)

    def dagger_round(self, record: TopologicalCheckpoint, round_index: int, beta: float, folder: Path,
                     finished: bool) -> list:
        """Multi-goal mixture rollouts labelled by the shortest-path expert (:func:`autonav.topological.dagger.rollout`)."""
        from autonav.retrain.rounds import save_collector
        from autonav.topological import dagger

        if not finished:
            cfg, agent = self.topo.dagger, record.agent
            folder.mkdir(parents=True, exist_ok=True)
            collector = folder / "collector.pt"
            digest = save_collector(collector, dagger.agent_digest(agent),
                                    lambda path: dagger.agent_digest(load_topological_agent(path).agent),
                                    lambda path: save_topological_agent(
                                        path, self._checkpoint(agent, "dagger", {"round": round_index})))
            spec = dagger.RolloutSpec(round_index, beta, self.seed, cfg.goals_per_demo, tuple(cfg.bands),
                                      self.topo.demos.stop_distance, self.topo.task.success_distance,
                                      cfg.max_steps_per_goal, cfg.temperature)
            dagger.collect_round(folder / "data", cfg, spec, collector, digest, self.config.sim)
        return dagger.load_round(folder / "data")

    def dagger_train(self, record: TopologicalCheckpoint, sets: list[Any], round_index: int,
                     folder: Path) -> dict[str, Any]:
        from autonav.topological import dagger
        from autonav.topological.imitation import ImitationTrainer

        cfg = self.topo.dagger
        demos = dagger.aggregate(sets)
        il_cfg = dataclasses.replace(self.topo.il, iterations=cfg.iterations, lr=cfg.lr or self.topo.il.lr)
        result = ImitationTrainer(record.agent, demos, il_cfg, self.seed + round_index, folder / "train",
                                  progress=self.progress).run(resume=True)
        return {"rollouts": dagger.round_outcomes(folder / "data"), "demonstrations": len(demos),
                "steps": int(sum(len(d) for d in demos)), "loss": result.loss, "accuracy": result.accuracy}

    def dagger_record(self, record: TopologicalCheckpoint, rounds: list[dict[str, Any]], kept: int,
                      validation: dict[str, float]) -> TopologicalCheckpoint:
        return self._checkpoint(record.agent, "dagger", {**record.provenance, "dagger": json_safe(rounds),
                                                         "dagger_kept_round": kept, "validation": validation})

    # -- PPO (:func:`autonav.retrain.shared.run_ppo_stage`) --------------------------------------------
    def ppo_env(self) -> Any:
        from autonav.envs import ImageNavEnv

        ppo = self.topo.ppo
        cfg = dataclasses.replace(self.topo.task.env_config(self.config.sim), num_scenes=ppo.scenes,
                                  episodes_per_scene=ppo.episodes_per_scene)
        return vector_env([partial(ImageNavEnv, cfg, "train") for _ in range(ppo.num_envs)], ppo)

    def ppo_trainee(self, record: TopologicalCheckpoint) -> Any:
        return record.agent

    def before_ppo(self, record: TopologicalCheckpoint) -> None:
        record.agent.reset_memory()

    def stage_ppo(self) -> dict[str, Any]:
        """PPO fine-tuning of the DAgger (else the imitation) agent, perception frozen, validating every
        ``ppo_every`` updates. The agent keeps one memory for all its envs, so it is validated between
        ``train_ppo`` calls, on one env group. Which agent is kept is ``topological.ppo.keep``, the GRU agent's
        rule: the start is validated too (update 0), and under ``significant`` PPO's best replaces it only
        with a paired SPL gain whose 95% CI is above 0."""
        outcome = run_ppo_stage(self, self.topo.ppo, self.topo.validation.ppo_every, validate_in_loop=False)
        return {"updates": outcome.updates, "steps": outcome.steps, "validation": outcome.final,
                "train_window": outcome.train_window}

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
    run = TopologicalRetrain(arch, config, out_dir, memory=memory, loc_arch=loc_arch, data_dir=data_dir,
                             vis_from=vis_from, loc_from=loc_from, progress=progress)
    staged = run.staged_run()

    def records() -> None:
        save_architecture(arch, run.out / "architecture.json", feature_dim=config.encoder.feature_dim)
        if run.loc_arch is not None:
            atomic_write_json(run.out / "loc_architecture.json", architecture_to_dict(run.loc_arch))

    def header() -> dict[str, Any]:
        record = json.loads((run.out / "architecture.json").read_text())
        return {"agent": "topological", "memory": memory, "arch_string": arch.to_string(),
                "params": record["params"], "macs": record["macs"], "seed": run.seed}

    agent_path = run.out / "agent.pt"
    result = staged.run(stages, resume=resume, on_new=records, header=header,
                        closing=lambda result: {"files": summary_files(staged, agent_path)})
    return retrain_outcome(staged, arch, result, agent_path, ("il", "dagger", "ppo"))


__all__ = ["TopologicalRetrain", "checkpoint_of", "fresh_agent", "loc_architecture", "parse_topological_stages",
           "run_topological_retrain"]
