"""Scale-out throughput: collection by backend and workers, training by torchrun processes.

Floors, measured in the same run: for collection, the local backend with 1 worker (pushes per second of
wall clock, after an untimed episode has paid this process's first imports, JIT and renderer; each row as
a multiple of it); for training, one `python -m kinet_manip.train` process
(samples per second, the median over steps after the first five; 2 processes as a multiple of it).

    .venv/bin/python bench/scale_out.py --data logs/blocks3k [--episodes 4] [--pushes 10] [--steps 30] [--threads N]
    .venv/bin/python bench/scale_out.py --quick   # --episodes 2 --pushes 3, the local collection rows only

Collection: the same episodes (seeded) written by the local backend with 1 and 2 processes and by Ray
with 1 and 2 CPUs. Training: `python -m kinet_manip.train` alone and under `torchrun --nproc_per_node 2`
(gloo), the same global batch.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import kinet_manip  # noqa: F401
from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.progress import Progress
from kinet_manip.collection.run import collect
from kinet_manip.sim.config import WorldConfig

ROWS = (("local", 1), ("local", 2), ("ray", 1), ("ray", 2))  # collection: backend and workers
# --quick: these instead of the defaults (options given still win), and only the local collection rows:
# a local Ray takes about 10 s to start, each row its own (tests/collection/test_ray.py runs that
# backend), and the torchrun rows have their own test (tests/learn/test_train.py).
QUICK = {"episodes": 2, "pushes": 3}
QUICK_ROWS = ROWS[:2]


def collection_rate(backend: str, workers: int, config: CollectConfig) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = collect(
            config,
            Path(tmp) / "data",
            workers=workers,
            backend=backend,
            progress=Progress(config.episodes, 0, config.pushes, stream=open(os.devnull, "w")),
        )
        seconds = time.perf_counter() - t0
    assert not result.failed, result.failed
    return config.episodes * config.pushes / seconds


def training_rate(data: Path, processes: int, steps: int, batch: int, threads: int | None = None) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            "-m",
            "kinet_manip.train",
            "--data",
            str(data),
            "--out",
            str(Path(tmp) / "run"),
            "--max-steps",
            str(steps),
            "--batch-size",
            str(batch),
            "--checkpoint-every",
            str(10 * steps),
            *(["--threads", str(threads)] if threads else []),
        ]
        if processes > 1:
            args = ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(processes), *args]
        subprocess.run([sys.executable, *args], check=True, capture_output=True)
        rows = [json.loads(line) for line in (Path(tmp) / "run" / "metrics.jsonl").read_text().splitlines()]
    rates = [r["samples_per_s"] for r in rows if r["split"] == "train" and r["step"] > 5]
    return statistics.median(rates)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=None, help="a dataset to train on (required, except with --quick)")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--pushes", type=int, default=10)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads per training process (default train's: the cores shared)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a short check: --episodes 2 --pushes 3, the local collection rows only (no training, no Ray)",
    )
    args = p.parse_args()
    if args.quick:
        args = p.parse_args(namespace=argparse.Namespace(**QUICK))
    if args.data is None and not args.quick:
        p.error("--data is required (a dataset to train on), except with --quick")
    measure(args, args.data, QUICK_ROWS if args.quick else ROWS)


def measure(args: argparse.Namespace, data: Path | None, rows: tuple[tuple[str, int], ...]) -> None:
    config = CollectConfig(WorldConfig(cameras=("top",)), episodes=args.episodes, pushes=args.pushes, seed=5)
    print(f"collection: {args.episodes} episodes x {args.pushes} pushes, 3 blocks, top camera, 64 px\n")
    print("| backend | workers | pushes/s | vs local, 1 worker |\n|---|---|---|---|")
    collection_rate("local", 1, dataclasses.replace(config, episodes=1, pushes=2))  # untimed: imports, JIT, renderer
    floor = None
    for backend, workers in rows:
        rate = collection_rate(backend, workers, config)
        floor = floor or rate
        print(f"| {backend} | {workers} | {rate:.2f} | {rate / floor:.2f}x |", flush=True)
    if args.quick:  # the torchrun path has its own test (tests/learn/test_train.py, two gloo processes)
        return
    print(f"\ntraining: kinet, global batch {args.batch_size}, {args.steps} steps on {data}\n")
    print("| processes | samples/s | vs 1 process |\n|---|---|---|")
    one = None
    for processes in (1, 2):
        rate = training_rate(data, processes, args.steps, args.batch_size, args.threads)
        one = one or rate
        print(f"| {processes} | {rate:.1f} | {rate / one:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
