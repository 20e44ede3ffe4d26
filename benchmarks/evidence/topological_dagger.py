"""Does DAgger help the topological agent? Its imitation agent against its DAgger agent on the same test episodes.

    python benchmarks/evidence/topological_dagger.py --run runs/topo [--episodes 200] [--workers 2] [--out runs/topo/dagger_eval]

``--run`` is an `autonav retrain --agent topological` folder whose ``il`` and ``dagger`` stages are done.
Both agents are scored on the same image-goal ``test`` episodes (unseen scenes, the config's task bands and
step limit, argmax actions as `autonav eval` does), and so is each DAgger round's policy (``round r``:
the round's ``policy.pt`` in the imitation agent's perception), so the test figures show what the
validation-based choice of ``dagger/agent.pt`` left behind. Prints Success / SPL per agent with 95% CIs
over episodes, the paired SPL and Success differences against the imitation agent, and the rounds'
validation and closed-loop rollout outcomes. Evaluations are cached in ``OUT`` (keyed by the agent file's mtime).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.config import from_dict
from autonav.errors import ConfigError
from autonav.metrics import mean_ci95
from autonav.experiment import ExperimentConfig
from autonav.topological.checkpoint import load_topological_agent
from autonav.topological.evaluate import episodes_for, evaluate_topological
from autonav.utils.bench import run_main
from autonav.utils.checkpoint import atomic_write_json, load_checkpoint
from autonav.utils.json_data import json_safe

STAGES = ("il", "dagger")


def _fmt(values: list[float]) -> str:
    stats = mean_ci95(values)
    return f"{stats['mean']:.3f} ± {stats['ci95']:.3f}"


def candidates(run: Path) -> dict[str, tuple[Path, Path | None]]:
    """``name -> (agent.pt, policy state or None)``: the imitation agent, the DAgger agent and every round."""
    found: dict[str, tuple[Path, Path | None]] = {stage: (run / stage / "agent.pt", None) for stage in STAGES}
    for missing in [p for p, _ in found.values() if not p.is_file()]:
        raise ConfigError(f"{missing}: missing; run `autonav retrain --agent topological --stages "
                          f"{missing.parent.name}` first")
    for policy in sorted((run / "dagger").glob("round_*/policy.pt")):
        found[f"round {int(policy.parent.name.split('_')[1])}"] = (run / "il" / "agent.pt", policy)
    return found


def scored(name: str, agent_path: Path, policy_path: Path | None, episodes: list, config: ExperimentConfig,
           workers: int, out: Path, key: dict[str, Any]) -> list[dict[str, Any]]:
    """Per-episode records of the agent on ``episodes`` (cached in ``out/eval_<name>.json``)."""
    source = policy_path or agent_path
    stamp = {**key, "agent": str(source), "agent_mtime": source.stat().st_mtime_ns}
    cache = out / f"eval_{name.replace(' ', '_')}.json"
    if cache.is_file():
        cached = json.loads(cache.read_text())
        if cached.get("key") == stamp:
            return cached["episodes"]
    started = time.perf_counter()
    agent = load_topological_agent(agent_path).agent
    if policy_path is not None:
        agent.policy.load_state_dict(load_checkpoint(policy_path)["policy"])
    result = evaluate_topological(agent, episodes, config.topological, config.sim, workers=workers, split="test")
    rows = [r.as_dict() for r in result.records]
    atomic_write_json(cache, json_safe({"key": stamp, "seconds": time.perf_counter() - started, "episodes": rows}))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="topological retrain folder (il and dagger done)")
    parser.add_argument("--episodes", type=int, default=200, help="test episodes (default 200)")
    parser.add_argument("--episode-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="default RUN/dagger_eval")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    return run_main("topological_dagger", _run, args)


def _run(args: argparse.Namespace) -> int:
    config_path = args.run / "config.yaml"
    if not config_path.is_file():
        raise ConfigError(f"{config_path}: not a retrain folder (no config.yaml)")
    import yaml

    config = from_dict(ExperimentConfig, yaml.safe_load(config_path.read_text()))
    out = args.out or args.run / "dagger_eval"
    out.mkdir(parents=True, exist_ok=True)
    topo = config.topological
    episodes = episodes_for(topo, config.sim, "test", args.episodes, args.episode_seed)
    key = {"episodes": args.episodes, "seed": args.episode_seed, "max_steps": topo.task.max_steps,
           "bands": list(topo.task.bands)}
    kept = load_topological_agent(args.run / "dagger" / "agent.pt").provenance.get("dagger_kept_round")
    rows: dict[str, list[dict[str, Any]]] = {}
    for name, (agent, policy) in candidates(args.run).items():
        if name == "dagger" and kept is not None:
            continue  # the kept policy is one of the candidates below: score it once
        rows[name] = scored(name, agent, policy, episodes, config, args.workers, out, key)
    if "dagger" not in rows:
        rows["dagger"] = rows["il" if kept == 0 else f"round {kept}"]
    lines = [f"# Topological agent: imitation vs DAgger ({args.run})", "",
             f"{args.episodes} `test` episodes (unseen scenes, bands {list(topo.task.bands)}, "
             f"{topo.task.max_steps}-step cap, argmax actions); mean ± 95% CI over episodes.", "",
             "| Agent | Success | SPL | SoftSPL | Collisions / ep. | Steps / ep. |", "| --- | --: | --: | --: | --: | --: |"]
    for name, r in rows.items():
        lines.append(f"| {name} | {_fmt([x['success'] for x in r])} | {_fmt([x['spl'] for x in r])} | "
                     f"{_fmt([x['soft_spl'] for x in r])} | {np.mean([x['collisions'] for x in r]):.1f} | "
                     f"{np.mean([x['steps'] for x in r]):.0f} |")
    lines += ["", "| Paired difference (same episodes) | Mean ± 95% CI |", "| --- | --: |"]
    for name in [n for n in rows if n != "il"]:
        for metric in ("spl", "success"):
            diff = [float(b[metric]) - float(a[metric]) for a, b in zip(rows["il"], rows[name], strict=True)]
            lines.append(f"| {name} - il, {metric} | {_fmt(diff)} |")
    history = args.run / "dagger" / "validation.json"
    if history.is_file():
        lines += ["", f"DAgger rounds (kept round: {kept}; 0 is the imitation agent):", "",
                  "| Round | beta | Aggregate demos | Rollout goal success | Val. success | Val. SPL |",
                  "| --: | --: | --: | --: | --: | --: |"]
        for r in json.loads(history.read_text()):
            lines.append(f"| {r['round']} | {r['beta']:.3f} | {r['demonstrations']} | "
                         f"{r['rollouts']['goal_success']:.3f} | {r['validation']['success']:.3f} | "
                         f"{r['validation']['spl']:.3f} |")
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
