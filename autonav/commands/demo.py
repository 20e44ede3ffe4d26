"""``autonav demo``: one episode driven by the shortest-path expert, as pictures and numbers.

    autonav demo --out runs/demo [--split val --seed 0] [--task pointnav|imagenav] [--episodes FILE --episode-id ID]

Writes ``map.png`` (top-down map with the trajectory), ``episode.mp4`` (RGB beside the map; a PNG strip
if this OpenCV has no mp4 codec), ``episode.json.gz`` (the episode, to replay it) and ``metrics.json``,
and prints the episode metrics. It exercises the whole embedded simulator stack in a few seconds.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from autonav.config import seed_argument
from autonav.envs import ImageNavConfig, NavEnv, PointNavConfig
from autonav.episodes import generate_episodes, load_episodes, save_episodes
from autonav.errors import EpisodeError
from autonav.evaluation import ExpertPolicy, make_env, run_episode
from autonav.sim.simulator import SimConfig
from autonav.utils.outputs import check_output_folder
from autonav.viz import MapCanvas, save_png, side_by_side, write_video


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="run the shortest-path expert on one episode; write a map PNG and a video")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder (default: runs/demo)")
    p.add_argument("--split", default="val", help="scene split of the generated episode (default: val)")
    p.add_argument("--seed", type=seed_argument, default=0, help="seed of the generated episode (default: 0)")
    p.add_argument("--task", choices=("pointnav", "imagenav"), default="pointnav", help="task (default: pointnav)")
    p.add_argument("--band", default="medium", help="difficulty band of the generated episode (default: medium)")
    p.add_argument("--episodes", type=Path, help="take the episode from this file instead of generating one")
    p.add_argument("--episode-id", help="episode id in --episodes (default: the first)")
    p.add_argument("--size", type=int, default=128, help="camera image side in pixels (default: 128)")
    p.add_argument("--fps", type=float, default=8.0, help="video frame rate (default: 8)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    check_output_folder(args.out)  # before the episode runs: a file or a read-only folder in one line
    if args.episodes is not None:
        episodes = load_episodes(args.episodes)
        if args.episode_id is not None:
            episodes = [ep for ep in episodes if ep.episode_id == str(args.episode_id)]
            if not episodes:
                raise EpisodeError(f"{args.episodes}: no episode with id {args.episode_id}")
    else:
        episodes = generate_episodes(args.split, 1, seed=args.seed, bands=args.band)
    episode = episodes[0]
    sim_cfg = SimConfig(width=args.size, height=args.size)
    config = PointNavConfig(sim=sim_cfg) if args.task == "pointnav" else ImageNavConfig(sim=sim_cfg)
    env = make_env(args.task, config, args.split, episodes=[episode])

    frames: list[np.ndarray] = []
    canvas: list[MapCanvas] = []

    def record(env: NavEnv, obs: dict[str, Any]) -> None:
        assert env.sim is not None
        if not canvas:
            canvas.append(MapCanvas(env.sim.grid, env.sim.scene, size=360))
        m = canvas[0].draw(env.trajectory, episode.start_xy, episode.goal_xy, config.success_distance)
        views = [obs["rgb"]] + ([obs["imagegoal"]] if "imagegoal" in obs else [])
        frames.append(side_by_side(np.concatenate(views, axis=1), m))

    try:
        metrics = run_episode(env, ExpertPolicy(goal_radius=config.success_distance), episode, on_step=record)
        trajectory = list(env.trajectory)
    finally:
        env.close()

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    map_path = save_png(out / "map.png", canvas[0].draw(trajectory, episode.start_xy, episode.goal_xy, config.success_distance))
    video_path = write_video(out / "episode.mp4", frames, fps=args.fps)
    source = {"episodes_file": str(args.episodes)} if args.episodes is not None else \
        {"split": args.split, "seed": args.seed, "bands": [args.band]}
    save_episodes(out / "episode.json.gz", [episode], generator=source)
    record_dict = metrics.as_dict()
    (out / "metrics.json").write_text(json.dumps(record_dict, indent=2) + "\n")
    print(
        f"episode {episode.episode_id} ({episode.scene_id}, {episode.info.get('difficulty', '?')}, "
        f"geodesic {metrics.geodesic_distance:.2f} m): success {int(metrics.success)} | spl {metrics.spl:.3f} | "
        f"soft_spl {metrics.soft_spl:.3f} | distance_to_goal {metrics.distance_to_goal:.2f} m | "
        f"path_length {metrics.path_length:.2f} m | collisions {metrics.collisions} | steps {metrics.steps}"
    )
    print(f"wrote {map_path}, {video_path}, {out / 'metrics.json'} in {time.perf_counter() - start:.1f} s")
    return 0
