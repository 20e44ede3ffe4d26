"""Does the retrain protocol learn to navigate? Success / SPL after BC, after DAgger and after PPO.

    python benchmarks/navigation_quality.py --config searches/compare.yaml \\
        [--arch-searched runs/quick/architecture.json] [--seeds 3] [--episodes 200] [--out runs/navigation]

For each agent (the SplitNet baseline encoder, the blind agent, and a searched architecture if given) and
each seed, `autonav retrain` runs its stages (aux -> bc -> dagger -> ppo, at the config's budget) in
``OUT/runs/<agent>/seed<k>`` and the agent after each of BC, DAgger and PPO is scored on the same ``test``
episodes (unseen scenes, all three bands, the config's step limit, actions as ``retrain.temperature``
says: sampled by default, seeded per episode). Everything resumes: retrains continue from their
checkpoints and every evaluation is cached.

Prints and writes ``OUT/table.md``: per agent and stage, Success / SPL (mean ± 95% CI over seeds of the
per-seed means), collisions and steps per episode, and the wall time of each stage; then the paired
differences on the same episodes (DAgger - BC, PPO - DAgger, visual - blind, searched - baseline; mean ±
95% CI over episodes, seeds pooled). Also ``OUT/spl_vs_distance.png`` and ``OUT/results.json``.
``--set KEY=VALUE`` overrides a config key (dotted, YAML value) for a variant (e.g.
``--set retrain.prev_action=true``). ``--versus OTHER_OUT`` adds the paired differences of this run's
agents against another run's on the same episodes (a variant against its reference), read from
``OTHER_OUT/results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.config import from_dict
from autonav.errors import AutonavError, ConfigError
from autonav.experiment import ExperimentConfig, load_experiment_config
from autonav.metrics import mean_ci95
from autonav.retrain.agent import load_agent
from autonav.retrain.evaluate import evaluate_agent, json_safe, make_episodes, task_config
from autonav.utils.threads import EVAL_ENVS
from autonav.retrain.plots import plot_spl_vs_distance
from autonav.retrain.stages import parse_stages, run_retrain
from autonav.search_space import Architecture, baseline_architecture, load_architecture
from autonav.utils.checkpoint import atomic_write_bytes, atomic_write_json

EVAL_STAGES = ("bc", "dagger", "ppo")


def load_config(path: Path, overrides: list[str]) -> ExperimentConfig:
    """The experiment YAML with ``KEY=VALUE`` overrides (dotted keys, YAML values) applied before validation."""
    return load_experiment_config(path, overrides)


def agents(args: argparse.Namespace, size: tuple[int, int]) -> list[tuple[str, Architecture, bool]]:
    """``(slug, architecture, blind)`` of the agents asked for."""
    base = baseline_architecture(4, size)
    table = {"baseline": (base, False), "blind": (base, True)}
    if args.arch_searched is not None:
        table["searched"] = (load_architecture(args.arch_searched), False)
    wanted = [a.strip() for a in args.agents.split(",") if a.strip()]
    missing = [a for a in wanted if a not in table]
    if missing:
        raise ConfigError(f"--agents: unknown or unavailable agent {missing[0]!r} (searched needs --arch-searched)")
    return [(slug, *table[slug]) for slug in wanted]


def retrain_timed(arch: Architecture, config: ExperimentConfig, run_dir: Path, blind: bool, data_dir: Path,
                  progress: bool) -> dict[str, float]:
    """Run the retrain stage by stage (each resumes), recording the wall time of the stages run now."""
    timing_path = run_dir / "timing.json"
    timing: dict[str, float] = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    for stage in parse_stages(None, blind=blind):
        started = time.perf_counter()
        outcome = run_retrain(arch, config, run_dir, stages=[stage], blind=blind, data_dir=data_dir, resume=True,
                              progress=progress)
        if stage in outcome.stages_run:
            timing[stage] = timing.get(stage, 0.0) + time.perf_counter() - started
            atomic_write_json(timing_path, timing)
    return timing


def evaluate_cached(run_dir: Path, stage: str, episodes: list, config: ExperimentConfig, workers: int,
                    key: dict[str, Any]) -> list[dict[str, Any]] | None:
    """Per-episode records of the stage's agent on the test episodes (cached in ``eval_<stage>.json``)."""
    agent_path = run_dir / stage / "agent.pt"
    if not agent_path.is_file():
        return None
    path = run_dir / f"eval_{stage}.json"
    stamp = {**key, "agent_mtime": agent_path.stat().st_mtime_ns}
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == stamp:
            return cached["episodes"]
    started = time.perf_counter()
    result = evaluate_agent(load_agent(agent_path), episodes, task_config(config.sim, config.retrain),
                            temperature=config.retrain.temperature, workers=workers, envs=EVAL_ENVS, split="test")
    records = [r.as_dict() for r in result.records]
    atomic_write_json(path, json_safe({"key": stamp, "seconds": time.perf_counter() - started, "episodes": records}))
    return records


def _cell(values: list[float], scale: float = 1.0, digits: int = 3) -> str:
    stats = mean_ci95(values)
    if np.isnan(stats["ci95"]):
        return f"{scale * stats['mean']:.{digits}f}"
    return f"{scale * stats['mean']:.{digits}f} ± {scale * stats['ci95']:.{digits}f}"


def paired(a: dict[int, list[dict]], b: dict[int, list[dict]], metric: str = "spl") -> list[float]:
    """Per-episode differences ``a - b`` over the seeds both have (same episodes, same order)."""
    out: list[float] = []
    for seed in sorted(set(a) & set(b)):
        out.extend(float(x[metric]) - float(y[metric]) for x, y in zip(a[seed], b[seed], strict=True))
    return out


def versus_rows(results: dict[str, dict[str, dict[int, list[dict]]]], other_out: Path) -> list[str]:
    """Table rows "this run - OTHER_OUT" per agent and stage, paired over the seeds and episodes both have."""
    path = other_out / "results.json"
    if not path.is_file():
        raise ConfigError(f"{path}: --versus needs a finished navigation_quality run there")
    other = json.loads(path.read_text())["results"]
    rows = []
    for agent, stages in results.items():
        for stage, per_seed in stages.items():
            theirs = {int(k): v for k, v in other.get(agent, {}).get(stage, {}).items()}
            for seed in set(per_seed) & set(theirs):
                if [r["episode_id"] for r in per_seed[seed]] != [r["episode_id"] for r in theirs[seed]]:
                    raise ConfigError(f"{path}: {agent} seed {seed} was scored on other episodes; pass the same "
                                      "--episodes and --episode-seed")
            diff = paired(per_seed, theirs)
            if diff:
                rows.append(f"| {agent} after {stage}: this run - {other_out} | {len(diff)} | {_cell(diff)} |")
    return rows


def report(results: dict[str, dict[str, dict[int, list[dict]]]], timings: dict[str, dict[int, dict[str, float]]],
           header: str, versus_out: Path | None = None) -> str:
    """The markdown tables: per agent and stage, then the paired differences."""
    lines = [header, "", "| Agent | Stage | Seeds | Success | SPL | SoftSPL | Collisions / ep. | Steps / ep. | "
             "Stage wall time (s) |", "| --- | --- | --: | --: | --: | --: | --: | --: | --: |"]
    for agent, stages in results.items():
        for stage, per_seed in stages.items():
            seed_mean = {m: [float(np.mean([r[m] for r in recs])) for recs in per_seed.values()]
                         for m in ("success", "spl", "soft_spl", "collisions", "steps")}
            times = [t[stage] for t in timings.get(agent, {}).values() if stage in t]
            wall = f"{np.mean(times):.0f}" if times else "-"
            lines.append(f"| {agent} | {stage} | {len(per_seed)} | {_cell(seed_mean['success'])} | "
                         f"{_cell(seed_mean['spl'])} | {_cell(seed_mean['soft_spl'])} | "
                         f"{_cell(seed_mean['collisions'], digits=1)} | {_cell(seed_mean['steps'], digits=0)} | {wall} |")
    lines += ["", "Mean ± 95% CI (Student t) over seeds of each seed's mean over the episodes.", "",
              "| Paired difference (SPL, same episodes) | Episodes | Mean ± 95% CI |", "| --- | --: | --: |"]
    for agent, stages in results.items():
        for later, earlier in (("dagger", "bc"), ("ppo", "dagger"), ("ppo", "bc")):
            if later in stages and earlier in stages:
                diff = paired(stages[later], stages[earlier])
                lines.append(f"| {agent}: {later} - {earlier} | {len(diff)} | {_cell(diff)} |")
    for other in [a for a in results if a != "blind"]:
        for versus in ("blind", "baseline"):
            if versus == other or versus not in results:
                continue
            for stage in EVAL_STAGES:
                if stage in results[other] and stage in results[versus]:
                    diff = paired(results[other][stage], results[versus][stage])
                    lines.append(f"| {other} - {versus} after {stage} | {len(diff)} | {_cell(diff)} |")
    if versus_out is not None:
        lines += versus_rows(results, versus_out)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("searches/compare.yaml"), help="search YAML (budget)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (dotted; YAML value); repeatable")
    parser.add_argument("--arch-searched", type=Path, default=None, help="a searched architecture JSON")
    parser.add_argument("--agents", default="baseline,blind,searched", help="comma-separated agents to run")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds per agent (default 3)")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed .. first-seed+N-1")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    parser.add_argument("--episode-seed", type=int, default=0, help="seed of the test episodes")
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--out", type=Path, default=Path("runs/navigation"))
    parser.add_argument("--versus", type=Path, default=None, metavar="OTHER_OUT",
                        help="also print paired differences against another run's results.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        return run(args)
    except AutonavError as err:
        print(f"navigation_quality: error: {err}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    config = load_config(args.config, args.overrides)
    if args.versus is not None and not (args.versus / "results.json").is_file():
        raise ConfigError(f"{args.versus / 'results.json'}: --versus needs a finished navigation_quality run there")
    if args.arch_searched is None and "searched" in args.agents.split(","):
        args.agents = ",".join(a for a in args.agents.split(",") if a != "searched")
    size = (config.sim.height, config.sim.width)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    args.out.mkdir(parents=True, exist_ok=True)
    episodes = make_episodes("test", args.episodes, args.episode_seed, config.sim)
    key = {"episodes": len(episodes), "episode_seed": args.episode_seed, "max_steps": config.retrain.max_steps,
           "temperature": config.retrain.temperature}
    results: dict[str, dict[str, dict[int, list[dict]]]] = {}
    timings: dict[str, dict[int, dict[str, float]]] = {}
    for slug, arch, blind in agents(args, size):
        for seed in seeds:
            run_dir = args.out / "runs" / slug / f"seed{seed}"
            cfg = from_dict(ExperimentConfig, {**_plain(config), "seed": seed})
            print(f"{slug} seed {seed}: retrain in {run_dir}", flush=True)
            timings.setdefault(slug, {})[seed] = retrain_timed(arch, cfg, run_dir, blind,
                                                               args.out / "data" / f"seed{seed}", not args.no_progress)
            for stage in EVAL_STAGES:
                records = evaluate_cached(run_dir, stage, episodes, cfg, args.workers, key)
                if records is not None:
                    results.setdefault(slug, {}).setdefault(stage, {})[seed] = records
                    print(f"  {stage}: success {np.mean([r['success'] for r in records]):.3f}, "
                          f"SPL {np.mean([r['spl'] for r in records]):.3f}", flush=True)
    load = [round(v, 2) for v in os.getloadavg()]
    header = (f"# Navigation quality ({args.config}{'; ' + ', '.join(args.overrides) if args.overrides else ''})\n\n"
              f"{len(episodes)} `test` episodes (unseen scenes, bands {sorted({e.info.get('difficulty') for e in episodes})}), "
              f"{_actions(config.retrain.temperature)}, {config.retrain.max_steps}-step cap; seeds {seeds}. Wall time of this invocation "
              f"{time.perf_counter() - started:.0f} s, load average {load}.")
    table = report(results, timings, header, args.versus)
    atomic_write_bytes(args.out / "table.md", table.encode())
    finals = {slug: [r for recs in stages[list(stages)[-1]].values() for r in recs] for slug, stages in results.items()}
    curve = plot_spl_vs_distance(finals, args.out / "spl_vs_distance.png",
                                 title="SPL vs. geodesic distance on test scenes (last stage)")
    atomic_write_json(args.out / "results.json", json_safe({"config": str(args.config), "overrides": args.overrides,
                                                            "seeds": seeds, "timings": timings, "results": results,
                                                            "load_average": load}))
    print(table)
    print(f"wrote {args.out / 'table.md'}, {curve}, {args.out / 'results.json'}")
    return 0


def _actions(temperature: float) -> str:
    return "argmax actions" if temperature == 0 else f"actions sampled at temperature {temperature:g}"


def _plain(config: ExperimentConfig) -> dict[str, Any]:
    from autonav.config import to_dict

    return json.loads(json.dumps(to_dict(config)))


if __name__ == "__main__":
    sys.exit(main())
