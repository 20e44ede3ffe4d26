"""Rollout speed of the shared-memory vector env against the renderer's ceiling, measured in one run.

    python benchmarks/speed/rollout_speed.py [--size 64] [--seconds 1] [--rounds 3] [--envs-per-worker 1 2 4 8]
                                       [--workers 1 2] [--learner-threads N] [--json out.json]
                                       [--checkpoint AGENT.pt [--groups 1 2]] [--raw-scenes N]

With ``--checkpoint`` it also times PPO's own :class:`~autonav.rl.RolloutCollector` with that trained agent
(1 and 2 pipelined env groups), with the cores' busy share and the CPU milliseconds per env step spent
in the env workers and in the learner: the accounting behind issue 12's ceiling.

For every layout (W worker processes x K envs each) it measures, side by side:

* the ceiling: bare ``getCameraImage`` calls at ``size`` x ``size`` RGB-D in this process (as
  ``benchmarks/speed/sim_speed.py`` measures it), frames/s x the cores this process may use, re-measured
  just before every vec-env measurement (rounds alternate raw, vec, raw, vec, ...; the median of the
  per-round ratios is reported), so a load change hits both sides of a ratio;
* env steps/s of :class:`~autonav.envs.vector.SharedMemoryVecEnv` of ``PointNavEnv`` (train scenes,
  sampled episodes) with random actions;
* the same with one batched forward of the SplitNet baseline encoder per step over all W x K
  observations (``autonav export --baseline``, built with ``build_encoder``; the precision of
  :mod:`autonav.utils.precision`, ``auto``), the learner's cost in a rollout.

The ratio printed is env steps/s / (raw frames/s x cores): the share of the renderer's limit a rollout
reaches (issue 12 asks >= 0.5). Beside it, per CPU second: env steps per CPU second of all the
rollout's processes / raw frames per CPU second, the share of the work that is rendering. On busy
cores the wall-clock ratio falls (the raw loop is one process, the rollout several competing for the
same cores), the CPU ratio barely moves. The best layout by the encoder ratio is printed last, with the load
average before and after (the ratios mean little on cores other processes are using).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.bench.render_rate import RAW_FRAMES, raw_rate, raw_views
from autonav.envs import PointNavConfig, PointNavEnv
from autonav.envs.vector import SharedMemoryVecEnv, make_vec_env_groups
from autonav.policy import IN_CHANNELS
from autonav.search_space import baseline_architecture, build_encoder
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import scene_seeds
from autonav.utils.precision import autocast_context, resolve_precision
from autonav.utils.threads import available_cores, configure_threads

def cpu_seconds(pids: list[int]) -> float:
    """CPU time (user + system) of this process and of ``pids`` so far, from ``/proc``."""
    ticks = os.sysconf("SC_CLK_TCK")
    total = time.process_time()
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    return total


def encoder_input(obs: dict[str, np.ndarray]) -> torch.Tensor:
    """(N, 4, H, W) RGB-D in [0, 1] from a batch of ``PointNavEnv`` observations."""
    rgb = torch.from_numpy(obs["rgb"]).permute(0, 3, 1, 2).float().div_(255.0)
    depth = torch.from_numpy(obs["depth"]).permute(0, 3, 1, 2)
    return torch.cat([rgb, depth], dim=1)


def vec_rate(vec: SharedMemoryVecEnv, obs: dict[str, np.ndarray], seconds: float, rng: np.random.Generator,
             encoder: torch.nn.Module | None, precision: str) -> tuple[float, float, dict[str, np.ndarray]]:
    """Env steps/s over ``seconds`` from ``obs`` on: random actions, after one batched encoder forward if
    given; returns steps per wall second, steps per CPU second of all its processes, and the last
    observations (the rollout goes on from them)."""
    n = vec.num_envs
    steps = 0
    pids = [proc.pid for proc in vec.processes]
    c0 = cpu_seconds(pids)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if encoder is not None:
            with torch.inference_mode(), autocast_context(precision, "cpu"):
                encoder(encoder_input(obs))
        obs, _, _, _ = vec.step(rng.integers(0, 3, size=n))
        steps += n
    wall = time.perf_counter() - t0
    return steps / wall, steps / (cpu_seconds(pids) - c0), obs


def measure_layout(workers: int, per_worker: int, cfg: PointNavConfig, seconds: float, rounds: int,
                   encoder: torch.nn.Module, precision: str, sim: Simulator, views: list[Any],
                   learner_threads: int | None) -> dict[str, float]:
    """One layout: ``rounds`` x (raw, random, raw, encoder), each ratio against the raw rate just before it."""
    cores = available_cores()
    threads = configure_threads(processes=1 + workers, threads=learner_threads)
    vec = SharedMemoryVecEnv([partial(PointNavEnv, cfg, "train") for _ in range(workers * per_worker)], workers)
    rng = np.random.default_rng(workers * 100 + per_worker)
    found: dict[str, list[float]] = {}

    def add(**values: float) -> None:
        for key, value in values.items():
            found.setdefault(key, []).append(value)

    try:
        vec.seed(0)
        _, _, obs = vec_rate(vec, vec.reset(), 0.5, rng, encoder, precision)  # warm-up: renders, kernels
        for _ in range(rounds):
            for mode, net in (("random", None), ("encoder", encoder)):
                raw, raw_cpu = raw_rate(sim, views)
                rate, rate_cpu, obs = vec_rate(vec, obs, seconds, rng, net, precision)
                add(raw_fps=raw, raw_fps_cpu=raw_cpu, **{f"{mode}_sps": rate, f"{mode}_ratio": rate / (raw * cores),
                                                         f"{mode}_cpu_ratio": rate_cpu / raw_cpu})
    finally:
        vec.close()
    row: dict[str, float] = {"workers": workers, "envs_per_worker": per_worker, "learner_threads": threads}
    return row | {key: statistics.median(values) for key, values in found.items()}


def agent_views(checkpoint: Path, cfg: PointNavConfig, count: int) -> tuple[Simulator, list[Any]]:
    """The view matrices a trained agent renders in its own episodes: ``count`` steps of one in-process
    ``PointNavEnv`` (kept in its first scene) driven by PPO's collector with the agent (sampled actions),
    and that env's simulator.

    Rendering is pixel-bound (overdraw and texturing), so its cost depends on what is in view: an agent
    that walks down corridors sees more than a random pose that often faces a wall. The renderer's
    ceiling for a rollout is therefore also measured on the rollout's own views."""
    import dataclasses

    from stable_baselines3.common.vec_env import DummyVecEnv

    from autonav.policy import Agent
    from autonav.retrain.agent import load_agent
    from autonav.rl import RolloutCollector

    trained = load_agent(checkpoint)
    agent = Agent(trained.view, trained.policy, trained.channels, freeze_encoder=True).eval()
    env = PointNavEnv(dataclasses.replace(cfg, num_scenes=1, episodes_per_scene=10**9), "train")
    collector = RolloutCollector(agent, DummyVecEnv([lambda: env]), 1, torch.Generator().manual_seed(0))
    collector.reset(seed=0)
    views: list[Any] = []
    for _ in range(count):
        collector.collect()
        sim = env.sim
        assert sim is not None
        state, h = sim.state, sim.config.camera_height
        views.append(sim.renderer.client.computeViewMatrix(
            (state.x, state.y, h), (state.x + np.cos(state.yaw), state.y + np.sin(state.yaw), h), (0, 0, 1)))
    assert env.sim is not None
    return env.sim, views


def collector_rate(checkpoint: Path, cfg: PointNavConfig, workers: int, per_worker: int, groups: int,
                   seconds: float, rounds: int, sim: Simulator, views: list[Any]) -> dict[str, float]:
    """PPO's own :class:`~autonav.rl.RolloutCollector` with a trained agent (encoder, GRU, sampled actions):
    ``rounds`` x (raw, collect for ``seconds``), each ratio against the raw rate just before it."""
    from autonav.policy import Agent
    from autonav.retrain.agent import load_agent
    from autonav.rl import RolloutCollector

    cores = available_cores()
    configure_threads(processes=1 + workers)
    trained = load_agent(checkpoint)
    agent = Agent(trained.view, trained.policy, trained.channels, freeze_encoder=True).eval()
    fns = [partial(PointNavEnv, cfg, "train") for _ in range(workers * per_worker)]
    envs = make_vec_env_groups(fns, workers, groups, start_method="spawn")
    ratios, rates, raws, busy, worker_ms, learner_ms = [], [], [], [], [], []
    pids = [proc.pid for vec in envs for proc in vec.processes]
    try:
        collector = RolloutCollector(agent, envs if groups > 1 else envs[0], 16, torch.Generator().manual_seed(0))
        collector.reset(seed=0)
        collector.collect()  # warm-up: scene builds, kernels
        for _ in range(rounds):
            raw, _ = raw_rate(sim, views)
            steps, t0, c0, m0 = 0, time.perf_counter(), cpu_seconds(pids), time.process_time()
            while time.perf_counter() - t0 < seconds:
                rollout, _ = collector.collect()
                steps += rollout.num_steps * rollout.num_envs
            wall = time.perf_counter() - t0
            rate = steps / wall
            ratios.append(rate / (raw * cores))
            rates.append(rate)
            raws.append(raw)
            total, learner = cpu_seconds(pids) - c0, time.process_time() - m0
            busy.append(total / (wall * cores))
            worker_ms.append((total - learner) / steps * 1e3)
            learner_ms.append(learner / steps * 1e3)
    finally:
        for vec in envs:
            vec.close()
    return {"workers": workers, "envs_per_worker": per_worker, "groups": groups, "raw_fps": statistics.median(raws),
            "collector_sps": statistics.median(rates), "collector_ratio": statistics.median(ratios),
            "cpu_busy": statistics.median(busy), "worker_cpu_ms_per_step": statistics.median(worker_ms),
            "learner_cpu_ms_per_step": statistics.median(learner_ms)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=1.0, help="measuring time per round and mode")
    parser.add_argument("--rounds", type=int, default=3, help="alternating raw / vec rounds per layout")
    parser.add_argument("--learner-threads", type=int, default=None,
                        help="intra-op threads of the encoder forward (default: the thread policy's)")
    parser.add_argument("--envs-per-worker", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    parser.add_argument("--checkpoint", type=Path,
                        help="a trained agent.pt: also time PPO's RolloutCollector with it, 1 and 2 env groups")
    parser.add_argument("--groups", type=int, nargs="+", default=[1, 2], help="env groups for --checkpoint")
    parser.add_argument("--raw-scenes", type=int, default=0,
                        help="also print the raw render rate over this many train scenes (it varies by scene)")
    args = parser.parse_args()

    load_before = os.getloadavg()
    t_start = time.perf_counter()
    cfg = PointNavConfig(sim=SimConfig(width=args.size, height=args.size))
    sim = Simulator(int(scene_seeds("train", 1)[0]), cfg.sim)
    views = raw_views(sim, RAW_FRAMES, seed=0)
    raw_rate(sim, views[:20])  # warm-up
    torch.manual_seed(0)
    encoder = build_encoder(baseline_architecture(IN_CHANNELS, args.size), 256).eval()
    precision = resolve_precision("auto")
    rows = []
    for workers in args.workers:
        for per_worker in args.envs_per_worker:
            row = measure_layout(workers, per_worker, cfg, args.seconds, args.rounds, encoder, precision, sim, views,
                                 args.learner_threads)
            rows.append(row)
            print(f"W={workers} K={per_worker:<2} raw {row['raw_fps']:4.0f} fps x {available_cores()} cores | random "
                  f"{row['random_sps']:4.0f} steps/s ratio {row['random_ratio']:.3f} (per CPU s "
                  f"{row['random_cpu_ratio']:.3f}) | + encoder ({precision}, {row['learner_threads']} thr) "
                  f"{row['encoder_sps']:4.0f} steps/s ratio {row['encoder_ratio']:.3f} (per CPU s "
                  f"{row['encoder_cpu_ratio']:.3f})", flush=True)
    if args.raw_scenes > 0:
        spread = []
        for seed in scene_seeds("train", args.raw_scenes):
            other = Simulator(int(seed), cfg.sim)
            other_views = raw_views(other, 60, seed=0)
            raw_rate(other, other_views[:10])
            spread.append(raw_rate(other, other_views)[0])
            other.close()
        print(f"raw getCameraImage over {len(spread)} train scenes: {min(spread):.0f}-{max(spread):.0f} fps, harmonic "
              f"mean {len(spread) / sum(1 / r for r in spread):.0f} (the ratios use the first scene's)", flush=True)
    collector_rows = []
    if args.checkpoint is not None:
        own_sim, own = agent_views(args.checkpoint, cfg, RAW_FRAMES)
        randoms = raw_views(own_sim, RAW_FRAMES, seed=0)
        raw_rate(own_sim, own[:20])
        rates = [(raw_rate(own_sim, randoms)[0], raw_rate(own_sim, own)[0]) for _ in range(3)]
        random_fps, own_fps = (statistics.median(r[i] for r in rates) for i in (0, 1))
        print(f"raw getCameraImage in the trained agent's scene: random navigable poses {random_fps:.0f} fps, the "
              f"agent's own views {own_fps:.0f} fps ({own_fps / random_fps:.2f}x)", flush=True)
        own_sim.close()
        for per_worker in args.envs_per_worker:
            for groups in args.groups:
                row = collector_rate(args.checkpoint, cfg, max(args.workers), per_worker, groups, args.seconds * 3,
                                     args.rounds, sim, views)
                row["own_view_ratio"] = row["collector_ratio"] * random_fps / own_fps
                collector_rows.append(row)
                print(f"trained agent, PPO collector: W={row['workers']} K={per_worker:<2} groups={groups} raw "
                      f"{row['raw_fps']:4.0f} fps | {row['collector_sps']:4.0f} steps/s ratio "
                      f"{row['collector_ratio']:.3f} (to the agent's own views: {row['own_view_ratio']:.3f}) | cores busy "
                      f"{row['cpu_busy']:.0%}; CPU ms per env step: env workers {row['worker_cpu_ms_per_step']:.2f}, "
                      f"learner {row['learner_cpu_ms_per_step']:.2f}", flush=True)
    sim.close()
    best = max(rows, key=lambda r: r["encoder_ratio"])
    load_after = os.getloadavg()
    print(f"best for {available_cores()} cores (with encoder): W={best['workers']} x K={best['envs_per_worker']} "
          f"{best['encoder_sps']:.0f} steps/s, ratio {best['encoder_ratio']:.3f} (random actions: "
          f"{best['random_ratio']:.3f}); raw median {statistics.median(r['raw_fps'] for r in rows):.0f} fps; "
          f"load avg {load_before[0]:.2f} -> {load_after[0]:.2f}; {time.perf_counter() - t_start:.0f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"size": args.size, "load_avg_1m_before_after": [load_before[0], load_after[0]],
                                         "precision": precision, "rows": rows,
                                         "collector_rows": collector_rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
