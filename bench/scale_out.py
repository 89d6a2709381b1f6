"""Scale-out throughput: collection by backend and workers, training by torchrun processes.

    .venv/bin/python bench/scale_out.py --data logs/blocks3k [--episodes 4] [--pushes 10] [--steps 30]

Collection: the same episodes (seeded) written by the local backend with 1 and 2 processes and by Ray
with 1 and 2 CPUs; pushes per second of wall clock, against local with 1 worker measured in the same
run (the floor). Training: `python -m kinet_manip.train` alone and under `torchrun --nproc_per_node 2`
(gloo), the same global batch; samples per second, the median over steps after the first five.
"""

from __future__ import annotations

import argparse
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


def training_rate(data: Path, processes: int, steps: int, batch: int) -> float:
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
        ]
        if processes > 1:
            args = ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", str(processes), *args]
        subprocess.run([sys.executable, *args], check=True, capture_output=True)
        rows = [json.loads(line) for line in (Path(tmp) / "run" / "metrics.jsonl").read_text().splitlines()]
    rates = [r["samples_per_s"] for r in rows if r["split"] == "train" and r["step"] > 5]
    return statistics.median(rates)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a dataset to train on")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--pushes", type=int, default=10)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--batch-size", type=int, default=32)
    args = p.parse_args()
    config = CollectConfig(WorldConfig(cameras=("top",)), episodes=args.episodes, pushes=args.pushes, seed=5)
    print(f"collection: {args.episodes} episodes x {args.pushes} pushes, 3 blocks, top camera, 64 px\n")
    print("| backend | workers | pushes/s | vs local, 1 worker |\n|---|---|---|---|")
    floor = None
    for backend, workers in (("local", 1), ("local", 2), ("ray", 1), ("ray", 2)):
        rate = collection_rate(backend, workers, config)
        floor = floor or rate
        print(f"| {backend} | {workers} | {rate:.2f} | {rate / floor:.2f}x |", flush=True)
    print(f"\ntraining: kinet, global batch {args.batch_size}, {args.steps} steps on {args.data}\n")
    print("| processes | samples/s | vs 1 process |\n|---|---|---|")
    one = None
    for processes in (1, 2):
        rate = training_rate(args.data, processes, args.steps, args.batch_size)
        one = one or rate
        print(f"| {processes} | {rate:.1f} | {rate / one:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
