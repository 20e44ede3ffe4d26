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
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import torch

from autonav.config import to_dict
from autonav.errors import ConfigError
from autonav.retrain.evaluate import headline, json_safe
from autonav.retrain.stages import Retrain, RetrainOutcome, _check_out_dir, _init_out_dir, _plain, check_architecture
from autonav.search.config import SearchConfig
from autonav.search_space import Architecture, architecture_to_dict, baseline_architecture, save_architecture
from autonav.topological.agent import TopologicalAgent
from autonav.topological.checkpoint import (
    TopologicalCheckpoint,
    build_agent,
    load_topological_agent,
    save_topological_agent,
)
from autonav.topological.config import STAGES, TopologicalConfig
from autonav.topological.evaluate import episodes_for, evaluate_topological
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint, save_checkpoint
from autonav.utils.threads import stage_threads

NUM_ACTIONS = 4  # ImageNav with STOP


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
    if text is None:
        return [s for s in STAGES if memory or s != "loc"]
    names = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in names if s not in STAGES]
    if unknown or not names:
        raise ConfigError(f"--stages: unknown stage {unknown[0] if unknown else text!r} for the topological agent "
                          f"(known: {','.join(STAGES)})")
    if "loc" in names and not memory:
        raise ConfigError("--stages: the memory-less agent has no localisation network; leave out loc")
    return [s for s in STAGES if s in names]


class TopologicalRetrain:
    """One retrain folder of the topological agent (module docstring); :func:`run_topological_retrain` drives it."""

    def __init__(self, arch: Architecture, config: SearchConfig, out_dir: str | Path, *, memory: bool = True,
                 loc_arch: Architecture | None = None, data_dir: str | Path | None = None,
                 vis_from: str | Path | None = None, loc_from: str | Path | None = None,
                 progress: bool = True) -> None:
        self.base = Retrain(arch, config, out_dir, data_dir=data_dir, progress=progress)
        self.arch, self.config, self.seed = arch, config, config.seed
        self.topo: TopologicalConfig = config.topological
        if self.topo.task.panorama:
            raise ConfigError("topological.task.panorama: the retrain builds encoders for single views "
                              f"({config.sim.height}x{config.sim.width}); panorama training is not supported yet")
        self.memory = memory
        size = (config.sim.height, config.sim.width)
        self.loc_arch = (loc_arch or baseline_architecture(4, size)) if memory else None
        if self.loc_arch is not None:
            check_architecture(self.loc_arch, config)
        self.out = Path(out_dir)
        self.data = self.base.layout.data
        self.progress = progress
        self.feature_dim = config.encoder.feature_dim
        self.vis_from = Path(vis_from) if vis_from is not None else None
        self.loc_from = Path(loc_from) if loc_from is not None else None
        if self.loc_from is not None and not memory:
            raise ConfigError("--loc-from: the memory-less agent has no localisation network")
        self._val_episodes: list | None = None

    @property
    def run_info(self) -> dict[str, Any]:
        return {**self.base.run_info, "agent": "topological", "memory": self.memory,
                "vis_from": str(self.vis_from) if self.vis_from else None,
                "loc_from": str(self.loc_from) if self.loc_from else None,
                "loc_arch_string": self.loc_arch.to_string() if self.loc_arch else None}

    def status(self, stage: str) -> str:
        done = {"aux": self.out / "aux" / "encoder.pt", "loc": self.out / "loc" / "localization.pt",
                "il": self.out / "il" / "agent.pt", "dagger": self.out / "dagger" / "agent.pt",
                "ppo": self.out / "ppo" / "agent.pt"}[stage]
        started = {"aux": self.out / "aux" / "checkpoint.pt", "loc": self.out / "loc" / "checkpoint.pt",
                   "il": self.out / "il" / "checkpoint.pt", "dagger": self.out / "dagger" / "round_01" / "collector.pt",
                   "ppo": self.out / "ppo" / "checkpoints" / "ppo_last.pt"}
        if done.is_file():
            return "done"
        return "partial" if started[stage].is_file() else "new"

    # -- stages ----------------------------------------------------------------------------------------
    def stage_aux(self) -> dict[str, Any]:
        """Stage 1 of F_vis, exactly as `autonav retrain` does it - or adopted from ``vis_from``."""
        if self.vis_from is None:
            return self.base.stage_aux()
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

        vis, source = self.base.frozen_encoder()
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
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            agent = build_agent(self.arch, self.loc_arch, self.feature_dim, self.topo.localization.embed_dim,
                                loc.hidden_dim if loc is not None else 0, self.topo.capacity(), NUM_ACTIONS,
                                self.topo.memory.threshold,
                                dataclasses.replace(self.topo.navigation, use_memory=self.memory,
                                                    max_time=max(self.topo.navigation.max_time,
                                                                 self.topo.task.max_steps + 1)))
        agent.encoder["vis"].load_state_dict(vis.state_dict())
        if loc is not None:
            agent.encoder["loc"].load_state_dict(loc.state_dict())
        agent.encoder.requires_grad_(False)
        agent.encoder.eval()
        return agent

    def validation_episodes(self) -> list:
        if self._val_episodes is None:
            from autonav.episodes import load_episodes, save_episodes

            path = self.out / "val_episodes.json.gz"
            val = self.topo.validation
            if path.is_file():
                self._val_episodes = load_episodes(path, sim_config=self.config.sim)
            else:
                self._val_episodes = episodes_for(self.topo, self.config.sim, "val", val.episodes, val.seed,
                                                  val.bands, val.episodes_per_scene)
                save_episodes(path, self._val_episodes)
        return self._val_episodes

    def validate(self, agent: TopologicalAgent) -> dict[str, float]:
        result = evaluate_topological(agent, self.validation_episodes(), self.topo, self.config.sim,
                                      workers=self.topo.validation.workers, split="val")
        agent.reset_memory()
        return headline(result.summary)

    def _checkpoint(self, agent: TopologicalAgent, stage: str, provenance: dict[str, Any]) -> TopologicalCheckpoint:
        return TopologicalCheckpoint(agent=agent, vis_arch=self.arch, loc_arch=self.loc_arch,
                                     feature_dim=self.feature_dim, stage=stage,
                                     config=_plain(to_dict(self.config)), provenance={"seed": self.seed, **provenance})

    def _encoded_demos(self, agent: TopologicalAgent) -> list:
        """Frozen perception of every multi-goal demonstration, cached in ``il/features.pt``."""
        from autonav.retrain.agent import state_digest
        from autonav.topological.demos import collect_multigoal_demos, load_multigoal_demos
        from autonav.topological.imitation import EncodedDemo, encode_multigoal_demos

        path = self.out / "il" / "features.pt"
        digest = state_digest(agent.encoder)
        if path.is_file():
            cached = load_checkpoint(path)
            names = {f.name for f in dataclasses.fields(EncodedDemo)}
            if cached.get("digest") == digest and all(set(d) == names for d in cached["demos"]):
                return [EncodedDemo(**d) for d in cached["demos"]]
        demos_config = dataclasses.replace(self.topo.demos, seed=self.seed,
                                           success_distance=self.topo.task.success_distance,
                                           panorama=self.topo.task.panorama)
        store = collect_multigoal_demos(demos_config, self.config.sim, self.data / "multigoal_demos", resume=True,
                                        progress=self.progress)
        encoded = encode_multigoal_demos(agent, load_multigoal_demos(store.root), self.topo.il.feature_batch)
        save_checkpoint(path, {"digest": digest, "demos": [dataclasses.asdict(d) for d in encoded]})
        return encoded

    def stage_il(self) -> dict[str, Any]:
        """Imitation learning of a fresh navigation module on the frozen perception."""
        from torch.utils.tensorboard import SummaryWriter

        from autonav.topological.imitation import ImitationTrainer

        agent = self.new_agent()
        demos = self._encoded_demos(agent)
        history = self.out / "il" / "validation.json"

        def validate(iteration: int) -> dict[str, float]:
            summary = self.validate(agent)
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
        save_topological_agent(self.out / "il" / "agent.pt", ckpt)
        shutil.copyfile(self.out / "il" / "agent.pt", self.out / "agent.pt")
        return {"iterations": result.iterations, "loss": result.loss, "accuracy": result.accuracy,
                "demonstrations": len(demos), "steps": steps, "validation": last}

    def stage_dagger(self) -> dict[str, Any]:
        """DAgger rounds from the imitation agent (:mod:`autonav.topological.dagger`), validating after each."""
        from torch.utils.tensorboard import SummaryWriter

        from autonav.topological import dagger
        from autonav.topological.imitation import ImitationTrainer

        il_path = self.out / "il" / "agent.pt"
        if not il_path.is_file():
            raise ConfigError(f"{il_path}: stage dagger starts from the imitation agent; run --stages il first")
        loaded = load_topological_agent(il_path)
        agent = loaded.agent
        cfg, folder = self.topo.dagger, self.out / "dagger"
        folder.mkdir(parents=True, exist_ok=True)
        sets = [self._encoded_demos(agent)]
        start_path = folder / "start_validation.json"
        if cfg.keep == "best" and not start_path.is_file():  # the imitation agent is a candidate too (round 0)
            atomic_write_json(start_path, json_safe(self.validate(agent)))
        start_policy = {k: v.clone() for k, v in agent.policy.state_dict().items()}
        rounds: list[dict[str, Any]] = []
        writer = SummaryWriter(str(folder / "tb"))
        try:
            for r in range(1, cfg.rounds + 1):
                round_dir = folder / f"round_{r:02d}"
                finished = round_dir / "policy.pt"
                if finished.is_file():
                    state = load_checkpoint(finished)
                    agent.policy.load_state_dict(state["policy"])
                    sets.append(dagger.load_round(round_dir / "data"))
                    rounds.append(state["summary"])
                    continue
                beta = dagger.mixing_rate(r, cfg.beta, cfg.beta_decay)
                round_dir.mkdir(parents=True, exist_ok=True)
                collector = round_dir / "collector.pt"
                digest = dagger.save_collector(collector, lambda path: save_topological_agent(
                    path, self._checkpoint(agent, "dagger", {"round": r})), agent)
                spec = dagger.RolloutSpec(r, beta, self.seed, cfg.goals_per_demo, tuple(cfg.bands),
                                          self.topo.demos.stop_distance, self.topo.task.success_distance,
                                          cfg.max_steps_per_goal, cfg.temperature)
                dagger.collect_round(round_dir / "data", cfg, spec, collector, digest, self.config.sim)
                sets.append(dagger.load_round(round_dir / "data"))
                demos = dagger.aggregate(sets)
                il_cfg = dataclasses.replace(self.topo.il, iterations=cfg.iterations, lr=cfg.lr or self.topo.il.lr)
                trainer = ImitationTrainer(agent, demos, il_cfg, self.seed + r, round_dir / "train",
                                           progress=self.progress)
                result = trainer.run(resume=True)
                summary = {"round": r, "beta": beta, "rollouts": dagger.round_outcomes(round_dir / "data"),
                           "demonstrations": len(demos), "steps": int(sum(len(d) for d in demos)),
                           "loss": result.loss, "accuracy": result.accuracy, "validation": self.validate(agent)}
                for name, value in {**summary["validation"], **{f"rollouts_{k}": v for k, v in
                                                                 summary["rollouts"].items()}}.items():
                    writer.add_scalar(f"dagger/{name}", value, r)
                save_checkpoint(finished, {"policy": agent.policy.state_dict(), "summary": json_safe(summary)})
                rounds.append(summary)
                atomic_write_json(folder / "validation.json", json_safe(rounds))
        finally:
            writer.close()
        kept, validation = cfg.rounds, rounds[-1]["validation"]
        if cfg.keep == "best":
            candidates = [(0, json.loads(start_path.read_text())), *((x["round"], x["validation"]) for x in rounds)]
            kept, validation = max(candidates, key=lambda c: (c[1]["spl"], -c[0]))
            agent.policy.load_state_dict(start_policy if kept == 0 else
                                         load_checkpoint(folder / f"round_{kept:02d}" / "policy.pt")["policy"])
        ckpt = self._checkpoint(agent, "dagger", {**loaded.provenance, "dagger": json_safe(rounds),
                                                  "dagger_kept_round": kept, "validation": validation})
        save_topological_agent(folder / "agent.pt", ckpt)
        shutil.copyfile(folder / "agent.pt", self.out / "agent.pt")
        return {"rounds": json_safe(rounds), "kept_round": kept, "validation": validation}

    def _vec_env(self) -> Any:
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        from autonav.envs import ImageNavEnv
        from autonav.envs.vector import make_vec_env
        from autonav.utils.threads import configure_threads

        ppo = self.topo.ppo
        cfg = dataclasses.replace(self.topo.task.env_config(self.config.sim), num_scenes=ppo.scenes,
                                  episodes_per_scene=ppo.episodes_per_scene)
        fns = [partial(ImageNavEnv, cfg, "train") for _ in range(ppo.num_envs)]
        if ppo.vec_env == "dummy":
            return DummyVecEnv(fns)
        if ppo.vec_env == "subproc":
            return SubprocVecEnv(fns, start_method="spawn")
        workers = min(ppo.env_workers, ppo.num_envs)
        configure_threads(processes=1 + workers)
        return make_vec_env(fns, num_workers=workers, start_method="spawn")

    def stage_ppo(self) -> dict[str, Any]:
        """PPO fine-tuning of the DAgger (else the imitation) agent, perception frozen, validating every
        ``ppo_every`` updates."""
        from torch.utils.tensorboard import SummaryWriter

        from autonav.rl import train_ppo

        il_path = self.out / "il" / "agent.pt"
        start_path = self.out / "dagger" / "agent.pt"
        if not start_path.is_file():
            start_path = il_path
        if not start_path.is_file():
            raise ConfigError(f"{il_path}: stage ppo starts from the imitation agent; run --stages il first")
        loaded = load_topological_agent(start_path)
        loaded.provenance["ppo_start"] = str(start_path.relative_to(self.out))
        agent = loaded.agent
        ppo, val = self.topo.ppo, self.topo.validation
        config = ppo.ppo_config(self.seed)
        batch = ppo.num_envs * config.num_steps
        num_updates = math.ceil(ppo.total_steps / batch)
        every = num_updates if config.anneal_lr else val.ppo_every
        boundaries = sorted({*range(every, num_updates, every), num_updates})
        history = self.out / "ppo" / "validation.json"
        validations: list[dict[str, Any]] = json.loads(history.read_text()) if history.is_file() else []
        done = {int(v["update"]) for v in validations}
        writer = SummaryWriter(str(self.out / "ppo" / "tb"))
        env = self._vec_env()
        summary: dict[str, Any] = {}
        try:
            for update in boundaries:
                if update in done:
                    continue
                agent.reset_memory()
                summary = train_ppo(agent, env, config, update * batch, self.out / "ppo", resume=True, writer=writer,
                                    progress=self.progress)
                means = self.validate(agent)
                validations.append({"update": update, "global_step": update * batch, **means})
                for name, value in means.items():
                    writer.add_scalar(f"val/{name}", value, update * batch)
                atomic_write_json(history, json_safe(validations))
            if not summary:  # every boundary was validated before an interruption: load the trained policy back
                agent.reset_memory()
                summary = train_ppo(agent, env, config, num_updates * batch, self.out / "ppo", resume=True,
                                    writer=writer, progress=False)
        finally:
            env.close()
            writer.close()
        loaded.provenance.update({"ppo_updates": num_updates, "ppo_steps": num_updates * batch,
                                  "validation": validations[-1] if validations else None})
        ckpt = dataclasses.replace(loaded, stage="ppo")
        save_topological_agent(self.out / "ppo" / "agent.pt", ckpt)
        shutil.copyfile(self.out / "ppo" / "agent.pt", self.out / "agent.pt")
        return {"updates": num_updates, "steps": num_updates * batch,
                "validation": validations[-1] if validations else None,
                "train_window": {k: summary.get(k) for k in ("episode_return", "success", "spl")}}


def run_topological_retrain(
    arch: Architecture,
    config: SearchConfig,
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
    layout = run.base.layout
    new_folder = _check_out_dir(layout, config, run.run_info)
    statuses = {s: run.status(s) for s in STAGES}
    for stage in stages:
        if statuses[stage] == "done" and not resume:
            raise ConfigError(f"{run.out}: stage {stage} is already complete; pass --resume to skip it, "
                              "or choose another --out")
        if statuses[stage] == "partial" and not resume:
            raise ConfigError(f"{run.out}: stage {stage} was interrupted; pass --resume to continue it")
    needs = {"il": [("aux", "aux/encoder.pt")] + ([("loc", "loc/localization.pt")] if memory else []),
             "dagger": [("il", "il/agent.pt")], "ppo": [("il", "il/agent.pt")], "loc": [], "aux": []}
    for stage in stages:
        for before, file in needs[stage]:
            if before not in stages and statuses[before] != "done":
                raise ConfigError(f"{run.out / file}: stage {stage} needs stage {before}; run --stages {before} first")
    if new_folder:
        _init_out_dir(layout, config, run.run_info)
        save_architecture(arch, run.out / "architecture.json", feature_dim=config.encoder.feature_dim)
        if run.loc_arch is not None:
            atomic_write_json(run.out / "loc_architecture.json", architecture_to_dict(run.loc_arch))
    record = json.loads((run.out / "architecture.json").read_text())
    summary_path = run.out / "retrain_summary.json"
    summary: dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    summary.update({"agent": "topological", "memory": memory, "arch_string": arch.to_string(),
                    "params": record["params"], "macs": record["macs"], "seed": run.seed})
    ran, skipped = [], []
    for stage in stages:
        if statuses[stage] == "done":
            skipped.append(stage)
            continue
        with stage_threads():  # each stage as if run alone: same threads and global RNG (item 7)
            torch.manual_seed(run.seed)
            summary[stage] = getattr(run, f"stage_{stage}")()
        ran.append(stage)
        atomic_write_json(summary_path, json_safe(summary))
    reached = next((s for s in reversed(STAGES) if run.status(s) == "done"), None)
    agent_path = run.out / "agent.pt"
    summary["stage_reached"] = reached
    summary["files"] = {"agent": str(agent_path) if agent_path.is_file() else None,
                        "tensorboard": [str(run.out / s / "tb") for s in STAGES if (run.out / s / "tb").is_dir()]}
    atomic_write_json(summary_path, json_safe(summary))
    validation = {s: summary[s]["validation"] for s in ("il", "dagger", "ppo")
                  if isinstance(summary.get(s), dict) and summary[s].get("validation")}
    return RetrainOutcome(out_dir=run.out, arch_string=arch.to_string(), params=int(record["params"]),
                          macs=int(record["macs"]), stages_run=ran, stages_skipped=skipped, stage_reached=reached,
                          agent_path=agent_path if agent_path.is_file() else None, validation=validation)


__all__ = ["NUM_ACTIONS", "TopologicalRetrain", "parse_topological_stages", "run_topological_retrain"]
