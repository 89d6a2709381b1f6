"""Probe helper: one training folder that links a random-push collection's episodes and the GraphMPC
episodes of finished `plan` runs, for training on the planner's own pushes (a planning episode follows
the episode contract, so `train` reads it as it reads a collected one). Links, not copies; the planner's
episodes are named episode_1xxxxx.mcap so that they follow the collection's in name order.

    .venv/bin/python research/link_collections.py logs/onpolicy/merged \
        logs/evaluate/small2/data/ycb-plan logs/onpolicy/plan-*
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kinet_manip.data.episodes import episode_files

PLANNER_INDEX = 100_000  # the first planner episode's number in the linked folder


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="the new training folder (must not exist)")
    p.add_argument("collection", type=Path, help="a dataset folder written by python -m kinet_manip.collect")
    p.add_argument("runs", nargs="+", type=Path, help="plan --out folders; only finished ones (summary.json) count")
    args = p.parse_args()
    args.out.mkdir(parents=True)
    collected = episode_files(args.collection, folder=True, require=True, what="collection")
    for f in collected:
        (args.out / f.name).symlink_to(f.resolve())
    planned = [f for run in args.runs if (run / "summary.json").exists() for f in episode_files(run / "graphmpc")]
    for k, f in enumerate(planned):
        (args.out / f"episode_{PLANNER_INDEX + k:06d}.mcap").symlink_to(f.resolve())
    print(f"{args.out}: {len(collected)} collected and {len(planned)} planner episodes linked")


if __name__ == "__main__":
    main()
