"""Stage 1 steps/s: 2 gloo ranks (torch.distributed, one thread each) against 1 process, in one run.

    python benchmarks/distributed_speed.py [--steps 12] [--batch 16] [--size 32] [--space S]

Both sides train the same supernet (``build_supernet(space, 4, 32, size)``) with ``train_auxiliary`` on the
same synthetic frame store (the one ``tests/test_auxiliary_train.py`` builds) at the same global batch:
the single process at ``--batch`` pairs, each rank at half of it, gradients all-reduced every step
(:mod:`autonav.utils.distributed`). Each side runs in its own spawned process(es) with one torch thread
per process, so 2 ranks use 2 cores where the single process uses 1: the ratio is what data parallelism
buys on this machine, all-reduce and duplicated stream reads included. The first 2 steps are warm-up;
steps/s is over the rest (rank 0's clock). Prints both rates and the ratio ranks / single.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.multiprocessing as mp

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

WARMUP = 2


def _worker(rank: int, world: int, port: int, store: str, out: str, args: dict) -> None:
    torch.set_num_threads(1)
    if world > 1:
        os.environ.update({"RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank),
                           "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    from autonav.auxiliary.config import AuxiliaryConfig
    from autonav.auxiliary.trainer import train_auxiliary
    from autonav.search_space.supernet import build_supernet
    from autonav.utils import distributed

    distributed.init_distributed(backend="gloo")
    try:
        torch.manual_seed(0)
        net = build_supernet(args["space"], 4, 32, args["size"])
        cfg = AuxiliaryConfig(iterations=args["steps"], batch_size=args["batch"], checkpoint_every=10**6,
                              log_every=10**6, progress=False, decoder_width=16, head_hidden=32, buffer_shards=2)
        stamps: list[float] = []
        train_auxiliary(net, cfg, store, Path(out) / f"w{world}",
                        callback=lambda _i, _v: stamps.append(time.perf_counter()))
        if rank == 0:
            rate = (len(stamps) - WARMUP) / (stamps[-1] - stamps[WARMUP - 1])
            (Path(out) / f"rate{world}.txt").write_text(f"{rate}")
    finally:
        distributed.destroy()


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
    args = vars(parser.parse_args())
    if args["size"] != 32:
        parser.error("the synthetic store is 32x32: --size 32")
    from tests.test_auxiliary_train import _make_store

    with tempfile.TemporaryDirectory() as tmp:
        store = str(_make_store(Path(tmp) / "frames").root)
        rates = {}
        for world in (1, 2):
            mp.start_processes(_worker, args=(world, _free_port(), store, tmp, args), nprocs=world, join=True,
                               start_method="spawn")
            rates[world] = float((Path(tmp) / f"rate{world}.txt").read_text())
    print(f"Stage 1, supernet {args['space']}, global batch {args['batch']} pairs at {args['size']}x{args['size']}, "
          f"{args['steps']} steps ({WARMUP} warm-up), {os.cpu_count()} CPUs")
    print(f"  1 process (1 thread):         {rates[1]:.2f} steps/s")
    print(f"  2 gloo ranks (1 thread each): {rates[2]:.2f} steps/s")
    print(f"  ratio 2 ranks / 1 process:    {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
