"""Evaluation speed of a trained agent: batched vector-env layouts against one-episode-per-worker, in one run.

    python benchmarks/speed/eval_speed.py --checkpoint runs/nav2/runs/baseline/seed0/dagger/agent.pt \
        [--episodes 40] [--layouts 2x4 2x4g2 2x8g2] [--temperature T] [--json out.json]

On the same ``test`` episodes (the agent's own step limit; actions as the agent was validated unless
``--temperature`` says otherwise) it times, side by side:

* ``per-episode``: the old path, ``evaluate_agent(envs=0, workers=2)``: two processes, each playing
  whole episodes with one env and a batch-1 forward per step;
* every layout ``WxK``: ``evaluate_agent(envs=W*K, workers=W)``, the envs stepped by W shared-memory
  worker processes and one batched encoder + GRU forward per step in this process; ``WxKgG`` splits
  them into G groups stepped as a pipeline (one group's forward while the others render);
* the renderer's ceiling: bare ``getCameraImage`` at the agent's image size, frames/s x cores, measured
  again just before every mode (as ``benchmarks/speed/rollout_speed.py`` does).

It prints env steps/s, the ratio to the ceiling (issue 12 asks >= 0.5), the speed-up over
``per-episode``, seconds per 100 episodes, and whether the per-episode records equal the old path's
(they should: the same per-episode samplers, and the batched forward agrees to float rounding).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from autonav.bench.render_rate import RAW_FRAMES, raw_rate, raw_views
from autonav.retrain.agent import load_agent
from autonav.retrain.evaluate import agent_task, evaluate_agent, make_episodes
from autonav.sim.simulator import Simulator
from autonav.sim.splits import scene_seeds
from autonav.utils.threads import available_cores, configure_threads


def parse_layout(text: str) -> tuple[int, int, int]:
    """``WxK`` or ``WxKgG``: W workers with K envs each, stepped as G pipelined groups (default 1)."""
    layout, _, groups = text.partition("g")
    workers, sep, per_worker = layout.partition("x")
    if (not sep or not workers.isdigit() or not per_worker.isdigit() or int(per_worker) < 1
            or (groups and (not groups.isdigit() or int(groups) < 1))):
        raise argparse.ArgumentTypeError(f"layout {text!r}: expected WxK or WxKgG, e.g. 2x4 or 2x4g2")
    return int(workers), int(per_worker), int(groups or 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True, help="a GRU agent.pt")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--layouts", type=parse_layout, nargs="+", default=[(2, 4, 1), (2, 4, 2), (2, 8, 2)])
    parser.add_argument("--temperature", type=float, default=None, help="default: the agent's retrain.temperature")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    configure_threads(processes=1, threads=1)  # the learner's forward: one thread beside the env workers
    load_before = os.getloadavg()
    agent = load_agent(args.checkpoint)
    spec = agent_task(agent, str(args.checkpoint))  # the agent's own camera, step limit and reward
    temperature = agent.acting_temperature() if args.temperature is None else args.temperature
    task = spec.env_config()
    episodes = make_episodes("test", args.episodes, 0, spec.sim)
    sim = Simulator(int(scene_seeds("test", 1)[0]), spec.sim)
    views = raw_views(sim, RAW_FRAMES, seed=0)
    raw_rate(sim, views[:20])
    cores = available_cores()

    modes: list[tuple[str, int, int, int]] = [("per-episode", 2, 0, 1)] + [
        (f"{w}x{k}" + (f"g{g}" if g > 1 else ""), w, w * k, g) for w, k, g in args.layouts]
    rows, reference = [], None
    for name, workers, envs, groups in modes:
        raw, _ = raw_rate(sim, views)
        started = time.perf_counter()
        result = evaluate_agent(agent, episodes, task, temperature=temperature, workers=workers, envs=envs, split="test",
                                groups=groups)
        seconds = time.perf_counter() - started
        records = [r.as_dict() for r in result.records]
        steps = sum(r["steps"] for r in records)
        reference = records if reference is None else reference
        row = {"mode": name, "workers": workers, "envs": envs, "seconds": seconds, "steps": steps,
               "steps_per_s": steps / seconds, "raw_fps": raw, "ratio": steps / seconds / (raw * cores),
               "seconds_per_100_episodes": 100 * seconds / len(episodes), "same_records": records == reference}
        rows.append(row)
        base = rows[0]["steps_per_s"]
        print(f"{name:>11}: {steps} steps in {seconds:5.1f} s = {row['steps_per_s']:4.0f} steps/s | raw {raw:4.0f} fps x "
              f"{cores} cores, ratio {row['ratio']:.3f} | x{row['steps_per_s'] / base:.2f} over per-episode | "
              f"{row['seconds_per_100_episodes']:.0f} s per 100 episodes | same records: {row['same_records']}",
              flush=True)
    sim.close()
    best = max(rows[1:], key=lambda r: r["steps_per_s"]) if len(rows) > 1 else rows[0]
    load_after = os.getloadavg()
    print(f"best layout {best['mode']}: ratio {best['ratio']:.3f}, x{best['steps_per_s'] / rows[0]['steps_per_s']:.2f} "
          f"over per-episode; temperature {temperature:g}, {len(episodes)} episodes, torch threads "
          f"{torch.get_num_threads()}; load avg {load_before[0]:.2f} -> {load_after[0]:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "temperature": temperature,
                                         "load_avg_1m_before_after": [load_before[0], load_after[0]], "rows": rows},
                                        indent=2) + "\n")


if __name__ == "__main__":
    main()
