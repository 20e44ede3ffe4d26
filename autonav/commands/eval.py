"""`autonav eval`: score a trained agent (``agent.pt``) on unseen episodes.

    autonav eval --checkpoint runs/quick-retrain/agent.pt --split test --episodes 100 --out results.json
    autonav eval --checkpoint agent.pt --episodes-file episodes/test.json.gz --sampled --workers 2 --out r.json

Writes ``results.json`` (Success, SPL, SoftSPL, distance to goal, path length, collisions: mean and 95%
CI overall and per difficulty band, and every episode's record), ``<stem>_spl_vs_distance.png`` (seed
Figure 4, bottom) and top-down trajectory maps of the first few episodes in ``<stem>_maps/``.

The checkpoint's format names its agent kind in the registry (:func:`autonav.agents.kind_of_checkpoint`);
the kind loads it, reads the task spec it carries (env, step limit, reward, success distance, bands: no
experiment config is parsed) and scores it on episodes made from that spec. Flags of another kind are refused.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from autonav.config import seed_argument

EPISODES_PER_SCENE = 5
"""Generated evaluation episodes per scene (the score's variance is mostly between scenes)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    from autonav.agents import add_option_flags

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
    parser.add_argument("--episode-seed", type=seed_argument, default=0, help="seed of the generated episodes (default 0)")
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
    parser.add_argument("--seed", type=seed_argument, default=0, help="seed of sampled actions (default 0)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (0: this process; default 2)")
    parser.add_argument("--maps", type=int, default=4,
                        help="episode pictures to draw, as the agent's kind draws them (default 4)")
    parser.add_argument("--bands", default=None,
                        help="comma-separated difficulty bands of generated episodes (default: the bands of the "
                             "task the agent was trained for)")
    add_option_flags(parser, "eval")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from autonav.agents import EvalRun, kind_of_checkpoint, options_from_args
    from autonav.episodes import generate_episodes, load_episodes, parse_bands
    from autonav.errors import ConfigError, EpisodeError
    from autonav.retrain.evaluate import check_split, format_table, scene_record, summarize
    from autonav.retrain.plots import plot_spl_vs_distance
    from autonav.utils.checkpoint import atomic_write_json, load_checkpoint
    from autonav.utils.json_data import json_safe

    from autonav.utils.distributed import context
    from autonav.utils.threads import available_cores

    if context().distributed:
        raise ConfigError("autonav eval runs in one process (--workers parallelises the episodes); start it "
                          "without torchrun")
    check_episode_options(args)
    if args.workers < 0 or args.maps < 0:
        raise ConfigError("--workers and --maps: expected >= 0")
    out = Path(args.out)
    if out.suffix != ".json":
        raise ConfigError(f"--out {out}: expected a .json file name")
    check_outputs(out)
    args.workers = min(args.workers, available_cores())  # one process per core at most (a worker per episode
    # on 2 cores only adds memory: `--workers 1000` started 9 processes, +2 GB, for 8 episodes)
    try:
        bands = parse_bands(args.bands) if args.bands is not None else None
    except EpisodeError as err:
        raise ConfigError(f"--{err}") from None

    state = load_checkpoint(args.checkpoint)
    kind = kind_of_checkpoint(state, args.checkpoint)
    options = options_from_args(kind, "eval", args, f"{args.checkpoint} is a {kind.name} agent")
    agent = kind.load(args.checkpoint, state)
    task = kind.task_spec(agent, args.checkpoint)
    settings = EvalRun(checkpoint=str(args.checkpoint), split=args.split, deterministic=args.deterministic,
                       seed=args.seed, workers=args.workers, maps=args.maps)
    evaluation = kind.evaluator(agent, task, options, settings)
    bands = bands or list(task.bands)
    if args.episodes_file is not None:
        episodes = load_episodes(args.episodes_file, sim_config=task.sim)
        episodes = episodes[: args.episodes] if args.episodes is not None else episodes
        check_split(episodes, args.split, args.episodes_file)
        if task.task == "imagenav" and any(ep.goal_image_pose is None for ep in episodes):
            raise ConfigError(f"{args.episodes_file}: ImageNav needs goal_image_pose in every episode")
    else:
        episodes = generate_episodes(args.split, args.episodes or 100, seed=args.episode_seed, bands=bands,
                                     episodes_per_scene=args.episodes_per_scene, sim_config=task.sim,
                                     scene_offset=args.scene_offset)

    start, load = time.perf_counter(), _load_average()
    with tqdm(total=len(episodes), desc=f"eval {args.split}", unit="ep", disable=args.no_progress) as bar:
        result = evaluation.run(episodes, bar.update)
    seconds = time.perf_counter() - start

    report = summarize(result.records)
    plot = plot_spl_vs_distance({evaluation.label: result.records}, out.with_name(f"{out.stem}_spl_vs_distance.png"))
    pictures = evaluation.pictures(episodes, result, out)
    document = {
        "checkpoint": str(args.checkpoint), "agent": kind.name, **evaluation.fields(result), "split": args.split,
        "seed": args.seed, "episodes_file": args.episodes_file, "episode_seed": args.episode_seed,
        "bands": bands, **scene_record(args, episodes),
        "num_episodes": len(episodes), "workers": args.workers, "seconds": round(seconds, 2),
        "load_average": load, **report, "files": {"spl_vs_distance": str(plot), **pictures},
    }
    atomic_write_json(out, json_safe(document))
    first, notes = evaluation.console(result, len(episodes), seconds, load)
    print(first)
    print(format_table(report))
    for line in notes:
        print(line)
    print(f"results {out}\nplot    {plot}")
    for name, files in pictures.items():
        if files:
            print(f"{name:<8}{out.with_name(f'{out.stem}_{name}')}")
    return 0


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


def check_outputs(out: Path) -> None:
    """Refuse, before any episode is scored, an ``--out`` (or the plot and maps beside it) that cannot be written."""
    from autonav.utils.outputs import check_output_file, check_output_folder

    check_output_file(out)
    check_output_file(out.with_name(f"{out.stem}_spl_vs_distance.png"), "--out's plot")
    check_output_folder(out.with_name(f"{out.stem}_maps"), "--out's maps folder")


def _load_average() -> list[float] | None:
    import os

    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None
