"""The BC -> RL recipe piece by piece: PPO variants from one DAgger start, paired on the same test episodes.

    python benchmarks/evidence/ppo_recipe.py --from runs/compare/runs/baseline/seed0 \\
        --variant today: \\
        --variant warmup:retrain.ppo.actor_warmup_updates=20,retrain.ppo.critic_lr_start=1e-3 \\
        --variant leash:retrain.ppo.kl_to_start_coef=0.1 \\
        [--episodes 600] [--out runs/ppo-recipe]

Each ``--variant NAME:KEY=VALUE,...`` forks the finished retrain folder ``--from`` (every stage but PPO is
copied: the same frozen encoder, BC and DAgger agents, data and validation episodes), applies the overrides
to its config and runs the PPO stage alone (`autonav retrain --stages ppo`), which resumes if interrupted.
Then the DAgger start and every variant's ``ppo/agent.pt`` and ``ppo/best/agent.pt`` play the same
``--episodes`` test episodes, and ``table.md`` gives each one's Success, SPL, collisions per episode and
SPL/Success, and its SPL minus the start's, paired, with a 95% CI. What each piece of the recipe does is the
difference between two rows run this way.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from autonav.errors import ConfigError
from autonav.utils.bench import run_main, write_report


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``NAME:KEY=VALUE,KEY=VALUE`` -> (NAME, overrides); ``NAME:`` is the config as it is."""
    name, sep, body = text.partition(":")
    if not sep or not name or not all(c.isalnum() or c in "-_" for c in name):
        raise ConfigError(f"--variant {text!r}: expected NAME:KEY=VALUE,... (NAME of letters, digits, - and _)")
    overrides = [item for item in body.split(",") if item]
    bad = [item for item in overrides if "=" not in item]
    if bad:
        raise ConfigError(f"--variant {name}: {bad[0]!r} is not KEY=VALUE")
    return name, overrides


def fork(start: Path, folder: Path, overrides: list[str]) -> Path:
    """A copy of the retrain folder ``start`` without its PPO stage, its config overridden; returns the
    config file the PPO stage is to run with (the fork's ``config.yaml``)."""
    from autonav.config import to_dict
    from autonav.experiment import load_experiment_config

    if not (folder / "config.yaml").is_file():
        shutil.copytree(start, folder, ignore=shutil.ignore_patterns("ppo", "retrain_summary.json", ".lock"),
                        dirs_exist_ok=True)
        config = load_experiment_config(start / "config.yaml", overrides)
        (folder / "config.yaml").write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
    return folder / "config.yaml"


def scores(agent_path: Path, episodes: list, config: Any, workers: int) -> dict[str, list[float]]:
    """Per-episode Success, SPL and collisions of one agent on ``episodes`` (its own validated action rule)."""
    from autonav.retrain.agent import load_agent
    from autonav.retrain.evaluate import evaluate_agent, task_config

    agent = load_agent(agent_path)
    result = evaluate_agent(agent, episodes, task_config(config.sim, config.retrain),
                            temperature=config.retrain.temperature, workers=workers, split="test")
    rows = [r.as_dict() for r in result.records]
    return {k: [float(r.get(k, 0.0)) for r in rows] for k in ("success", "spl", "collisions")}


def row(name: str, s: dict[str, list[float]], start: dict[str, list[float]] | None) -> dict[str, Any]:
    from autonav.search.ranking import paired_difference

    success, spl = float(np.mean(s["success"])), float(np.mean(s["spl"]))
    out = {"agent": name, "success": success, "spl": spl, "collisions": float(np.mean(s["collisions"])),
           "spl_per_success": spl / success if success else float("nan")}
    if start is not None:
        out["spl_minus_start"] = paired_difference(s["spl"], start["spl"])
    return out


def run(args: argparse.Namespace) -> int:
    import torch

    from autonav.experiment import load_experiment_config
    from autonav.retrain.evaluate import make_episodes
    from autonav.retrain.stages import run_retrain
    from autonav.search_space import load_architecture

    torch.set_num_threads(1)
    start = args.start
    dagger = start / "dagger" / "agent.pt"
    if not dagger.is_file() or not (start / "architecture.json").is_file():
        raise ConfigError(f"--from {start}: needs a finished retrain folder with a DAgger agent (dagger/agent.pt)")
    variants = [parse_variant(v) for v in args.variant]
    if len({n for n, _ in variants}) != len(variants):
        raise ConfigError("--variant: two variants have the same name")
    base = load_experiment_config(start / "config.yaml")
    arch = load_architecture(start / "architecture.json")
    episodes = make_episodes("test", args.episodes, args.episode_seed, base.sim, episodes_per_scene=args.per_scene)
    args.out.mkdir(parents=True, exist_ok=True)
    start_scores = scores(dagger, episodes, base, args.workers)
    rows = [row("DAgger start", start_scores, None)]
    for name, overrides in variants:
        folder = args.out / name
        config_path = fork(start, folder, overrides)
        config = load_experiment_config(config_path)
        run_retrain(arch, config, folder, stages=["ppo"], resume=True, progress=not args.no_progress)
        for which, path in (("kept", folder / "ppo" / "agent.pt"), ("best", folder / "ppo" / "best" / "agent.pt")):
            if path.is_file():
                rows.append(row(f"{name} ({which})", scores(path, episodes, config, args.workers), start_scores))
    lines = [f"PPO variants from `{dagger}`, {len(episodes)} test episodes (unseen scenes), paired.", "",
             "| agent | Success | SPL | collisions / ep | SPL / Success | SPL − start (95% CI) |",
             "| --- | --: | --: | --: | --: | --: |"]
    for r in rows:
        d = r.get("spl_minus_start")
        diff = f"{d['mean']:+.3f} ± {d['ci95']:.3f}" if d else "-"
        lines.append(f"| {r['agent']} | {r['success']:.3f} | {r['spl']:.3f} | {r['collisions']:.1f} | "
                     f"{r['spl_per_success']:.3f} | {diff} |")
    table = "\n".join(lines) + "\n"
    print(table)
    write_report(args.out, table, {"from": str(start), "variants": dict(variants), "rows": rows})
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="start", type=Path, required=True, help="a finished retrain folder (DAgger done)")
    parser.add_argument("--variant", action="append", required=True, metavar="NAME:KEY=VALUE,...",
                        help="a PPO variant: config overrides (dotted keys), repeatable; NAME: alone is the config")
    parser.add_argument("--episodes", type=int, default=600, help="test episodes, the same for every agent")
    parser.add_argument("--per-scene", type=int, default=4, help="test episodes per unseen scene (default 4)")
    parser.add_argument("--episode-seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo-recipe"))
    return run_main("ppo_recipe", run, parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
