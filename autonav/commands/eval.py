"""`autonav eval`: score a trained agent (``agent.pt``) on unseen episodes.

    autonav eval --checkpoint runs/quick-retrain/agent.pt --split test --episodes 100 --out results.json
    autonav eval --checkpoint agent.pt --episodes-file episodes/test.json.gz --sampled --workers 2 --out r.json

Writes ``results.json`` (Success, SPL, SoftSPL, distance to goal, path length, collisions: mean and 95%
CI overall and per difficulty band, and every episode's record), ``<stem>_spl_vs_distance.png`` (seed
Figure 4, bottom) and top-down trajectory maps of the first few episodes in ``<stem>_maps/``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

EPISODES_PER_SCENE = 5
"""Generated evaluation episodes per scene (the score's variance is mostly between scenes)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    from autonav.utils.threads import EVAL_ENVS

    parser = subparsers.add_parser("eval", help="evaluate agent.pt on unseen episodes; write results.json and plots",
                                   description=__doc__.splitlines()[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog="\n".join(__doc__.splitlines()[2:5]))
    parser.add_argument("--checkpoint", required=True, help="agent.pt written by `autonav retrain`")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"),
                        help="scene split to evaluate on (default: test, never trained on)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="number of episodes (default 100; with --episodes-file: the first N, default all)")
    parser.add_argument("--episodes-file", default=None, help="Habitat-format .json.gz episodes instead of generated ones")
    parser.add_argument("--episode-seed", type=int, default=0, help="seed of the generated episodes (default 0)")
    parser.add_argument("--episodes-per-scene", type=int, default=None,
                        help="generated episodes per scene; few, since scene-to-scene variance dominates a score "
                             f"(default {EPISODES_PER_SCENE}: 100 episodes over {100 // EPISODES_PER_SCENE} scenes)")
    parser.add_argument("--scene-offset", type=int, default=None, metavar="K",
                        help="generated episodes start at the split's K-th scene, to score on scenes another "
                             "evaluation did not use (default 0)")
    parser.add_argument("--out", required=True, help="results JSON file")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--deterministic", dest="deterministic", action="store_true", default=None,
                      help="argmax actions")
    mode.add_argument("--sampled", dest="deterministic", action="store_false",
                      help="sample actions from the policy (at --temperature)")
    parser.add_argument("--temperature", type=float, default=None,
                        help="sample from softmax(logits / T) (default: as the agent was validated, its "
                             "retrain.temperature; 0 = argmax). GRU agents only")
    parser.add_argument("--seed", type=int, default=0, help="seed of sampled actions (default 0)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (0: this process; default 2)")
    parser.add_argument("--envs", type=int, default=EVAL_ENVS,
                        help="GRU agents: envs stepped side by side by the workers, with one batched forward per "
                             f"step (default {EVAL_ENVS}; 0: each worker plays whole episodes one at a time)")
    parser.add_argument("--maps", type=int, default=4, help="trajectory maps to draw (default 4)")
    parser.add_argument("--bands", default=None,
                        help="topological agent: comma-separated difficulty bands of generated episodes "
                             "(default: the agent's task bands, medium = 3-5 m)")
    parser.add_argument("--max-nodes", default=None,
                        help="topological agent: node limit N of the graph memory for this evaluation "
                             "(an integer or 'inf'; default: as trained)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from autonav.episodes import BANDS, generate_episodes, load_episodes
    from autonav.errors import ConfigError
    from autonav.retrain.agent import load_agent
    from autonav.retrain.evaluate import (
        agent_search_config,
        check_split,
        evaluate_agent,
        format_table,
        json_safe,
        scene_record,
        summarize,
        task_config,
    )
    from autonav.retrain.plots import plot_spl_vs_distance, save_trajectory_maps
    from autonav.utils.checkpoint import atomic_write_json

    check_episode_options(args)
    if args.workers < 0 or args.maps < 0 or args.envs < 0:
        raise ConfigError("--workers, --envs and --maps: expected >= 0")
    out = Path(args.out)
    if out.suffix != ".json":
        raise ConfigError(f"--out {out}: expected a .json file name")
    from autonav.utils.checkpoint import load_checkpoint

    state = load_checkpoint(args.checkpoint)
    from autonav.topological.checkpoint import is_topological_checkpoint

    if is_topological_checkpoint(state):
        from autonav.topological.cli import run_topological_eval

        return run_topological_eval(args, state)
    if args.bands is not None or args.max_nodes is not None:
        raise ConfigError("--bands and --max-nodes: only for topological agents")
    agent = load_agent(args.checkpoint)
    temperature = acting_temperature(args, agent.config)
    config = agent_search_config(agent, args.checkpoint)
    task = task_config(config)
    if args.episodes_file is not None:
        episodes = load_episodes(args.episodes_file, sim_config=config.sim)
        episodes = episodes[: args.episodes] if args.episodes is not None else episodes
        check_split(episodes, args.split, args.episodes_file)
    else:
        episodes = generate_episodes(args.split, args.episodes or 100, seed=args.episode_seed, bands=list(BANDS),
                                     episodes_per_scene=args.episodes_per_scene, sim_config=config.sim,
                                     scene_offset=args.scene_offset)

    start, load = time.perf_counter(), _load_average()
    with tqdm(total=len(episodes), desc=f"eval {args.split}", unit="ep", disable=args.no_progress) as bar:
        result = evaluate_agent(agent, episodes, task, temperature=temperature, workers=args.workers,
                                envs=args.envs, seed=args.seed, split=args.split,
                                record_trajectories=args.maps > 0, progress=bar.update)
    seconds = time.perf_counter() - start

    report = summarize(result.records)
    plot = plot_spl_vs_distance({f"{agent.arch.to_string()} ({agent.stage})": result.records},
                                out.with_name(f"{out.stem}_spl_vs_distance.png"))
    maps = save_trajectory_maps(episodes, result.records, result.trajectories or {}, config.sim,
                                out.with_name(f"{out.stem}_maps"), args.maps, task.success_distance)
    document = {
        "checkpoint": str(args.checkpoint), "arch_string": agent.arch.to_string(), "stage": agent.stage,
        "blind": agent.blind, "split": args.split, "mode": "deterministic" if temperature == 0 else "sampled",
        "temperature": temperature, "seed": args.seed, "episodes_file": args.episodes_file, "episode_seed": args.episode_seed,
        **scene_record(args, episodes),
        "num_episodes": len(episodes), "workers": args.workers, "seconds": round(seconds, 2),
        "load_average": load, **report, "files": {"spl_vs_distance": str(plot), "maps": [str(p) for p in maps]},
    }
    atomic_write_json(out, json_safe(document))
    print(f"{agent.arch.to_string()} after {agent.stage}{' (blind)' if agent.blind else ''}: {len(episodes)} "
          f"{args.split} episodes, {document['mode']} actions, {seconds:.1f} s with {args.workers} workers "
          f"(load average {load})")
    print(format_table(report))
    print(f"results {out}\nplot    {plot}\nmaps    {out.with_name(f'{out.stem}_maps')}")
    return 0


def acting_temperature(args: argparse.Namespace, agent_config: dict | None) -> float:
    """The evaluation's action rule: 0 (argmax) or a sampling temperature.

    ``--deterministic`` is 0, ``--sampled`` is ``--temperature`` or 1; with neither, ``--temperature`` or the
    agent's own ``retrain.temperature`` (agents written before that setting existed were validated argmax).
    """
    from autonav.errors import ConfigError

    if args.temperature is not None:
        if args.deterministic:
            raise ConfigError("--temperature: not with --deterministic (argmax)")
        if not 0.0 <= args.temperature <= 10.0:
            raise ConfigError(f"--temperature: expected 0 (argmax) or a value in (0, 10], got {args.temperature}")
        return float(args.temperature)
    if args.deterministic is True:
        return 0.0
    if args.deterministic is False:
        return 1.0
    retrain = (agent_config or {}).get("retrain") or {}
    return float(retrain.get("temperature", 0.0))


def check_episode_options(args: argparse.Namespace) -> None:
    """The episode-set options of both agents' evaluations; fills in the defaults of generated sets."""
    from autonav.errors import ConfigError

    if args.episodes is not None and args.episodes < 1:
        raise ConfigError(f"--episodes: expected >= 1, got {args.episodes}")
    if args.episodes_file is not None:
        if args.scene_offset is not None or args.episodes_per_scene is not None:
            raise ConfigError("--scene-offset and --episodes-per-scene: only for generated episodes, "
                              "not with --episodes-file")
        return
    if args.episodes_per_scene is None:
        args.episodes_per_scene = EPISODES_PER_SCENE
    if args.scene_offset is None:
        args.scene_offset = 0
    if args.episodes_per_scene < 1:
        raise ConfigError(f"--episodes-per-scene: expected >= 1, got {args.episodes_per_scene}")
    if args.scene_offset < 0:
        raise ConfigError(f"--scene-offset: expected >= 0, got {args.scene_offset}")


def _load_average() -> list[float] | None:
    import os

    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None
