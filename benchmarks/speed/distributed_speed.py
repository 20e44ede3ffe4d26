"""Stage 1, BC or PPO throughput: 2 gloo ranks (torch.distributed, one thread each) against 1 process, in one run.

    python benchmarks/speed/distributed_speed.py [--steps 12] [--batch 16] [--size 32] [--space S] [--local-batch-norm]
    python benchmarks/speed/distributed_speed.py --stage bc [--steps 40] [--lanes 16] [--chunk-len 16]
    python benchmarks/speed/distributed_speed.py --stage ppo [--size 64] [--envs 4] [--num-steps 32] [--updates 6]

Three layouts run one after another, each in its own spawned process(es) at one torch thread per process:
1 process with the whole global batch; 2 gloo ranks with half each, gradients all-reduced every step
(:mod:`autonav.utils.distributed`); and 2 independent processes with half each and no collectives. The
last one is what two processes reach on this machine at all, the ceiling for the ranks. The ratios against
the single process are what data parallelism buys here, all-reduce and duplicated stream reads included.

* Stage 1 (default): ``train_auxiliary`` on ``build_supernet(space, 4, 32, size)`` over the synthetic
  frame store ``tests/test_auxiliary_train.py`` builds, ``--batch`` pairs in total; BatchNorm over the
  global batch, or per rank with ``--local-batch-norm`` (``auxiliary.global_batch_norm: false``).
* ``--stage bc``: the retrain's BC update (:class:`autonav.retrain.BCTrainer`) on synthetic precomputed
  features (256-d, the retrain's GRU of 256 units), ``--lanes`` lanes in total.
* ``--stage ppo``: DD-PPO (:func:`autonav.rl.train_ppo`) on real ``PointNavEnv`` envs at ``--size``, the
  baseline encoder (frozen, random weights) and a 256-unit GRU, ``--envs`` envs in total. The envs run
  inside each process (SB3's ``DummyVecEnv``), so the single process renders on one core and the others
  on two.

Steps/s is over the steps after the first 2 (PPO: env steps/s after the first update), on rank 0's clock.
"""

from __future__ import annotations

import argparse
import os
import socket
import tempfile
import time
from pathlib import Path

import torch
import torch.multiprocessing as mp


WARMUP = 2


LAYOUTS = ("single", "ranks", "apart")
"""1 process with all the work; 2 gloo ranks sharing it; 2 independent processes with half each and no
collectives (what 2 processes reach on this machine: the ceiling of the 2 ranks)."""


def _worker(rank: int, layout: str, port: int, store: str, out: str, args: dict) -> None:
    torch.set_num_threads(1)
    if layout == "ranks":
        os.environ.update({"RANK": str(rank), "WORLD_SIZE": "2", "LOCAL_RANK": str(rank),
                           "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    if layout == "apart":  # half of the global batch, alone
        args = {**args, "batch": args["batch"] // 2, "lanes": args["lanes"] // 2, "envs": args["envs"] // 2}
    out = str(Path(out) / f"{layout}{rank}")
    from autonav.auxiliary.config import AuxiliaryConfig
    from autonav.auxiliary.trainer import train_auxiliary
    from autonav.search_space.supernet import build_supernet
    from autonav.utils import distributed

    distributed.init_distributed(backend="gloo")
    if layout == "ranks":
        _time_collective(out)
    if args["stage"] in ("bc", "ppo"):
        try:
            (_bc if args["stage"] == "bc" else _ppo)(out, args)
        finally:
            distributed.destroy()
        return
    try:
        torch.manual_seed(0)
        net = build_supernet(args["space"], 4, 32, args["size"])
        cfg = AuxiliaryConfig(iterations=args["steps"], batch_size=args["batch"], checkpoint_every=10**6,
                              log_every=10**6, progress=False, decoder_width=16, head_hidden=32, buffer_shards=2,
                              global_batch_norm=not args["local_batch_norm"])
        stamps: list[float] = []
        train_auxiliary(net, cfg, store, Path(out) / "stage1",
                        callback=lambda _i, _v: stamps.append(time.perf_counter()))
        if distributed.is_main():
            _write_rate(out, (len(stamps) - WARMUP) / (stamps[-1] - stamps[WARMUP - 1]))
    finally:
        distributed.destroy()


def _time_collective(out: str, repeats: int = 50) -> None:
    """Rank 0 writes the mean time of an all-reduce of 16 floats: the latency every collective pays."""
    import torch.distributed as dist

    x = torch.ones(16)
    for _ in range(5):
        dist.all_reduce(x)
    start = time.perf_counter()
    for _ in range(repeats):
        dist.all_reduce(x)
    if dist.get_rank() == 0:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "latency.txt").write_text(f"{(time.perf_counter() - start) / repeats}")


def _write_rate(out: str, rate: float) -> None:
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "rate.txt").write_text(f"{rate}")


def _bc(out: str, args: dict) -> None:
    import numpy as np

    from autonav.policy import Demonstration
    from autonav.policy.demos import DemoSet
    from autonav.retrain import BCTrainer, RetrainBCConfig
    from autonav.retrain.agent import new_policy
    from autonav.utils.distributed import is_main

    rng = np.random.default_rng(0)
    demos = []
    for length in rng.integers(20, 60, 200):
        label = rng.random((length, 3)).astype(np.float32)
        demos.append(Demonstration(observation=rng.normal(size=(length, 256)).astype(np.float32),
                                   goal=rng.normal(size=(length, 2)).astype(np.float32),
                                   action=rng.integers(0, 3, length), label=label / label.sum(1, keepdims=True)))
    cfg = RetrainBCConfig(iterations=args["steps"], lanes=args["lanes"], chunk_len=args["chunk_len"],
                          checkpoint_every=10**6, log_every=10**6)
    trainer = BCTrainer(new_policy(256, 256, seed=0), DemoSet(demos, np.zeros(len(demos), dtype=np.int64)), cfg, 0,
                        Path(out) / "bc", progress=False)
    stamps: list[float] = []
    step = trainer.step

    def timed() -> tuple[float, float]:
        result = step()
        stamps.append(time.perf_counter())
        return result

    trainer.step = timed  # type: ignore[method-assign]
    trainer.run(resume=False)
    if is_main():
        _write_rate(out, (len(stamps) - WARMUP) / (stamps[-1] - stamps[WARMUP - 1]))


def _ppo(out: str, args: dict) -> None:
    from functools import partial

    from stable_baselines3.common.vec_env import DummyVecEnv

    from autonav.envs import PointNavConfig, PointNavEnv
    from autonav.policy import IN_CHANNELS, Agent
    from autonav.retrain.agent import new_policy
    from autonav.rl import train_ppo
    from autonav.rl.config import PPOConfig
    from autonav.search_space import baseline_architecture, build_encoder
    from autonav.sim.simulator import SimConfig
    from autonav.utils.distributed import context, is_main

    size, envs = args["size"], args["envs"] // context().world_size
    cfg = PointNavConfig(sim=SimConfig(width=size, height=size), num_scenes=2, episodes_per_scene=1000)
    torch.manual_seed(0)
    agent = Agent(build_encoder(baseline_architecture(IN_CHANNELS, size), 256), new_policy(256, 256, seed=0),
                  freeze_encoder=True)
    vec = DummyVecEnv([partial(PointNavEnv, cfg, "train") for _ in range(envs)])
    ppo = PPOConfig(num_steps=args["num_steps"], num_epochs=2, num_minibatches=1, critic_warmup_updates=0,
                    checkpoint_interval=10**6, seed=0)
    stamps: list[float] = []
    batch = args["envs"] * ppo.num_steps
    try:
        train_ppo(agent, vec, ppo, args["updates"] * batch, Path(out) / "ppo", progress=False,
                  callback=lambda _u, _s: stamps.append(time.perf_counter()), callback_every=1)
    finally:
        vec.close()
    if is_main():
        _write_rate(out, (len(stamps) - 1) * batch / (stamps[-1] - stamps[0]))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--size", type=int, default=32, help="image side; the synthetic store is 32x32")
    parser.add_argument("--space", default="S")
    parser.add_argument("--stage", choices=("stage1", "bc", "ppo"), default="stage1")
    parser.add_argument("--local-batch-norm", action="store_true",
                        help="stage1: per-rank BatchNorm statistics (auxiliary.global_batch_norm: false)")
    parser.add_argument("--envs", type=int, default=4, help="ppo: envs in total")
    parser.add_argument("--num-steps", type=int, default=32, help="ppo: rollout length")
    parser.add_argument("--updates", type=int, default=4, help="ppo: updates (the first is warm-up)")
    parser.add_argument("--lanes", type=int, default=16, help="bc: lanes in total (the batch)")
    parser.add_argument("--chunk-len", type=int, default=16, help="bc: steps per chunk")
    args = vars(parser.parse_args())
    if args["size"] != 32 and args["stage"] == "stage1":
        parser.error("the synthetic store is 32x32: --size 32")
    from autonav.data.synthetic import synthetic_frames

    with tempfile.TemporaryDirectory() as tmp:
        store = str(synthetic_frames(Path(tmp) / "frames").root)
        rates = {}
        for layout in LAYOUTS:
            procs = 1 if layout == "single" else 2
            mp.start_processes(_worker, args=(layout, _free_port(), store, tmp, args), nprocs=procs, join=True,
                               start_method="spawn")
            per_process = [float((Path(tmp) / f"{layout}{rank}" / "rate.txt").read_text())
                           for rank in range(procs if layout == "apart" else 1)]
            # apart: env steps add up; a global step needs both halves, so step rates average
            rates[layout] = sum(per_process) if args["stage"] == "ppo" else sum(per_process) / len(per_process)
        latency = float((Path(tmp) / "ranks0" / "latency.txt").read_text())
    unit = "env steps/s" if args["stage"] == "ppo" else "steps/s"
    if args["stage"] == "ppo":
        print(f"PPO on PointNavEnv {args['size']}x{args['size']} (baseline encoder, GRU 256), {args['envs']} envs x "
              f"{args['num_steps']} steps in total, {args['updates']} updates (1 warm-up), {os.cpu_count()} CPUs")
    elif args["stage"] == "bc":
        print(f"BC (GRU 256, 256-d features), {args['lanes']} lanes x {args['chunk_len']} steps in total, "
              f"{args['steps']} steps ({WARMUP} warm-up), {os.cpu_count()} CPUs")
    else:
        print(f"Stage 1, supernet {args['space']}, global batch {args['batch']} pairs at {args['size']}x"
              f"{args['size']}, {args['steps']} steps ({WARMUP} warm-up), {os.cpu_count()} CPUs, BatchNorm "
              f"{'per rank' if args['local_batch_norm'] else 'over the global batch'}")
    print(f"  1 process (1 thread):                     {rates['single']:.2f} {unit}")
    print(f"  2 gloo ranks (1 thread each):             {rates['ranks']:.2f} {unit}")
    print(f"  2 independent processes, half each:       {rates['apart']:.2f} {unit}   (no collectives)")
    print(f"  ratio 2 ranks / 1 process:                {rates['ranks'] / rates['single']:.2f}x")
    print(f"  ratio 2 independent processes / 1 process: {rates['apart'] / rates['single']:.2f}x   (the ceiling here)")
    print(f"  gloo all-reduce of 16 floats between the 2 ranks: {latency * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
