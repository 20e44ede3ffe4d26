"""The seed's measurements of the DSAC agent (``benchmarks/evidence/dsac.py``): trials, and their statistics.

Two studies, each a set of independent trials (:mod:`autonav.utils.trials`), one retrain folder per trial:

* **nav** - on the config's scenes and targets, per seed: DAgger with feed-forward heads (``dagger``), with LSTM
  heads (``dagger-lstm``), DAgger + symmetry (``dagger-sym``) and A2C from scratch (``a2c``). Each is scored on
  the run's held-out starts to the trained targets (path length in steps and SPL; seed Tables 1 and 3), and its
  validation history is its convergence curve: validation path length against training env steps (Fig. 4).
* **grid** - on one scene, DAgger with and without symmetry trained on 1, 2, 4 or 8 targets, scored on new targets
  1, 2, 4 and 8 actions from a trained one (:func:`autonav.dsac.targets.new_targets`): success within the step
  limit, 500 in the seed (§5.2.2).

Every trial resumes from its folder and caches its scores (``scores.json``), so an interrupted study continues.
The statistics (:func:`steps_to_reach`, :func:`convergence`, :func:`paired`) are plain functions of the results.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from autonav.metrics import mean_ci95, proportion_ci95
from autonav.utils.trials import Trial

NAV_METHODS: dict[str, tuple[list[str], list[str]]] = {
    "dagger": (["dagger"], ["dsac.model.head=feedforward", "dsac.dagger.symmetry=false"]),
    "dagger-lstm": (["dagger"], ["dsac.model.head=lstm", "dsac.dagger.symmetry=false"]),
    "dagger-sym": (["dagger"], ["dsac.model.head=feedforward", "dsac.dagger.symmetry=true"]),
    "a2c": (["a2c"], ["dsac.model.head=feedforward", "dsac.a2c.start=fresh"]),
}
"""nav methods: the stages each runs and the config keys that make it."""
SCORING = 3
"""Version of what a trial's ``scores.json`` holds (a cache of another version is recomputed)."""
GRID_TARGETS: tuple[int, ...] = (1, 2, 4, 8)
GRID_STEPS: tuple[int, ...] = (1, 2, 4, 8)

SCALES: dict[str, dict[str, Any]] = {
    "small": {
        "nav": ["dsac.scenes=[0]", "dsac.targets_per_scene=2", "dsac.task.max_steps=200",
                "dsac.task.max_start_distance=3.0", "dsac.dagger.rounds=6", "dsac.dagger.demo_episodes=12",
                "dsac.dagger.episodes=16", "dsac.dagger.iterations=150", "dsac.a2c.total_steps=10000",
                "dsac.a2c.num_envs=4", "dsac.a2c.validate_every=50", "dsac.validation.episodes_per_target=4",
                "dsac.validation.eval_episodes_per_target=8"],
        "grid": ["dsac.scenes=[0]", "dsac.task.max_steps=500", "dsac.task.max_start_distance=3.0",
                 "dsac.dagger.rounds=3", "dsac.dagger.demo_episodes=8", "dsac.dagger.episodes=8",
                 "dsac.dagger.iterations=80", "dsac.validation.episodes_per_target=1"],
        "new_targets": 4, "new_episodes": 1,
    },
    "full": {
        "nav": ["dsac.a2c.total_steps=1000000", "dsac.a2c.validate_every=500", "dsac.a2c.checkpoint_every=500",
                "dsac.validation.eval_episodes_per_target=10"],
        "grid": ["dsac.scenes=[0]", "dsac.task.max_steps=500", "dsac.task.max_start_distance=0.0",
                 "dsac.dagger.rounds=8", "dsac.dagger.episodes=32", "dsac.validation.episodes_per_target=2"],
        "new_targets": 8, "new_episodes": 3,
    },
}
"""Config overrides of the two studies at each scale (on top of the ``--config`` file), and the new-target
sample of the grid: ``new_targets`` new targets per distance (dealt over the trained ones) x ``new_episodes``."""


@dataclass(frozen=True)
class TrialSpec:
    """What one trial runs (plain data, so it travels to Ray workers)."""

    study: str
    """``nav`` or ``grid``."""
    method: str
    seed: int
    config: str
    overrides: tuple[str, ...]
    stages: tuple[str, ...]
    arch: str
    targets: int = 0
    """grid: training targets."""
    new_targets: int = 0
    new_episodes: int = 0
    steps: tuple[int, ...] = field(default_factory=tuple)


def plan(config: str, arch: str, scale: str, seeds: Sequence[int], methods: Sequence[str], studies: Sequence[str],
         extra: Sequence[str], out: Path) -> list[Trial]:
    """The trials of the requested studies, one folder each under ``out``."""
    preset = SCALES[scale]
    trials = []
    for seed in seeds:
        if "nav" in studies:
            for method in methods:
                stages, keys = NAV_METHODS[method]
                spec = TrialSpec("nav", method, seed, config, (*preset["nav"], *keys, *extra), tuple(stages), arch)
                trials.append(Trial(f"nav/{method}/seed{seed}", out / "nav" / method / f"seed{seed}", spec))
        if "grid" in studies:
            for n in GRID_TARGETS:
                for sym in (False, True):
                    method = "dagger-sym" if sym else "dagger"
                    keys = [f"dsac.targets_per_scene={n}", f"dsac.dagger.symmetry={str(sym).lower()}",
                            "dsac.model.head=feedforward"]
                    spec = TrialSpec("grid", method, seed, config, (*preset["grid"], *keys, *extra), ("dagger",),
                                     arch, n, preset["new_targets"], preset["new_episodes"], GRID_STEPS)
                    trials.append(Trial(f"grid/{n}/{method}/seed{seed}", out / "grid" / f"{n}targets" / method /
                                        f"seed{seed}", spec))
    return trials


def run_trial(trial: Trial) -> dict[str, Any]:
    """Train (or resume) the trial's agent, then score it (cached in ``scores.json``); its summary."""
    import dataclasses

    import torch

    from autonav.dsac.agent import load_dsac_agent
    from autonav.dsac.stages import run_dsac_retrain
    from autonav.experiment import load_experiment_config
    from autonav.search_space import load_architecture

    spec: TrialSpec = trial.args
    torch.set_num_threads(1)
    config = dataclasses.replace(load_experiment_config(spec.config, spec.overrides), seed=spec.seed)
    arch = load_architecture(spec.arch)
    started, cpu = time.perf_counter(), time.process_time()
    resume = (trial.out / "config.yaml").is_file()
    outcome = run_dsac_retrain(arch, config, trial.out, stages=list(spec.stages), resume=resume, progress=False)
    train_seconds, train_cpu = _training_time(trial.out, time.perf_counter() - started, time.process_time() - cpu,
                                              bool(outcome.stages_run))
    agent_path = trial.out / "agent.pt"
    cache = trial.out / "scores.json"
    stamp = {"scoring": SCORING, "agent_mtime": agent_path.stat().st_mtime_ns, "new_targets": spec.new_targets,
             "new_episodes": spec.new_episodes, "steps": list(spec.steps)}
    if cache.is_file():
        cached = json.loads(cache.read_text())
        if cached.get("stamp") == stamp:
            return {**cached, "train_seconds": train_seconds, "train_cpu_seconds": train_cpu, "eval_seconds": 0.0}
    agent = load_dsac_agent(agent_path)
    started = time.perf_counter()
    scores = _grid_scores(agent, config, spec) if spec.study == "grid" else _nav_scores(agent, config, trial.out)
    result = {"stamp": stamp, "trial": trial.name, "study": spec.study, "method": spec.method, "seed": spec.seed,
              "targets": spec.targets, "train_seconds": train_seconds, "train_cpu_seconds": train_cpu,
              "eval_seconds": time.perf_counter() - started, "curve": curve_of(trial.out, spec.stages[-1]), **scores}
    from autonav.utils.checkpoint import atomic_write_json
    from autonav.utils.json_data import json_safe

    atomic_write_json(cache, json_safe(result))
    return json.loads(json.dumps(json_safe(result)))


def _training_time(out: Path, wall: float, cpu: float, ran: bool) -> tuple[float, float]:
    """Wall and CPU seconds of the trial's training over every call that trained (``train_time.json``), so a
    rerun that finds the stages done reports the first run's time, not its own few milliseconds."""
    from autonav.utils.checkpoint import atomic_write_json

    path = out / "train_time.json"
    before = json.loads(path.read_text()) if path.is_file() else {"wall": 0.0, "cpu": 0.0}
    if ran:
        before = {"wall": before["wall"] + wall, "cpu": before["cpu"] + cpu}
        atomic_write_json(path, before)
    return float(before["wall"]), float(before["cpu"])


def _rows(records: Sequence[Any]) -> list[dict[str, float]]:
    keep = ("success", "spl", "steps", "expert_steps", "expert_success", "path_ratio")
    return [{"episode_id": r.episode_id, **{k: float(r.as_dict()[k]) for k in keep}} for r in records]


def _nav_scores(agent: Any, config: Any, out: Path) -> dict[str, Any]:
    from autonav.dsac.evaluate import evaluate_dsac
    from autonav.episodes import load_episodes

    episodes = load_episodes(out / "episodes" / "eval.json.gz", sim_config=config.sim)
    result = evaluate_dsac(agent.model, episodes, config.dsac.task.env_config(config.sim),
                           temperature=agent.temperature, seed=config.seed, envs=config.dsac.validation.envs)
    return {"episodes": _rows(result.records)}


def grid_episodes(agent: Any, config: Any, spec: TrialSpec) -> dict[int, list[Any]]:
    """New-target episodes per distance: ``spec.new_targets`` new targets ``k`` actions from the trained ones
    (dealt round-robin), ``spec.new_episodes`` random starts each; drawn from ``(seed, k)`` alone, so the runs
    with and without symmetry of a seed and target count are scored on the same episodes."""
    from autonav.dsac.targets import SceneSims, draw_start, episode_to, new_targets

    task = config.dsac.task
    sims = SceneSims(config.sim)
    out: dict[int, list[Any]] = {}
    try:
        for k in spec.steps:
            rng = np.random.default_rng([spec.seed, 4049, k, len(agent.targets)])
            episodes = []
            for j in range(spec.new_targets):
                base = agent.targets[j % len(agent.targets)]
                sim = sims(base.scene_id)
                found = new_targets(sim, base, k, 1, rng, min_separation=task.success_distance)
                found = [t for t in found if sim.grid.largest_component[sim.grid.world_to_cell(t.xy)]]
                for target in found:
                    for e in range(spec.new_episodes):
                        start = draw_start(sim, target, task.min_start_distance, task.max_start_distance, rng)
                        episodes.append(episode_to(target, start, f"new{k}-{j}-{e}", sim, -1))
            out[k] = episodes
    finally:
        sims.close()
    return out


def _grid_scores(agent: Any, config: Any, spec: TrialSpec) -> dict[str, Any]:
    """Success on the new targets; the plain DAgger trial also scores the untrained network (same targets, same
    episodes, sampled actions: close to a random walk), the chance level a 500-step budget leaves."""
    from autonav.dsac.agent import fresh_agent
    from autonav.dsac.evaluate import evaluate_dsac

    env_config = config.dsac.task.env_config(config.sim)
    untrained = fresh_agent(agent.arch, agent.feature_dim, agent.targets, agent.scenes, config.dsac.model,
                            agent.task, agent.temperature, config.seed) if spec.method == "dagger" else None
    scores: dict[str, Any] = {"new_targets": {}, "untrained": {}}
    for k, episodes in grid_episodes(agent, config, spec).items():
        for key, who in (("new_targets", agent), ("untrained", untrained)):
            if who is not None:
                result = evaluate_dsac(who.model, episodes, env_config, temperature=agent.temperature,
                                       seed=config.seed, envs=config.dsac.validation.envs)
                scores[key][str(k)] = _rows(result.records)
    return scores


def curve_of(out: Path, stage: str) -> list[dict[str, float]]:
    """The trial's convergence curve: ``(env_steps, steps, spl, success)`` at each validation of ``stage``."""
    path = out / stage / "validation.json"
    if not path.is_file():
        return []
    items = json.loads(path.read_text())
    if stage == "dagger":
        return [{"env_steps": float(r["env_steps_total"]), **{k: r["validation"][k] for k in ("steps", "spl",
                                                                                             "success")}}
                for r in items]
    return [{"env_steps": float(v["env_steps"]), **{k: v[k] for k in ("steps", "spl", "success")}} for v in items]


# -- statistics -------------------------------------------------------------------------------------------
def steps_to_reach(curve: Sequence[Mapping[str, float]], path_length: float) -> float | None:
    """Env steps at the first validation whose path length is at most ``path_length`` (None: never)."""
    return next((float(p["env_steps"]) for p in curve if p["steps"] <= path_length), None)


def convergence(curves: Mapping[str, Sequence[Mapping[str, float]]], reference: str = "a2c",
                fast: Sequence[str] = ("dagger", "dagger-sym")) -> dict[str, Any]:
    """The seed's "50x", both ways, for one seed's curves: the env steps each ``fast`` method needs to reach the
    ``reference``'s final path length, and whether the reference reaches each fast method's final one."""
    ref = curves.get(reference) or []
    out: dict[str, Any] = {}
    for name in fast:
        curve = curves.get(name) or []
        if not ref or not curve:
            continue
        final_ref, final_fast = ref[-1]["steps"], curve[-1]["steps"]
        need = steps_to_reach(curve, final_ref)
        ref_need = steps_to_reach(ref, final_ref)
        back = steps_to_reach(ref, final_fast)
        out[name] = {"reference_final": final_ref, "final": final_fast, "steps_to_reference_final": need,
                     "reference_steps_to_its_final": ref_need,
                     "ratio": (ref_need / need) if need and ref_need else None,
                     "reference_budget": ref[-1]["env_steps"], "reference_reaches_final": back is not None,
                     "reference_steps_to_final": back,
                     "ratio_to_final": (back / curve[-1]["env_steps"]) if back else None}
    return out


def seed_means(values: Mapping[int, Sequence[float]]) -> dict[str, float]:
    """Mean and 95% t-CI over seeds of each seed's mean."""
    return mean_ci95([float(np.mean(v)) for v in values.values() if len(v)])


def paired(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]], key: str) -> list[float]:
    """``b - a`` of ``key`` on the same episodes (matched by id)."""
    by_id = {r["episode_id"]: r for r in a}
    return [float(r[key]) - float(by_id[r["episode_id"]][key]) for r in b if r["episode_id"] in by_id]


def _ci(stats: Mapping[str, float], digits: int = 1) -> str:
    if stats.get("n", 0) == 0 or stats["mean"] is None or math.isnan(stats["mean"]):
        return "-"
    ci = stats["ci95"]
    return f"{stats['mean']:.{digits}f}" + ("" if ci is None or math.isnan(ci) else f" ± {ci:.{digits}f}")


def nav_table(results: Sequence[Mapping[str, Any]]) -> tuple[list[str], dict[str, Any]]:
    """Trained targets: path length, shortest path, ratio, SPL, success per method (95% CIs over seeds), the
    paired FF - LSTM difference, and the convergence ratios (seed Tables 1 and 3, Fig. 4)."""
    nav = [r for r in results if r["study"] == "nav"]
    methods = [m for m in NAV_METHODS if any(r["method"] == m for r in nav)]
    by = {(r["method"], r["seed"]): r for r in nav}
    seeds = sorted({r["seed"] for r in nav})
    lines = ["## Trained targets (held-out starts)", "",
             "Path length in steps (an episode that never reaches its target counts its whole step limit); the "
             "shortest path is the expert's own step count from the same start (episodes the expert does not "
             "finish have no reference and are left out of these three columns). Mean ± 95% CI over seeds of each "
             "seed's mean; Success and SPL (all episodes) likewise.", "",
             "| Method | Seeds | Path length | Shortest path | Ratio | Success | SPL | Env steps "
             "| Train wall / CPU s |",
             "| --- | --: | --: | --: | --: | --: | --: | --: | --: |"]
    summary: dict[str, Any] = {}
    for m in methods:
        every = {s: by[(m, s)]["episodes"] for s in seeds if (m, s) in by}
        rows = {s: [e for e in r if e.get("expert_success", 1.0)] for s, r in every.items()}  # with a reference
        steps = seed_means({s: [e["steps"] for e in r] for s, r in rows.items()})
        ref = seed_means({s: [e["expert_steps"] for e in r] for s, r in rows.items()})
        ratio = mean_ci95([np.mean([e["steps"] for e in r]) / max(np.mean([e["expert_steps"] for e in r]), 1e-9)
                           for r in rows.values()])
        success = seed_means({s: [e["success"] for e in r] for s, r in every.items()})
        spl = seed_means({s: [e["spl"] for e in r] for s, r in every.items()})
        dropped = sum(len(every[s]) - len(rows[s]) for s in every)
        env_steps = np.mean([by[(m, s)]["curve"][-1]["env_steps"] for s in rows if by[(m, s)]["curve"]] or [0])
        seconds = np.mean([by[(m, s)]["train_seconds"] for s in rows])
        cpu = np.mean([by[(m, s)]["train_cpu_seconds"] for s in rows])
        summary[m] = {"path_length": steps, "shortest_path": ref, "ratio": ratio, "success": success, "spl": spl,
                      "expert_failures": dropped,
                      "env_steps": float(env_steps), "train_seconds": float(seconds), "train_cpu_seconds": float(cpu)}
        lines.append(f"| {m} | {len(rows)} | {_ci(steps)} | {_ci(ref)} | {_ci(ratio, 2)} | {_ci(success, 3)} | "
                     f"{_ci(spl, 3)} | {env_steps:,.0f} | {seconds:.0f} / {cpu:.0f} |")
    if "dagger" in methods and "dagger-lstm" in methods:
        lines += ["", "Trajectory-aware (LSTM) - feed-forward heads under DAgger, paired on the same episodes:", "",
                  "| Metric | Over seeds (n seeds) | Episodes pooled (n) |", "| --- | --: | --: |"]
        diff = {}
        for key in ("steps", "spl", "success"):
            per_seed = {s: paired(by[("dagger", s)]["episodes"], by[("dagger-lstm", s)]["episodes"], key)
                        for s in seeds if ("dagger", s) in by and ("dagger-lstm", s) in by}
            pooled = mean_ci95([d for v in per_seed.values() for d in v])
            diff[key] = {"over_seeds": seed_means(per_seed), "pooled": pooled}
            lines.append(f"| {key} | {_ci(diff[key]['over_seeds'], 3)} ({len(per_seed)}) | {_ci(pooled, 3)} "
                         f"({pooled['n']}) |")
        summary["lstm_minus_ff"] = diff
    conv = {s: convergence({m: by[(m, s)]["curve"] for m in methods if (m, s) in by}) for s in seeds}
    if any(conv.values()):
        lines += ["", "## Convergence (validation path length against training env steps)", "",
                  "| Seed | Method | A2C final (its steps) | Method reaches it at | Ratio A2C / method | "
                  "Method final (its steps) | A2C reaches that? |", "| --: | --- | --: | --: | --: | --: | --- |"]
        for s, per in conv.items():
            for m, c in per.items():
                lines.append(_convergence_row(s, m, c, by[(m, s)]["curve"][-1]["env_steps"]))
        summary["convergence"] = conv
    return lines, summary


def _steps(value: float | None, none: str = "never") -> str:
    return none if value is None else f"{value:,.0f}"


def _convergence_row(seed: int, method: str, c: Mapping[str, Any], budget: float) -> str:
    ratio = "-" if c["ratio"] is None else f"{c['ratio']:.1f}x"
    back = (f"yes, at {_steps(c['reference_steps_to_final'])}" if c["reference_reaches_final"]
            else f"never, in {_steps(c['reference_budget'])}")
    return (f"| {seed} | {method} | {c['reference_final']:.1f} ({_steps(c['reference_steps_to_its_final'])}) | "
            f"{_steps(c['steps_to_reference_final'])} | {ratio} | {c['final']:.1f} ({_steps(budget)}) | {back} |")


def grid_table(results: Sequence[Mapping[str, Any]], max_steps: int) -> tuple[list[str], dict[str, Any]]:
    """The new-target study: success within the step limit per (training targets, steps away), DAgger and DAgger
    + symmetry (Wilson 95% CIs, seeds and episodes pooled) and the paired difference symmetry - plain."""
    grid = [r for r in results if r["study"] == "grid"]
    by = {(r["targets"], r["method"], r["seed"]): r for r in grid}
    seeds = sorted({r["seed"] for r in grid})
    lines = ["## New targets (success within the step limit)", "",
             f"Success within {max_steps} steps on new targets k actions from a trained one; the untrained network "
             "(chance), DAgger and DAgger + symmetry are scored on the same episodes. Proportions: Wilson 95% CI "
             "over all episodes of all seeds; "
             "difference: mean ± 95% t-CI over the paired episodes (n).", "",
             "| Training targets | Steps away | Untrained | DAgger | DAgger + symmetry | Symmetry - DAgger (n) |",
             "| --: | --: | --: | --: | --: | --: |"]
    summary: dict[str, Any] = {}
    for n in GRID_TARGETS:
        for k in GRID_STEPS:
            plain = [e for s in seeds if (n, "dagger", s) in by
                     for e in by[(n, "dagger", s)]["new_targets"].get(str(k), [])]
            sym = [e for s in seeds if (n, "dagger-sym", s) in by
                   for e in by[(n, "dagger-sym", s)]["new_targets"].get(str(k), [])]
            if not plain and not sym:
                continue
            diff = mean_ci95([d for s in seeds if (n, "dagger", s) in by and (n, "dagger-sym", s) in by
                              for d in paired(by[(n, "dagger", s)]["new_targets"].get(str(k), []),
                                              by[(n, "dagger-sym", s)]["new_targets"].get(str(k), []), "success")])
            chance = [e for s in seeds if (n, "dagger", s) in by
                      for e in by[(n, "dagger", s)].get("untrained", {}).get(str(k), [])]
            p, q = proportion_ci95([e["success"] for e in plain]), proportion_ci95([e["success"] for e in sym])
            u = proportion_ci95([e["success"] for e in chance])
            summary[f"{n}/{k}"] = {"untrained": u, "dagger": p, "dagger-sym": q, "difference": diff}
            lines.append(f"| {n} | {k} | {_wilson(u)} | {_wilson(p)} | {_wilson(q)} | {_ci(diff, 3)} ({diff['n']}) |")
    return lines, summary


def _wilson(stats: Mapping[str, float]) -> str:
    if not stats.get("n"):
        return "-"
    return f"{stats['mean']:.3f} [{stats['low']:.3f}, {stats['high']:.3f}]"


__all__ = ["GRID_STEPS", "GRID_TARGETS", "NAV_METHODS", "SCALES", "TrialSpec", "convergence", "curve_of",
           "grid_episodes", "grid_table", "nav_table", "paired", "plan", "run_trial", "seed_means", "steps_to_reach"]
