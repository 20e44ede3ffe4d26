"""`autonav retrain --agent siamese-reward`: the stages ``scnn`` -> ``dqn`` in one run folder.

Declared to :class:`autonav.utils.staged_run.StagedRun`, which owns the folder checks, ``--stages``, the
resume and dependency refusals and the summary::

    scnn   done: scnn/scnn.pt      started: scnn/checkpoint.pt    the SCNN's contrastive training
    dqn    done: dqn/agent.pt      started: dqn/checkpoint.pt     DQN on the SCNN's reward; needs scnn

* **scnn** renders the image set of ``siamese.scnn.images`` (train scenes; ``scnn/images.npz``), trains the
  SCNN (:class:`autonav.siamese.scnn.ScnnTrainer`) and scores it on the images of unseen val scenes
  (``siamese.scnn.validation``). ``--scnn-from`` adopts another run's ``scnn/scnn.pt`` instead.
* **dqn** draws the training episodes (``dqn/train_episodes.json.gz``), wraps ImageNav in the reward of the
  SCNN (or of the simulator's geodesic distance with ``--oracle-reward``: no scnn stage then), trains SB3's
  DQN in resumable chunks (:func:`autonav.siamese.dqn.train_dqn`), validates the trained agent on val
  episodes (``dqn/validation.json``) and writes ``dqn/agent.pt``, copied to the run's ``agent.pt``.

The folder is a ``retrain`` run whose ``run.json`` names the agent (``siamese-reward``), so the GRU or
topological kind refuses it in one line and this kind refuses theirs.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.errors import ArchitectureError, CheckpointError, ConfigError
from autonav.experiment import ExperimentConfig, config_difference
from autonav.search_space import Architecture
from autonav.siamese.agent import SiameseAgent, save_siamese_agent
from autonav.siamese.config import STAGES, SiameseConfig
from autonav.siamese.networks import q_spec, scnn_spec
from autonav.utils.checkpoint import atomic_write_json
from autonav.utils.json_data import json_safe
from autonav.utils.staged_run import Need, RunKind, Stage, StagedRun, parse_stage_names

AGENT = "siamese-reward"
RETRAIN_SIAMESE = RunKind("retrain", noun="retrain", owner="this retrain folder", difference=config_difference,
                          summary="retrain_summary.json", agent_key="agent", default_agent="gru")
"""A `autonav retrain` folder, told apart from the other kinds' by ``run.json``'s ``agent``."""


def parse_siamese_stages(text: str | None, oracle: bool) -> list[str]:
    """``--stages`` of this kind; with the oracle reward there is no SCNN to train."""
    excluded = {"scnn": "--stages: with --oracle-reward the reward is the simulator's distance; there is no scnn "
                        "stage (leave it out)"} if oracle else {}
    return parse_stage_names(text, STAGES, excluded=excluded, owner=" for the siamese-reward agent")


def backbone_of(kind: str, arch: Architecture) -> str | Architecture:
    """``"seed"`` or the run's architecture, as a config's ``backbone`` names it."""
    return arch if kind == "arch" else "seed"


class SiameseRetrain:
    """One run folder of this kind and its two stages (module docstring)."""

    def __init__(self, arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *, oracle: bool = False,
                 scnn_from: str | Path | None = None, progress: bool = True) -> None:
        self.arch, self.config, self.out, self.progress = arch, config, Path(out_dir), progress
        self.settings: SiameseConfig = config.siamese
        self.seed = config.seed
        self.oracle = oracle
        self.scnn_from = Path(scnn_from) if scnn_from is not None else None
        if oracle and scnn_from is not None:
            raise ConfigError("--scnn-from: an --oracle-reward agent has no SCNN")
        sim = config.sim
        image = (sim.height, sim.width)
        scnn, dqn = self.settings.scnn, self.settings.dqn
        try:
            self.scnn_spec = None if oracle else scnn_spec(backbone_of(scnn.backbone, arch), scnn.in_channels, image,
                                                           scnn.embed_dim)
            self.q_spec = q_spec(backbone_of(dqn.backbone, arch), dqn.in_channels, image, 3, dqn.feature_dim)
        except ArchitectureError as err:
            raise ArchitectureError(f"--arch: {err}") from None
        self.depth = dqn.input == "rgbd" or (not oracle and scnn.input == "rgbd")

    @property
    def run_info(self) -> dict[str, Any]:
        return {"agent": AGENT, "arch_string": self.arch.to_string(), "image_size": list(self.arch.image_size),
                "seed": self.seed, "reward": "oracle" if self.oracle else "learned",
                "scnn_from": str(self.scnn_from) if self.scnn_from else None}

    def staged_run(self) -> StagedRun:
        """This folder's stages, declared."""
        stages = [Stage("scnn", self.stage_scnn, done="scnn/scnn.pt", started=("scnn/checkpoint.pt",))] \
            if not self.oracle else []
        needs = () if self.oracle else (Need("scnn", "needs the trained SCNN, its reward"),)
        stages.append(Stage("dqn", self.stage_dqn, done="dqn/agent.pt", started=("dqn/checkpoint.pt",), needs=needs))
        return StagedRun(self.out, RETRAIN_SIAMESE, self.config, self.seed, stages, run_info=self.run_info,
                         encode=json_safe)

    # -- scnn ---------------------------------------------------------------------------------------------
    def stage_scnn(self) -> dict[str, Any]:
        """Train the SCNN on rendered train-scene pairs, or adopt ``--scnn-from``'s."""
        from autonav.siamese.images import ImageSet, collect_image_set
        from autonav.siamese.networks import build_scnn
        from autonav.siamese.scnn import ScnnTrainer, load_scnn, save_scnn

        folder = self.out / "scnn"
        folder.mkdir(parents=True, exist_ok=True)
        if self.scnn_from is not None:
            source = self.scnn_from / "scnn" / "scnn.pt" if self.scnn_from.is_dir() else self.scnn_from
            if not source.is_file():
                raise ConfigError(f"{source}: --scnn-from needs an SCNN file or a siamese-reward run whose scnn stage "
                                  "is complete")
            _, spec, state = load_scnn(source)
            shutil.copyfile(source, folder / "scnn.pt")
            return {"adopted_from": str(source), "spec": spec, "validation": state.get("validation", {})}
        cfg, sim = self.settings.scnn, self.config.sim
        assert self.scnn_spec is not None
        images_path, val_path = folder / "images.npz", folder / "val_images.npz"
        images = ImageSet.load(images_path) if images_path.is_file() else None
        if images is None:
            images = collect_image_set(cfg.images, sim, self.seed, cfg.labels.depth_tolerance)
            images.save(images_path)
        validation = ImageSet.load(val_path) if val_path.is_file() else None
        if validation is None:
            validation = collect_image_set(cfg.validation, sim, self.seed, cfg.labels.depth_tolerance)
            validation.save(val_path)
        torch.manual_seed(self.seed)
        net = build_scnn(self.scnn_spec)
        trainer = ScnnTrainer(net, images, cfg, sim.far, self.seed, folder, validation, self.progress)
        loop = trainer.run()
        scores = loop.validations[-1] if loop.validations else {}
        result = {"images": len(images), "similar_pairs": int(len(trainer.sampler.similar)),
                  "iterations": loop.iteration, "train": loop.last,
                  "validation": {k: v for k, v in scores.items() if k != "iteration"}}
        save_scnn(folder / "scnn.pt", net, self.scnn_spec, {"validation": result["validation"], "seed": self.seed,
                                                            "images": len(images)})
        return result

    # -- dqn ----------------------------------------------------------------------------------------------
    def _episodes(self, path: Path, make: Any) -> list:
        from autonav.episodes import load_episodes, save_episodes

        if path.is_file():
            return load_episodes(path, sim_config=self.config.sim)
        episodes = make()
        save_episodes(path, episodes)
        return episodes

    def distance_model(self) -> Any:
        """The reward's distance: the trained SCNN's (checked against the frames it will get) or the oracle's."""
        from autonav.siamese.reward import LearnedDistance, OracleDistance
        from autonav.siamese.scnn import load_scnn

        if self.oracle:
            return OracleDistance()
        path = self.out / "scnn" / "scnn.pt"
        net, spec, _ = load_scnn(path)
        sim = self.config.sim
        return LearnedDistance(net, spec, self.settings.reward.threshold, (sim.height, sim.width),
                               self.settings.scnn.input, where=str(path))

    def task_spec(self) -> dict[str, Any]:
        from autonav.envs.task import TaskSpec
        from autonav.siamese.dqn import task_env_config

        return TaskSpec.from_env_config(task_env_config(self.config.sim, self.settings.task, self.depth)).to_dict()

    def stage_dqn(self) -> dict[str, Any]:
        """Train the DQN on the reward, validate it, write its agent."""
        from autonav.siamese.dqn import make_dqn, make_env, task_env_config, train_dqn
        from autonav.siamese.episodes import short_episodes

        task, dqn = self.settings.task, self.settings.dqn
        folder = self.out / "dqn"
        folder.mkdir(parents=True, exist_ok=True)
        model_of_distance = self.distance_model()
        episodes = self._episodes(folder / "train_episodes.json.gz", lambda: short_episodes(
            "train", task.episodes, self.seed, task.min_distance, task.max_distance,
            max(1, -(-task.episodes // task.scenes)), self.config.sim, prefix="train-"))
        env_config = task_env_config(self.config.sim, task, self.depth)
        env = make_env(env_config, episodes, model_of_distance, self.settings.reward, dqn.input)
        model = make_dqn(env, dqn, self.q_spec, self.seed, task.max_steps)
        log = train_dqn(model, dqn.steps, folder / "checkpoint.pt", dqn.checkpoint_every, self.seed, self.progress)
        env.close()
        agent = self.agent(model)
        validation = self.validate(agent)
        atomic_write_json(folder / "validation.json", json_safe(validation))
        save_siamese_agent(folder / "agent.pt", agent)
        shutil.copyfile(folder / "agent.pt", self.out / "agent.pt")
        tail = log[-50:]
        return {"steps": int(model.num_timesteps), "episodes": len(log),
                "train_success_last50": float(np.mean([e["success"] for e in tail])) if tail else None,
                "epsilon": agent.epsilon, "validation": validation.get("summary", {}),
                "validation_by_epsilon": validation.get("by_epsilon", {})}

    def agent(self, model: Any) -> SiameseAgent:
        """The trained DQN as the agent ``agent.pt`` holds."""
        scnn_spec_, scnn_state = None, None
        if not self.oracle:
            from autonav.siamese.scnn import load_scnn

            net, scnn_spec_, _ = load_scnn(self.out / "scnn" / "scnn.pt")
            scnn_state = net.state_dict()
        reward = {**dataclasses.asdict(self.settings.reward), "mode": "oracle" if self.oracle else "learned"}
        return SiameseAgent(task=self.task_spec(), q_spec=self.q_spec,
                            q_state={k: v.detach().clone() for k, v in model.q_net.state_dict().items()},
                            reward=reward, scnn_spec=scnn_spec_, scnn_state=scnn_state,
                            epsilon=self.settings.dqn.eval_epsilon or 0.0, stage="dqn", seed=self.seed,
                            provenance={"run": str(self.out), "arch_string": self.arch.to_string(),
                                        "steps": int(model.num_timesteps)})

    def q_params(self) -> int:
        """Parameters of the Q-network (what `autonav retrain` prints)."""
        from autonav.siamese.networks import QValues

        return sum(p.numel() for p in QValues(self.q_spec).parameters())

    def validate(self, agent: SiameseAgent) -> dict[str, Any]:
        """Success and SPL of ``agent`` on the run's val episodes (``val_episodes.json.gz``), at its epsilon or,
        with ``eval_epsilon: null``, at each candidate; the best candidate's becomes ``agent.epsilon``."""
        from autonav.envs.task import TaskSpec
        from autonav.evaluation import evaluate
        from autonav.siamese.episodes import short_episodes

        val, task, dqn = self.settings.validation, self.settings.task, self.settings.dqn
        if val.episodes == 0:
            return {}
        episodes = self._episodes(self.out / "val_episodes.json.gz", lambda: short_episodes(
            "val", val.episodes, val.seed, task.min_distance, task.max_distance, val.episodes_per_scene,
            self.config.sim, prefix="val-"))
        spec = TaskSpec.parse(agent.task, "agent")
        candidates = [dqn.eval_epsilon] if dqn.eval_epsilon is not None else sorted(set(dqn.eval_epsilons))
        results = {eps: evaluate(agent.policy(eps), episodes, "imagenav", spec.env_config(), split="val")
                   for eps in candidates}
        best = max(candidates, key=lambda e: (results[e].summary["spl"]["mean"], -e))
        agent.epsilon = float(best)
        return {"epsilon": best, "summary": results[best].summary,
                "by_epsilon": {f"{e:g}": {k: results[e].summary[k]["mean"] for k in ("success", "spl")}
                               for e in candidates},
                "episodes": [r.as_dict() for r in results[best].records]}


def run_siamese_retrain(arch: Architecture, config: ExperimentConfig, out_dir: str | Path, *,
                        stages: list[str] | None = None, oracle: bool = False, scnn_from: str | Path | None = None,
                        resume: bool = False, progress: bool = True) -> Any:
    """Run (or continue) the requested stages; returns a :class:`autonav.retrain.stages.RetrainOutcome`."""
    from autonav.retrain.stages import RetrainOutcome

    retrain = SiameseRetrain(arch, config, out_dir, oracle=oracle, scnn_from=scnn_from, progress=progress)
    staged = retrain.staged_run()
    result = staged.run(stages, resume=resume)
    agent = retrain.out / "agent.pt"
    validation = {}
    dqn = result.summary.get("dqn")
    if isinstance(dqn, dict) and isinstance(dqn.get("validation"), dict):
        validation["dqn"] = {k: v.get("mean") for k, v in dqn["validation"].items() if isinstance(v, dict)}
    params = retrain.q_params()
    q_name = retrain.q_spec["backbone"]
    s_name = "oracle" if oracle else (retrain.scnn_spec or {}).get("backbone", "seed")
    return RetrainOutcome(out_dir=retrain.out, arch_string=f"siamese-reward (SCNN {s_name}, Q-network {q_name})",
                          params=params, macs=0, stages_run=result.ran, stages_skipped=result.skipped,
                          stage_reached=result.reached, agent_path=agent if agent.is_file() else None,
                          validation=validation)


__all__ = ["AGENT", "RETRAIN_SIAMESE", "SiameseRetrain", "backbone_of", "parse_siamese_stages", "run_siamese_retrain"]
