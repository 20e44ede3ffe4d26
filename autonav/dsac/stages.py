"""`autonav retrain --agent dsac`: the DSAC agent's run folder and its two stages.

    dagger   DAgger on the shortest-path expert, with the seed's symmetry when ``dsac.dagger.symmetry``
             (:func:`autonav.retrain.shared.run_dagger_stage`, this agent's rounds in :mod:`autonav.dsac.dagger`)
    a2c      synchronous A2C with the target-driven reward (:mod:`autonav.dsac.a2c`): from a fresh network
             (``dsac.a2c.start: fresh``, the seed's A3C baseline) or from the DAgger agent (``dagger``)

A stage with no budget is left out of the default ``--stages`` (``a2c.total_steps: 0``). The folder::

    targets.json            the targets (scene, pose) and the heads, written when the folder is new
    episodes/val.json.gz    the fixed validation episodes (random starts to the trained targets)
    episodes/eval.json.gz   held-out starts for `autonav eval --episodes-file ... --split train`
    dagger/                 demos/ (round 0: the expert alone), round_XX/{collector.pt,data/,train/,policy.pt},
                            validation.json (the rounds, with the env steps each cost), agent.pt
    a2c/                    checkpoint.pt, validation.json (validation every a2c.validate_every updates), agent.pt
    agent.pt                the last stage's agent (what `autonav eval` loads)

Resume and refusals are :class:`autonav.utils.staged_run.StagedRun`'s; the targets are resolved (and a target
pose inside an obstacle refused) before the folder is touched.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.dsac.agent import DSACAgent, fresh_agent, load_dsac_agent, save_dsac_agent
from autonav.dsac.config import STAGES, DSACConfig
from autonav.dsac.evaluate import headline_means, with_expert_steps
from autonav.dsac.model import stored_images
from autonav.dsac.targets import (SceneSims, Target, check_episode_scenes, goal_picture, resolve_targets,
                                  target_episodes)
from autonav.envs.task import TaskSpec
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig, config_difference
from autonav.retrain.shared import AgentStages, CachedEpisodes, run_dagger_stage, spl_gain, summary_files
from autonav.retrain.shared import RetrainOutcome, retrain_outcome, retrain_run_info
from autonav.search_space import Architecture, save_architecture
from autonav.sim.splits import scene_id
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint
from autonav.utils.json_data import json_safe
from autonav.utils.staged_run import Need, RunKind, Stage, StagedRun, parse_stage_names

RETRAIN_DSAC = RunKind("retrain", noun="retrain", owner="this retrain folder", difference=config_difference,
                       summary="retrain_summary.json", agent_key="agent", default_agent="gru")
"""A dsac retrain folder is a ``retrain`` run whose ``run.json`` names the agent ``dsac``."""


def parse_dsac_stages(text: str | None, dsac: DSACConfig) -> list[str]:
    """``--stages`` for this agent; None: both stages that have a budget (``a2c`` only with ``total_steps``)."""
    excluded = {} if dsac.a2c.total_steps else {
        "a2c": "--stages: dsac.a2c.total_steps is 0 in this config, so there is no A2C stage; set a budget"}
    return parse_stage_names(text, STAGES, excluded=excluded, owner=" for the dsac agent")


class DSACRetrain(AgentStages[DSACAgent]):
    """One dsac retrain folder (module docstring); the hooks of :class:`~autonav.retrain.shared.AgentStages`."""

    dagger_tags = ("dagger/val_", "dagger/rollouts_")

    def __init__(self, arch: Architecture, config: ExperimentConfig, out: str | Path, progress: bool = True) -> None:
        self.arch, self.config, self.dsac = arch, config, config.dsac
        self.out, self.seed, self.progress = Path(out), int(config.seed), progress
        self.feature_dim = int(config.encoder.feature_dim)
        self.env_config = self.dsac.task.env_config(config.sim)
        self.task = TaskSpec.from_env_config(self.env_config)
        self.sims = SceneSims(config.sim)
        self.scenes = [scene_id(s) for s in self.dsac.scenes]
        self.targets: list[Target] = resolve_targets(self.dsac.scenes, self.dsac.targets_per_scene, self.dsac.targets,
                                                     self.dsac.min_target_depth, self.seed, self.sims)
        self._goals: torch.Tensor | None = None
        self._pool: Any = None
        self._expert_cache: dict[str, int] = {}
        self.val_episodes = CachedEpisodes(self.out / "episodes" / "val.json.gz", lambda: self._episodes("val"),
                                           config.sim)

    # -- records ---------------------------------------------------------------------------------------
    def _episodes(self, which: str) -> list:
        task, val = self.dsac.task, self.dsac.validation
        per = val.episodes_per_target if which == "val" else val.eval_episodes_per_target
        rng = np.random.default_rng([val.seed, 0 if which == "val" else 1, 5557])
        return target_episodes(self.targets, per, task.min_start_distance, task.max_start_distance, rng, self.sims,
                               f"dsac-{which}")

    def write_records(self) -> None:
        """A new folder's records: the architecture, the targets, the validation and evaluation episodes."""
        from autonav.episodes import save_episodes

        save_architecture(self.arch, self.out / "architecture.json", feature_dim=self.feature_dim)
        atomic_write_json(self.out / "targets.json", {"heads": self.scenes,
                                                      "targets": [t.to_dict() for t in self.targets]})
        self.val_episodes()
        save_episodes(self.out / "episodes" / "eval.json.gz", self._episodes("eval"))

    @property
    def run_info(self) -> dict[str, Any]:
        return {**retrain_run_info(self.arch, self.seed), "agent": "dsac"}

    def goals(self) -> torch.Tensor:
        """The targets' goal pictures as the network reads them ``[K, 4, H, W]`` (rendered once)."""
        if self._goals is None:
            pictures = [goal_picture(self.sims(t.scene_id), t) for t in self.targets]
            self._goals = stored_images(torch.from_numpy(np.stack([p[0] for p in pictures])),
                                        torch.from_numpy(np.stack([p[1] for p in pictures])))
        return self._goals

    def fresh(self) -> DSACAgent:
        return fresh_agent(self.arch, self.feature_dim, self.targets, self.scenes, self.dsac.model, self.task,
                           self.dsac.temperature, self.seed)

    # -- AgentStages -----------------------------------------------------------------------------------
    def start(self, stage: str) -> DSACAgent:
        if stage == "dagger" or (stage == "a2c" and self.dsac.a2c.start == "fresh"):
            return self.fresh()
        path = self.out / "dagger" / "agent.pt"
        if not path.is_file():
            raise ConfigError(f"{path}: stage a2c starts from the DAgger agent (dsac.a2c.start: dagger); run "
                              "--stages dagger first")
        return self.load(path)

    def save(self, path: Path, record: DSACAgent) -> None:
        save_dsac_agent(path, record)

    def load(self, path: Path) -> DSACAgent:
        agent = load_dsac_agent(path)
        if [t.to_dict() for t in agent.targets] != [t.to_dict() for t in self.targets]:
            raise ConfigError(f"{path}: this agent was trained on other targets than this run's; use another --out")
        return agent

    def pool(self) -> Any:
        """The run's envs (:class:`autonav.dsac.rollout.EnvPool`), built once: rounds and validations share them."""
        from autonav.dsac.rollout import EnvPool

        if self._pool is None:
            self._pool = EnvPool(self.env_config, max(self.dsac.dagger.envs, self.dsac.validation.envs),
                                 len(self.scenes))
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        self.sims.close()

    def validate(self, record: DSACAgent) -> dict[str, float]:
        return headline_means(self._evaluate(record))

    def _evaluate(self, record: DSACAgent) -> list:
        """The validation episodes' records, with the reference path length (``expert_steps``)."""
        from autonav.dsac.rollout import play

        episodes = self.val_episodes()
        check_episode_scenes(episodes, record.model.scenes, str(self.val_episodes.path))
        played = play(record.model, episodes, self.pool(), temperature=self.dsac.temperature, seed=self.seed)
        return with_expert_steps(played.records, episodes, self.env_config.success_distance,
                                 self.env_config.max_steps, self.sims, self._expert_cache)

    def paired_gain(self, record: DSACAgent, reference: DSACAgent) -> dict[str, float]:
        return spl_gain([r.spl for r in self._evaluate(record)], [r.spl for r in self._evaluate(reference)])

    # -- DAgger ----------------------------------------------------------------------------------------
    def stage_dagger(self) -> dict[str, Any]:
        """DAgger rounds from a fresh network, validating after each (:func:`run_dagger_stage`)."""
        summary = run_dagger_stage(self, self.dsac.dagger)
        return {**summary, "env_steps": summary["rounds"][-1]["env_steps_total"] if summary["rounds"] else 0}

    def policy(self, record: DSACAgent) -> Any:
        return record.model

    def demonstrations(self, record: DSACAgent) -> Any:
        """Round 0: the expert alone (``beta = 1``) on ``dagger.demo_episodes`` episodes, or an empty set."""
        from autonav.dsac import dagger

        cfg = self.dsac.dagger
        if cfg.demo_episodes == 0:
            return dagger.SampleSet.empty(self.config.sim.height, self.config.sim.width)
        return self._collect(record, 0, 1.0, self.out / "dagger" / "demos", cfg.demo_episodes, digest="expert")

    def dagger_round(self, record: DSACAgent, round_index: int, beta: float, folder: Path, finished: bool) -> Any:
        from autonav.retrain.rounds import save_collector, weights_digest

        folder.mkdir(parents=True, exist_ok=True)
        digest = weights_digest(record.model)
        if not finished:
            save_collector(folder / "collector.pt", digest, lambda p: weights_digest(load_dsac_agent(p).model),
                           lambda p: save_dsac_agent(p, record))
        else:
            digest = load_checkpoint(folder / "data" / "samples.pt")["provenance"]["collector_digest"]
        return self._collect(record, round_index, beta, folder / "data", self.dsac.dagger.episodes, digest)

    def _collect(self, record: DSACAgent, round_index: int, beta: float, folder: Path, count: int,
                 digest: str) -> Any:
        from autonav.dsac import dagger

        cfg, task = self.dsac.dagger, self.dsac.task
        provenance = {"round": round_index, "beta": beta, "episodes": count, "seed": self.seed,
                      "max_steps": cfg.max_steps, "temperature": cfg.temperature, "collector_digest": digest,
                      "targets": [t.to_dict() for t in self.targets]}
        path = folder / "samples.pt"
        found = dagger.load_samples(path, provenance)
        if found is not None:
            return found
        episodes = dagger.round_episodes(self.targets, count, task.min_start_distance, task.max_start_distance,
                                         self.seed, round_index, self.sims)
        samples = dagger.collect(record.model, episodes, [int(ep.info["dsac_target"]) for ep in episodes],
                                 self.pool(), beta, cfg.temperature, cfg.max_steps, self.seed, round_index)
        dagger.save_samples(path, samples, provenance)
        return samples

    def dagger_train(self, record: DSACAgent, sets: list[Any], round_index: int, folder: Path) -> dict[str, Any]:
        from autonav.dsac import dagger

        data = dagger.concat(sets)
        result = dagger.DaggerTrainer(record.model, data, self.goals(), self.dsac.dagger, self.seed + round_index,
                                      folder / "train", progress=self.progress).run()
        return {"rollouts": dagger.round_outcomes(sets[-1]), "demonstrations": len(data.outcomes),
                "steps": len(data), "env_steps": sets[-1].env_steps, "env_steps_total": data.env_steps,
                "loss": result.get("loss"), "accuracy": result.get("accuracy")}

    def dagger_record(self, record: DSACAgent, rounds: list[dict[str, Any]], kept: int,
                      validation: dict[str, float]) -> DSACAgent:
        record.stage = "dagger"
        record.provenance = {**record.provenance, "dagger": json_safe(rounds), "dagger_kept_round": kept,
                             "symmetry": self.dsac.dagger.symmetry, "validation": validation}
        return record

    # -- PPO: this agent's RL stage is A2C ---------------------------------------------------------------
    def ppo_trainee(self, record: DSACAgent) -> Any:
        raise ConfigError("the dsac agent has no ppo stage; its reinforcement-learning stage is a2c")

    def ppo_env(self) -> Any:
        raise ConfigError("the dsac agent has no ppo stage; its reinforcement-learning stage is a2c")

    # -- A2C -------------------------------------------------------------------------------------------
    def stage_a2c(self) -> dict[str, Any]:
        """Synchronous A2C (:mod:`autonav.dsac.a2c`), validating every ``a2c.validate_every`` updates."""
        from torch.utils.tensorboard import SummaryWriter

        from autonav.dsac.a2c import A2CTrainer, make_envs

        cfg, task, folder = self.dsac.a2c, self.dsac.task, self.out / "a2c"
        record = self.start("a2c")
        envs = make_envs(self.env_config, self.targets, self.scenes, cfg, task.min_start_distance,
                         task.max_start_distance, self.seed)
        writer = SummaryWriter(str(folder / "tb"))
        try:
            trainer = A2CTrainer(record.model, envs, cfg, folder, validate=lambda _: self.validate(record),
                                 progress=self.progress, writer=writer)
            result = trainer.run()
        finally:
            envs.close()
            writer.close()
        validations = trainer.loop.validations
        atomic_write_json(folder / "validation.json", json_safe(validations))
        record.stage = "a2c"
        last = validations[-1] if validations else None
        record.provenance = {**record.provenance, "a2c_updates": result["updates"],
                             "a2c_env_steps": result["env_steps"], "validation": last}
        self.publish("a2c", record)
        return {"updates": result["updates"], "env_steps": result["env_steps"],
                "validation": validations[-1] if validations else None}

    # -- the run -----------------------------------------------------------------------------------------
    def staged_run(self) -> StagedRun:
        a2c_needs = (Need("dagger", "starts from the DAgger agent (dsac.a2c.start: dagger)"),) \
            if self.dsac.a2c.start == "dagger" else ()
        stages = [
            Stage("dagger", self.stage_dagger, done="dagger/agent.pt", started=("dagger/demos/samples.pt",
                                                                                "dagger/round_01/collector.pt")),
            Stage("a2c", self.stage_a2c, done="a2c/agent.pt", started=("a2c/checkpoint.pt",), needs=a2c_needs),
        ]
        assert [s.name for s in stages] == list(STAGES)
        return StagedRun(self.out, RETRAIN_DSAC, self.config, self.seed, stages, run_info=self.run_info,
                         encode=json_safe)


def run_dsac_retrain(arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *,
                     stages: Sequence[str] | None = None, resume: bool = False,
                     progress: bool = True) -> RetrainOutcome:
    """Run (or continue) the requested stages of a dsac retrain in ``out_dir`` (module docstring)."""
    stages = list(stages) if stages is not None else parse_dsac_stages(None, config.dsac)
    run = DSACRetrain(arch, config, out_dir, progress=progress)
    staged = run.staged_run()

    def header() -> dict[str, Any]:
        record = json.loads((run.out / "architecture.json").read_text())
        return {"agent": "dsac", "arch_string": arch.to_string(), "params": record["params"], "macs": record["macs"],
                "seed": run.seed, "heads": run.scenes, "targets": [t.to_dict() for t in run.targets],
                "head": config.dsac.model.head, "symmetry": config.dsac.dagger.symmetry}

    agent_path = run.out / "agent.pt"
    try:
        result = staged.run(stages, resume=resume, on_new=run.write_records, header=header,
                            closing=lambda result: {"files": summary_files(staged, agent_path)})
    finally:
        run.close()
    return retrain_outcome(staged, arch, result, agent_path, ("dagger", "a2c"))


__all__ = ["DSACRetrain", "RETRAIN_DSAC", "parse_dsac_stages", "run_dsac_retrain"]
