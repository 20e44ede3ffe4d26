"""Evidence for the topological-memory agent: memory vs. no memory, searched vs. baseline F_vis, node limits.

    python benchmarks/evidence/topological_evidence.py --config searches/imagenav-topological.yaml \\
        --arch runs/quick-seed0/architecture.json \\
        [--vis-searched runs/compare/runs/searched-S/seed0 --vis-baseline runs/compare/runs/baseline/seed0] \\
        [--episodes 50] [--band-episodes 24] [--workers 2] [--out runs/topological]

Trains four agents with `autonav retrain --agent topological`'s stages (data shared in ``OUT/data``):
memory and memory-less, each with the searched encoder (``--arch``) and with SplitNet's baseline as F_vis.
F_vis's Stage 1 is adopted from PointNav retrain folders when ``--vis-*`` are given (otherwise trained);
the memory agents share one localisation network (``--loc-from``, else the first memory agent's). Then, on unseen ``test`` scenes (argmax actions):

* image-goal episodes of 3-5 m (the seed's range): Success, SPL, nodes per episode, for each agent;
* the same agents per difficulty band (easy / medium / hard);
* the node-limit sweep N in {1, 5, 15, inf} of the searched memory agent (supplement Table 3).

Writes ``OUT/table.md`` and ``OUT/results.json``; every run and evaluation is resumed / cached.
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

from autonav.retrain.evaluate import summarize
from autonav.experiment import load_experiment_config
from autonav.policy import IN_CHANNELS
from autonav.search_space import baseline_architecture, load_architecture
from autonav.topological.checkpoint import load_topological_agent
from autonav.topological.evaluate import episodes_for, evaluate_topological, node_statistics, with_capacity
from autonav.topological.stages import run_topological_retrain
from autonav.utils.bench import run_main, write_report
from autonav.utils.checkpoint import atomic_write_json
from autonav.utils.json_data import json_safe

SWEEP = ("1", "5", "15", "inf")


def _cached_eval(path: Path, key: dict[str, Any], run: Any) -> list[dict[str, Any]]:
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached["episodes"]
    started = time.perf_counter()
    rows = [r.as_dict() for r in run().records]
    atomic_write_json(path, json_safe({"key": key, "episodes": rows, "seconds": time.perf_counter() - started}))
    return rows


def _row(name: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    report = summarize(rows)
    s = report["summary"]
    return {"agent": name, "n": len(rows), "success": s["success"], "spl": s["spl"],
            "mean_steps": float(np.mean([r["steps"] for r in rows])) if rows else 0.0,
            "nodes": node_statistics(rows), "by_band": {b: {m: v[m] for m in ("success", "spl")}
                                                        for b, v in report["by_difficulty"].items()}}


def _fmt(stat: dict[str, float]) -> str:
    ci = stat.get("ci95")
    return f"{stat['mean']:.3f}" + ("" if ci is None or np.isnan(ci) else f" ± {ci:.3f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("searches/imagenav-topological.yaml"))
    parser.add_argument("--arch", type=Path, required=True, help="the searched architecture JSON (F_vis)")
    parser.add_argument("--vis-searched", type=Path, default=None, help="retrain folder with the searched F_vis's Stage 1")
    parser.add_argument("--vis-baseline", type=Path, default=None, help="retrain folder with the baseline's Stage 1")
    parser.add_argument("--loc-from", type=Path, default=None,
                        help="topological folder whose trained localisation network all memory agents adopt")
    parser.add_argument("--data-dir", type=Path, default=None, help="shared data folder (default OUT/data)")
    parser.add_argument("--stage", choices=("ppo", "dagger", "il"), default="ppo",
                        help="evaluate the agents after PPO (default), after DAgger or after imitation learning")
    parser.add_argument("--searched-only", action="store_true",
                        help="only the two agents with the searched F_vis (memory and no memory)")
    parser.add_argument("--episodes", type=int, default=50, help="3-5 m test episodes per agent (default 50)")
    parser.add_argument("--band-episodes", type=int, default=24, help="test episodes over the three bands (default 24)")
    parser.add_argument("--episode-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("runs/topological"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    return run_main("topological_evidence", _run, args)


def _run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    config = load_experiment_config(args.config)
    topo = config.topological
    size = (config.sim.height, config.sim.width)
    searched, baseline = load_architecture(args.arch), baseline_architecture(IN_CHANNELS, size)
    data = args.data_dir or args.out / "data"
    progress = not args.no_progress
    agents: dict[str, Path] = {}
    shared_loc = args.loc_from or args.out / "memory-searched"
    plan = [("memory, searched F_vis", "memory-searched", searched, True, args.vis_searched, args.loc_from),
            ("memory, baseline F_vis", "memory-baseline", baseline, True, args.vis_baseline, shared_loc),
            ("no memory, searched F_vis", "nomemory-searched", searched, False, args.vis_searched, None),
            ("no memory, baseline F_vis", "nomemory-baseline", baseline, False, args.vis_baseline, None)]
    if args.searched_only:
        plan = [p for p in plan if p[1].endswith("-searched")]
    timings: dict[str, float] = {}
    for label, slug, arch, memory, vis_from, loc_from in plan:
        t0 = time.perf_counter()
        print(f"training {label} ({arch.to_string()})", flush=True)
        outcome = run_topological_retrain(arch, config, args.out / slug, memory=memory, data_dir=data,
                                          vis_from=vis_from, loc_from=loc_from,
                                          resume=True, progress=progress)
        agents[label] = outcome.out_dir / ("agent.pt" if args.stage == "ppo" else f"{args.stage}/agent.pt")
        timings[slug] = round(time.perf_counter() - t0, 1)
        print(f"  done in {timings[slug]:.0f} s", flush=True)

    main_eps = episodes_for(topo, config.sim, "test", args.episodes, args.episode_seed)
    band_eps = episodes_for(topo, config.sim, "test", args.band_episodes, args.episode_seed + 1,
                            bands=["easy", "medium", "hard"], episodes_per_scene=4)
    key = {"episodes": args.episodes, "seed": args.episode_seed, "max_steps": topo.task.max_steps}
    band_key = {"episodes": args.band_episodes, "seed": args.episode_seed + 1, "max_steps": topo.task.max_steps}
    rows, band_rows, sweep_rows = [], [], []
    tag = "" if args.stage == "ppo" else "_il"
    for label, path in agents.items():
        agent = load_topological_agent(path).agent
        key = {**key, "agent_mtime": path.stat().st_mtime}  # a retrained agent is never scored from cache
        band_key = {**band_key, "agent_mtime": path.stat().st_mtime}
        folder = path.parent if args.stage == "ppo" else path.parent.parent
        recs = _cached_eval(folder / f"eval_test_medium{tag}.json", key, lambda a=agent: evaluate_topological(
            a, main_eps, topo, config.sim, workers=args.workers, split="test"))
        rows.append(_row(label, recs))
        recs = _cached_eval(folder / f"eval_test_bands{tag}.json", band_key, lambda a=agent: evaluate_topological(
            a, band_eps, topo, config.sim, workers=args.workers, split="test"))
        band_rows.append(_row(label, recs))
        print(f"  {label}: success {rows[-1]['success']['mean']:.3f}, spl {rows[-1]['spl']['mean']:.3f}", flush=True)
    searched_path = agents["memory, searched F_vis"]
    searched_agent = load_topological_agent(searched_path).agent
    key = {**key, "agent_mtime": searched_path.stat().st_mtime}
    for limit in SWEEP:
        capacity = topo.task.max_steps + 1 if limit == "inf" else int(limit)
        agent = with_capacity(searched_agent, capacity)
        recs = _cached_eval(args.out / "memory-searched" / f"eval_test_medium_N{limit}{tag}.json", key,
                            lambda a=agent: evaluate_topological(a, main_eps, topo, config.sim, workers=args.workers,
                                                                 split="test"))
        sweep_rows.append(_row(f"N <= {limit}", recs))

    load = [round(v, 2) for v in os.getloadavg()]
    lines = [f"# Topological-memory agent on ImageNav ({args.config}), after {args.stage.upper()}", "",
             f"Unseen `test` scenes, argmax actions, episodes cut at {topo.task.max_steps} steps, success = STOP "
             f"within {topo.task.success_distance} m. Searched F_vis {searched.to_string()}, baseline "
             f"{baseline.to_string()}. Wall time {time.perf_counter() - started:.0f} s, load average {load}.", "",
             f"## 3-5 m episodes ({args.episodes})", "",
             "| Agent | Success | SPL | mean nodes | max nodes | mean steps |", "| --- | --: | --: | --: | --: | --: |"]
    for r in rows:
        n = r["nodes"]
        lines.append(f"| {r['agent']} | {_fmt(r['success'])} | {_fmt(r['spl'])} | {n.get('mean_nodes', 0):.1f} | "
                     f"{n.get('max_nodes', 0):.0f} | {r['mean_steps']:.0f} |")
    lines += ["", f"## By difficulty band ({args.band_episodes} episodes over easy / medium / hard)", "",
              "| Agent | easy Success / SPL | medium Success / SPL | hard Success / SPL |", "| --- | --: | --: | --: |"]
    for r in band_rows:
        cells = [f"{r['by_band'][b]['success']['mean']:.3f} / {r['by_band'][b]['spl']['mean']:.3f}"
                 if b in r["by_band"] else "-" for b in ("easy", "medium", "hard")]
        lines.append(f"| {r['agent']} | " + " | ".join(cells) + " |")
    lines += ["", "## Node limit (memory agent, searched F_vis, 3-5 m episodes)", "",
              "| Limit | Success | SPL | mean nodes | max nodes |", "| --- | --: | --: | --: | --: |"]
    for r in sweep_rows:
        n = r["nodes"]
        lines.append(f"| {r['agent']} | {_fmt(r['success'])} | {_fmt(r['spl'])} | {n.get('mean_nodes', 0):.1f} | "
                     f"{n.get('max_nodes', 0):.0f} |")
    table = "\n".join(lines) + "\n"
    print(table)
    write_report(args.out, table, {"rows": rows, "bands": band_rows, "sweep": sweep_rows, "train_seconds": timings,
                                   "load_average": load}, tag=tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
