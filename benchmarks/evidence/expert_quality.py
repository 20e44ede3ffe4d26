"""Quality of the shortest-path expert on unseen (val) scenes: success, SPL and a geodesic sanity check.

Start/goal pairs with a geodesic distance in [1.5, 10] m are sampled with the simulator; the expert acts
until it calls STOP or 500 steps pass; success means stopping within 0.2 m (geodesic) of the goal.
Targets: success >= 0.99, SPL >= 0.90. The sanity check "walked >= 0.97 x geodesic" compares the walked
path plus the geodesic distance left at STOP (at most the 0.2 m success radius, by the triangle inequality
at least the start's true geodesic) with the reported geodesic: a smaller value would mean the geodesic
overestimates. The raw walked/geodesic minimum is printed too.

    python benchmarks/evidence/expert_quality.py                 # 10 scenes x 10 pairs (< 2 minutes)
    python benchmarks/evidence/expert_quality.py --scenes 50 --pairs 20
    python benchmarks/evidence/expert_quality.py --render-speed     # also: simulator step+render vs raw getCameraImage

The render-speed check replays one random trajectory twice, interleaved in chunks: once as bare
``getCameraImage`` calls with precomputed matrices (the floor of what any renderer can cost), once through
``Simulator.step`` + ``Simulator.render`` (kinematics, collision, camera maths, depth conversion); the target
is a ratio >= 0.8.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from autonav.sim.agent import Action, AgentState
from autonav.sim.expert import ShortestPathExpert
from autonav.sim.simulator import SimConfig, Simulator
from autonav.sim.splits import scene_seeds


def sample_pair(sim: Simulator, rng: np.random.Generator, lo: float, hi: float) -> tuple[tuple[float, float], tuple[float, float], float]:
    """A start/goal pair whose geodesic distance lies in [lo, hi] metres."""
    for _ in range(1000):
        goal = sim.sample_navigable_point(rng)
        start = sim.sample_navigable_point(rng)
        d = sim.geodesic_distance(start, goal)
        if lo <= d <= hi:
            return start, goal, d
    raise RuntimeError(f"scene {sim.scene.seed}: no pair with geodesic in [{lo}, {hi}] m")


def run_episode(sim: Simulator, start: tuple[float, float], goal: tuple[float, float], yaw: float, max_steps: int, radius: float) -> tuple[bool, float, float, int, int]:
    """(success, walked length, geodesic left at the end, steps, collisions) of one expert episode."""
    expert = ShortestPathExpert(sim, goal, goal_radius=radius)
    sim.set_state(AgentState(start[0], start[1], yaw))
    walked, collisions, steps = 0.0, 0, 0
    while steps < max_steps:
        a = expert.action(sim.state)
        steps += 1
        if a == Action.STOP:
            break
        before = sim.state
        collisions += sim.step(a)
        walked += math.hypot(sim.state.x - before.x, sim.state.y - before.y)
    left = sim.geodesic_distance(sim.state.position, goal)
    success = steps <= max_steps and a == Action.STOP and left < radius
    return success, walked, left, steps, collisions


def render_speed(seed: int, steps: int = 300, chunk: int = 50, width: int = 64, height: int = 64) -> tuple[float, float]:
    """(raw getCameraImage frames/s, Simulator step+render frames/s) along the same random trajectory."""
    import pybullet as p

    sim = Simulator(seed, SimConfig(width=width, height=height))
    rng = np.random.default_rng(seed)
    actions = [int(a) for a in rng.integers(0, 3, size=steps)]
    start = sim.state
    poses = []
    for a in actions:
        sim.step(a)
        poses.append(sim.state)
    r = sim.renderer
    c = r.client
    h = sim.config.camera_height
    views = [c.computeViewMatrix((s.x, s.y, h), (s.x + math.cos(s.yaw), s.y + math.sin(s.yaw), h), (0, 0, 1)) for s in poses]
    raw_t = sim_t = 0.0
    sim.set_state(start)
    for k in range(0, steps, chunk):
        t0 = time.perf_counter()
        for v in views[k : k + chunk]:
            c.getCameraImage(width, height, viewMatrix=v, projectionMatrix=r._projection, shadow=0,
                             renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK)
        t1 = time.perf_counter()
        for a in actions[k : k + chunk]:
            sim.step(a)
            sim.render()
        t2 = time.perf_counter()
        raw_t += t1 - t0
        sim_t += t2 - t1
    sim.close()
    return steps / raw_t, steps / sim_t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--split", default="val")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=500)
    ap.add_argument("--radius", type=float, default=0.2)
    ap.add_argument("--render-speed", action="store_true", help="also time step+render against raw rendering")
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    succ, spls, ratios, raw_ratios, steps_all, coll_all = [], [], [], [], [], []
    build_times, geo_times = [], []
    t_all = time.perf_counter()
    for seed in scene_seeds(args.split, args.scenes):
        t0 = time.perf_counter()
        sim = Simulator(seed, SimConfig())
        t1 = time.perf_counter()
        sim.geodesic.get(sim.sample_navigable_point(rng))  # graph build + one goal field
        t2 = time.perf_counter()
        build_times.append(t1 - t0)
        geo_times.append(t2 - t1)
        for _ in range(args.pairs):
            start, goal, geo = sample_pair(sim, rng, 1.5, 10.0)
            yaw = float(rng.uniform(-math.pi, math.pi))
            ok, walked, left, steps, coll = run_episode(sim, start, goal, yaw, args.max_steps, args.radius)
            succ.append(ok)
            spls.append(float(ok) * geo / max(walked, geo))
            ratios.append((walked + left) / geo)
            raw_ratios.append(walked / geo)
            steps_all.append(steps)
            coll_all.append(coll)
            if not ok:
                print(f"  failure: scene {seed} start {start} goal {goal} geodesic {geo:.2f} left {left:.2f} steps {steps}")
        sim.close()
    n = len(succ)
    print(f"expert on {args.scenes} {args.split} scenes x {args.pairs} pairs = {n} episodes")
    print(f"success            {np.mean(succ):.4f}   (target >= 0.99)")
    print(f"SPL                {np.mean(spls):.4f}   (target >= 0.90)")
    print(f"min (walked+left)/geodesic {np.min(ratios):.4f}   (target >= 0.97)")
    print(f"min walked/geodesic        {np.min(raw_ratios):.4f}   (stops up to {args.radius} m early)")
    print(f"mean steps {np.mean(steps_all):.1f}, mean collisions per episode {np.mean(coll_all):.2f}")
    print(f"scene generation + occupancy per scene: mean {np.mean(build_times)*1000:.0f} ms, max {np.max(build_times)*1000:.0f} ms")
    print(f"geodesic graph + first field per scene: mean {np.mean(geo_times)*1000:.0f} ms, max {np.max(geo_times)*1000:.0f} ms")
    print(f"total {time.perf_counter() - t_all:.1f} s")
    ok = np.mean(succ) >= 0.99 and np.mean(spls) >= 0.90 and np.min(ratios) >= 0.97
    if args.render_speed:
        rates = [render_speed(seed) for seed in scene_seeds(args.split, 3)]
        raw, full = (float(np.sum(v)) for v in zip(*rates))
        print(f"render 64x64: raw getCameraImage {raw / 3:.0f} frames/s, step+render {full / 3:.0f} steps/s, ratio {full / raw:.2f} (target >= 0.8)")
        ok = ok and full / raw >= 0.8
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
