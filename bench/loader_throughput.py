"""Transitions per second out of PushTransitions (cold, cached, DataLoader) against the training rate.

No floor measured in the run: the reference is a given training rate, --train-rate samples/s (default
80: the whole KINet at 64x64, batch 32, on one CPU thread, as bench/train_throughput.py measures it; a
faster device needs the loader's workers), what the data path must not throttle. Each rate is reported
as a multiple of it; target: every rate >= 20x it. Each case is the median of --repeats passes.

    .venv/bin/python bench/loader_throughput.py [--episodes 4] [--pushes 20] [--out DIR | --reuse DIR]
    .venv/bin/python bench/loader_throughput.py --quick   # --episodes 2 --pushes 16 --repeats 1

    cold:    a fresh dataset object (construction: every file read and checked) and its first full pass,
             which decodes every PNG
    cached:  a second full pass over the same object (frames decoded already)
    no cache: a full pass with cache=False (two PNGs decoded per item)
    loader:  one epoch of DataLoader(batch_size=32) over a cached dataset, num_workers 0 and 2
             (worker start-up included; forked workers inherit the parent's cache)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

import kinet_manip  # noqa: F401  (MUJOCO_GL=egl before mujoco loads)
from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.learn.trainer import epoch_order

TARGET_MULTIPLE = 20
# --quick: these instead of the defaults (options given still win). 2 x 16 pushes make exactly one of
# the trainer's batches (8 runs of 4 consecutive pushes), so its row has a rate.
QUICK = {"episodes": 2, "pushes": 16, "repeats": 1}


def collect(out: Path, episodes: int, pushes: int, seed: int) -> float:
    """Write `episodes` episodes of `pushes` pushes into `out`; returns the wall seconds it took."""
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.sim.config import WorldConfig

    out.mkdir(parents=True, exist_ok=True)
    cfg = CollectConfig(WorldConfig(cameras=("top",)), episodes=episodes, pushes=pushes, seed=seed)
    t0 = time.perf_counter()
    for index in range(episodes):
        write_episode(cfg, index, out)
    return time.perf_counter() - t0


def full_pass(ds: PushTransitions) -> None:
    for i in range(len(ds)):
        ds[i]


def loader_epoch(ds: PushTransitions, workers: int, runs: bool = False) -> int:
    """One epoch; runs=True batches as the trainer does (learn.trainer.epoch_order, runs of 4 pushes)."""
    n = 0
    if runs:
        order = epoch_order(ds.lengths, seed=0, epoch=0, batch_size=32, window=4)
        loader = torch.utils.data.DataLoader(
            ds, batch_sampler=order, num_workers=workers, collate_fn=collate_transitions
        )
    else:
        loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=False, num_workers=workers)
    for batch in loader:
        n += len(batch["t"])
    return n


def median_seconds(fn: Callable[[], None], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--pushes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="where to collect (default: a new temp folder)")
    parser.add_argument("--reuse", type=Path, default=None, help="measure an existing dataset folder instead")
    parser.add_argument("--train-rate", type=float, default=80.0, help="training samples/s to compare with")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=str, default=None)
    parser.add_argument("--quick", action="store_true", help="a check in seconds: --episodes 2 --pushes 16 --repeats 1")
    args = parser.parse_args()
    if args.quick:
        args = parser.parse_args(namespace=argparse.Namespace(**QUICK))

    collect_s = None
    if args.reuse is not None:
        root = args.reuse
    else:
        root = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="kinet_loader_bench_"))
        collect_s = collect(root, args.episodes, args.pushes, args.seed)

    probe = PushTransitions(root)
    n = len(probe)
    construct_s = median_seconds(lambda: PushTransitions(root), args.repeats)

    def cold() -> None:
        full_pass(PushTransitions(root))

    cached = PushTransitions(root)
    full_pass(cached)
    uncached = PushTransitions(root, cache=False)
    rates = {
        "cold (construct + first pass)": n / median_seconds(cold, args.repeats),
        "cached (second pass)": n / median_seconds(lambda: full_pass(cached), args.repeats),
        "no cache (cache=False pass)": n / median_seconds(lambda: full_pass(uncached), args.repeats),
    }
    for workers in (0, 2):
        assert loader_epoch(cached, workers) == n
        rates[f"DataLoader b32, {workers} workers"] = n / median_seconds(
            lambda w=workers: loader_epoch(cached, w), args.repeats
        )
    served = loader_epoch(cached, 0, runs=True)
    rates["DataLoader, the trainer's batches (runs of 4), 0 workers"] = served / median_seconds(
        lambda: loader_epoch(cached, 0, runs=True), args.repeats
    )

    episodes = len(probe.episodes)
    print(
        f"dataset: {root} ({episodes} episodes, {n} transitions, {probe.image_size[0]}x{probe.image_size[1]}, "
        f"{sum(p.stat().st_size for p in probe.episodes) / 1e6:.2f} MB; reuse with --reuse {root})"
    )
    if collect_s is not None:
        print(f"collected in {collect_s:.1f} s")
    print(
        f"construction: {construct_s * 1e3:.1f} ms ({construct_s / episodes * 1e3:.2f} ms/episode, "
        f"{n / construct_s:.0f} transitions/s)"
    )
    print(
        f"reference: training at {args.train_rate:g} samples/s; "
        f"target >= {TARGET_MULTIPLE}x = {TARGET_MULTIPLE * args.train_rate:g}/s\n"
    )
    print(f"| case | transitions/s | x train rate | >= {TARGET_MULTIPLE}x |\n|---|---|---|---|")
    for case, rate in rates.items():
        ratio = rate / args.train_rate
        print(f"| {case} | {rate:.0f} | {ratio:.1f} | {'yes' if ratio >= TARGET_MULTIPLE else 'NO'} |")
    if args.json:
        out = {
            "root": str(root),
            "episodes": episodes,
            "transitions": n,
            "construct_s": construct_s,
            "train_rate": args.train_rate,
            "rates": rates,
        }
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
