"""Speed of the embedded simulator's task layer, measured side by side in one run.

    python benchmarks/speed/sim_speed.py [--size 64] [--steps 300] [--rounds 3] [--scenes 5] [--json out.json]

(a) Single-process ``PointNavEnv`` steps/s at ``size`` x ``size`` RGB-D divided by the raw
    ``getCameraImage`` rate for the same scene, size and poses (target >= 0.8: the task layer may cost at
    most a quarter of the rasterisation).
(b) Two worker processes vs one, env steps/s ratio (target >= 1.7 on 2 free cores): each worker steps its
    own ``PointNavEnv``, as the workers of an asynchronous sampler do. Printed beside it, the same ratio
    through SB3's ``SubprocVecEnv``, which steps its workers in lock-step: every step waits for the slower
    worker and the main process, so it scales less than the simulator does.
(c) Scene build (scene + occupancy grid + geodesic graph) and first goal field, seconds per scene, and the
    resident memory of one environment process.

Measurements alternate (A, B, A, B, ...) and the median of the per-round ratios is reported, so a load
spike from other processes hits both sides of a ratio rather than one. (a) is also given per CPU second
of the process (``time.process_time``; PyBullet DIRECT renders on the calling thread), which other
processes on the machine barely disturb. The machine's load average is
printed with the numbers because (b) in particular is meaningless on busy cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from functools import partial
from pathlib import Path

import numpy as np
import pybullet as p

from autonav.envs import PointNavConfig, PointNavEnv
from autonav.episodes import Episode, generate_episodes
from autonav.sim.agent import AgentState
from autonav.sim.renderer import SceneRenderer, vertical_fov
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import parse_scene_id, scene_seeds


def rss_mb(pid: int | None = None) -> float:
    """Resident set size of a process in MiB (Linux ``/proc``)."""
    status = Path(f"/proc/{pid or os.getpid()}/status").read_text()
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def env_rate(env: PointNavEnv, episode: Episode, actions: np.ndarray) -> tuple[float, float]:
    """Env steps/s replaying ``actions`` (resets on episode end count as part of the cost):
    ``(per wall second, per CPU second of this process)``."""
    env.reset(options={"episode": episode})
    steps = len(actions)
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset(options={"episode": episode})
    return steps / (time.perf_counter() - t0), steps / (time.process_time() - c0)


def raw_render_rate(scene_seed: int, cfg: SimConfig, poses: list, steps: int) -> tuple[float, float]:
    """Bare ``getCameraImage`` calls (no numpy post-processing) at ``steps`` poses of a real trajectory."""
    renderer = SceneRenderer(Simulator(scene_seed, cfg).scene, cfg.width, cfg.height, cfg.hfov, cfg.near, cfg.far)
    client = renderer.client
    proj = client.computeProjectionMatrixFOV(
        fov=vertical_fov(cfg.hfov, cfg.width, cfg.height), aspect=cfg.width / cfg.height, nearVal=cfg.near, farVal=cfg.far
    )
    views = []
    for k in range(steps):
        s = poses[k % len(poses)]
        yaw = s.yaw
        eye = (s.x, s.y, cfg.camera_height)
        views.append(client.computeViewMatrix(eye, (s.x + np.cos(yaw), s.y + np.sin(yaw), cfg.camera_height), (0, 0, 1)))
    t0, c0 = time.perf_counter(), time.process_time()
    for view in views:
        client.getCameraImage(
            cfg.width, cfg.height, viewMatrix=view, projectionMatrix=proj, shadow=0,
            renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
        )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    renderer.close()
    return steps / wall, steps / cpu


def trajectory_poses(env: PointNavEnv, episode: Episode, actions: np.ndarray) -> list:
    """Poses the environment renders while replaying ``actions`` (deterministic), so the raw renderer
    rasterises exactly the views the environment does (render cost depends strongly on the view)."""
    env.reset(options={"episode": episode})
    poses = []
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        poses.append(env.sim.state)  # type: ignore[union-attr]
        if terminated or truncated:
            env.reset(options={"episode": episode})
    return poses


def vec_rate(num_workers: int, cfg: PointNavConfig, episodes: list[Episode], steps: int) -> tuple[float, list[float]]:
    """Env steps/s of an SB3 SubprocVecEnv (default start method) and its workers' RSS in MiB."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    make = partial(PointNavEnv, cfg, "val", episodes)
    vec = SubprocVecEnv([make] * num_workers)
    try:
        vec.reset()
        rng = np.random.default_rng(0)
        for _ in range(20):  # warm-up: scene builds and first renders
            vec.step(rng.integers(0, 3, size=num_workers))
        t0 = time.perf_counter()
        for _ in range(steps):
            vec.step(rng.integers(0, 3, size=num_workers))
        rate = steps * num_workers / (time.perf_counter() - t0)
        rss = [rss_mb(proc.pid) for proc in vec.processes]
    finally:
        vec.close()
    return rate, rss


def _worker_rate(job: tuple[PointNavConfig, list[Episode], int, float]) -> tuple[float, float, int]:
    """One worker process: warm up, wait for the common start time, step; returns (start, end, steps)."""
    cfg, episodes, steps, start_at = job
    env = PointNavEnv(cfg, "val", episodes)
    rng = np.random.default_rng(os.getpid())
    env.reset()
    for _ in range(20):
        env.step(int(rng.integers(3)))
    while time.time() < start_at:
        time.sleep(0.001)
    t0 = time.time()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
        if terminated or truncated:
            env.reset()
    t1 = time.time()
    env.close()
    return t0, t1, steps


def _render_worker_rate(job: tuple[PointNavConfig, list[Episode], int, float]) -> tuple[float, float, int]:
    """One worker process doing nothing but ``getCameraImage`` (via the renderer): the scaling ceiling."""
    cfg, episodes, steps, start_at = job
    sim = Simulator(parse_scene_id(episodes[0].scene_id), cfg.sim)
    sim.set_state(AgentState(*episodes[0].start_xy, episodes[0].start_yaw))
    for _ in range(20):
        sim.render()
    while time.time() < start_at:
        time.sleep(0.001)
    t0 = time.time()
    for _ in range(steps):
        sim.render()
    t1 = time.time()
    sim.close()
    return t0, t1, steps


def process_rate(pool: object, num_workers: int, cfg: PointNavConfig, episodes: list[Episode], steps: int,
                 worker: object = _worker_rate) -> float:
    """Steps/s of ``num_workers`` independent worker processes started together (pool kept warm)."""
    start_at = time.time() + 1.5  # past the workers' env construction and warm-up
    runs = pool.map(worker, [(cfg, episodes, steps, start_at)] * num_workers)  # type: ignore[attr-defined]
    return sum(r[2] for r in runs) / (max(r[1] for r in runs) - min(r[0] for r in runs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64, help="image side in pixels (default: 64)")
    parser.add_argument("--steps", type=int, default=300, help="steps per measurement (default: 300)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per ratio (default: 3)")
    parser.add_argument("--scenes", type=int, default=5, help="scenes timed for (c) (default: 5)")
    parser.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    args = parser.parse_args()

    t_start = time.perf_counter()
    load_before = os.getloadavg()
    sim_cfg = SimConfig(width=args.size, height=args.size)
    cfg = PointNavConfig(sim=sim_cfg)
    episodes = generate_episodes("val", 2, seed=0, bands="hard")
    episode = episodes[0]
    seed = parse_scene_id(episode.scene_id)
    rng = np.random.default_rng(0)

    # (a) env vs raw getCameraImage, same scene, same poses, alternating.
    env = PointNavEnv(cfg, "val", episodes)
    actions = rng.integers(0, 3, size=args.steps)
    poses = trajectory_poses(env, episode, actions)
    env_rates, raw_rates, env_cpu, raw_cpu = [], [], [], []
    for _ in range(args.rounds):
        wall, cpu = env_rate(env, episode, actions)
        env_rates.append(wall)
        env_cpu.append(cpu)
        wall, cpu = raw_render_rate(seed, sim_cfg, poses, args.steps)
        raw_rates.append(wall)
        raw_cpu.append(cpu)
    ratios_a = [e / r for e, r in zip(env_rates, raw_rates)]
    ratios_a_cpu = [e / r for e, r in zip(env_cpu, raw_cpu)]
    env_rss = rss_mb()
    env.close()

    # (b) SubprocVecEnv 2 workers vs 1 worker, alternating.
    vec_steps = max(50, args.steps // 2)
    ones, twos, worker_rss = [], [], []
    for _ in range(max(1, args.rounds - 1)):
        r1, rss1 = vec_rate(1, cfg, episodes, vec_steps)
        r2, rss2 = vec_rate(2, cfg, episodes, vec_steps)
        ones.append(r1)
        twos.append(r2)
        worker_rss += rss1 + rss2
    ratios_b = [b / a for a, b in zip(ones, twos)]

    # (b) the simulator's own scaling: independent worker processes, 1 vs 2, alternating.
    import multiprocessing as mp

    proc_ones, proc_twos, raw_ratios = [], [], []
    with mp.get_context("spawn").Pool(2) as pool:
        for _ in range(args.rounds):
            proc_ones.append(process_rate(pool, 1, cfg, episodes, args.steps * 2))
            proc_twos.append(process_rate(pool, 2, cfg, episodes, args.steps * 2))
            raw_one = process_rate(pool, 1, cfg, episodes, args.steps * 2, _render_worker_rate)
            raw_ratios.append(process_rate(pool, 2, cfg, episodes, args.steps * 2, _render_worker_rate) / raw_one)
    ratios_proc = [b / a for a, b in zip(proc_ones, proc_twos)]

    # (c) scene build + first geodesic field per scene (no renderer: that is built on the first render).
    build_s, field_s = [], []
    for s in scene_seeds("val", args.scenes):
        t0 = time.perf_counter()
        sim = Simulator(s, sim_cfg)
        t1 = time.perf_counter()
        sim.distance_field(sim.sample_navigable_point(np.random.default_rng(s)))
        t2 = time.perf_counter()
        build_s.append(t1 - t0)
        field_s.append(t2 - t1)
        sim.close()

    result = {
        "size": args.size,
        "load_avg_1m_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "cpu_count": os.cpu_count(),
        "a_env_steps_per_s": [round(v, 1) for v in env_rates],
        "a_raw_get_camera_image_per_s": [round(v, 1) for v in raw_rates],
        "a_ratio_median": round(statistics.median(ratios_a), 3),
        "a_env_steps_per_cpu_s": [round(v, 1) for v in env_cpu],
        "a_raw_per_cpu_s": [round(v, 1) for v in raw_cpu],
        "a_ratio_cpu_time_median": round(statistics.median(ratios_a_cpu), 3),
        "b_process_1_worker_steps_per_s": [round(v, 1) for v in proc_ones],
        "b_process_2_workers_steps_per_s": [round(v, 1) for v in proc_twos],
        "b_process_ratio_median": round(statistics.median(ratios_proc), 3),
        "b_raw_render_process_ratio_median": round(statistics.median(raw_ratios), 3),
        "b_subproc_1_worker_steps_per_s": [round(v, 1) for v in ones],
        "b_subproc_2_workers_steps_per_s": [round(v, 1) for v in twos],
        "b_ratio_median": round(statistics.median(ratios_b), 3),
        "c_scene_build_s_mean": round(statistics.mean(build_s), 4),
        "c_first_goal_field_s_mean": round(statistics.mean(field_s), 4),
        "c_env_rss_mib_main_process": round(env_rss, 1),
        "c_env_rss_mib_worker_max": round(max(worker_rss), 1) if worker_rss else None,
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    print(f"(a) env {statistics.median(env_rates):.0f} steps/s vs raw getCameraImage {statistics.median(raw_rates):.0f}/s "
          f"at {args.size}x{args.size}: ratio {result['a_ratio_median']:.3f} wall-clock, "
          f"{result['a_ratio_cpu_time_median']:.3f} per CPU second (target >= 0.8)")
    print(f"(b) worker processes: 1 worker {statistics.median(proc_ones):.0f} steps/s, 2 workers "
          f"{statistics.median(proc_twos):.0f} steps/s: ratio {result['b_process_ratio_median']:.3f} (target >= 1.7); "
          f"raw rendering alone scales {result['b_raw_render_process_ratio_median']:.3f} on this machine")
    print(f"    SB3 SubprocVecEnv (lock-step) 1 worker {statistics.median(ones):.0f} steps/s, 2 workers {statistics.median(twos):.0f} steps/s: "
          f"ratio {result['b_ratio_median']:.3f} (cpus {os.cpu_count()}, "
          f"load avg {result['load_avg_1m_before_after'][0]} -> {result['load_avg_1m_before_after'][1]})")
    print(f"(c) scene build {result['c_scene_build_s_mean'] * 1000:.0f} ms + first goal field "
          f"{result['c_first_goal_field_s_mean'] * 1000:.0f} ms per scene; env RSS {result['c_env_rss_mib_main_process']:.0f} MiB "
          f"(benchmark process), worker RSS max {result['c_env_rss_mib_worker_max']} MiB")
    print(json.dumps(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
