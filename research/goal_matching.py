"""Probe: how the goal score pairs current and goal keypoints, measured in closed loop.

The keypoint score (planning/scoring.py) compares each keypoint with the goal keypoint it is matched to;
the matching's cost is the cosine distance of pooled features plus `position_weight` times the position
distance. A high weight lets position overrule appearance, so two blocks that swapped places match each
other's goal keypoints and count as solved. This probe plans the same scenes with several weights and
prints, per weight, the start and final mean distance to goal, the share removed and the successes.
With `--free-starts off` the candidates are not filtered by the image's free space (planning/free_space.py),
to measure what that filter buys: how many steps the arm spends touching an object on its way down.

    .venv/bin/python research/goal_matching.py --weights 0.5,0.1,0.02 --seed 100 --episodes 6
    .venv/bin/python research/goal_matching.py --weights 0.5,0.02 --free-starts on,off --seed 100
    .venv/bin/python research/goal_matching.py --weights 0.02 --remember on,off --arena ycb --ycb-root ../shared/ycb \
        --checkpoint assets/models/kinet-ycb.pt --objects 1

With `--remember off` the planner forgets where the arm touched an object on its way down
(FreeSpace.remember_touch), and may choose the same start again.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.collection.episode import NullSink
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.planning import scoring
from kinet_manip.planning.closed_loop import run_episode
from kinet_manip.planning.config import PlanConfig
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.sim.config import WorldConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="assets/models/kinet-blocks.pt")
    parser.add_argument("--weights", default="0.5,0.1,0.02")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--objects", type=int, default=3)
    parser.add_argument("--geometry", default="train")
    parser.add_argument("--planner", default="graphmpc")
    parser.add_argument("--free-starts", default="on", help="on, off or on,off")
    parser.add_argument(
        "--explore", default="objects", help="objects (through pixels the image shows occupied), image, or both"
    )
    parser.add_argument("--background", default="fixed")
    parser.add_argument("--arena", default="blocks")
    parser.add_argument("--ycb-root", default=None)
    parser.add_argument("--camera", default="top")
    parser.add_argument(
        "--presence", default="on", help="on, off or on,off: whether only keypoints on something the image shows count"
    )
    parser.add_argument(
        "--scores", default="keypoints", help="the scores to compare (config.PLAN_SCORES), comma-separated"
    )
    parser.add_argument(
        "--remember", default="on", help="on, off or on,off: whether touched spots are refused as starts"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_trained_model(args.checkpoint, kinet_only=True)[0]
    world = WorldConfig(
        arena=args.arena,
        objects=args.objects,
        geometry=args.geometry,
        background=args.background,
        cameras=(args.camera,),
        ycb_root=args.ycb_root,
    )
    print(
        "| remember | presence | score | position weight | free starts | explore | start mm | final mm | closer "
        "| within 2 cm | per episode (% closer) | touched steps | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    check, object_pixels, on_objects = FreeSpace.check, FreeSpace.object_pixels, FreeSpace.on_objects
    remember_touch = FreeSpace.remember_touch
    variants = [
        (sc, float(w), f, e, pr, rm)
        for rm in args.remember.split(",")
        for pr in args.presence.split(",")
        for sc in args.scores.split(",")
        for e in args.explore.split(",")
        for f in args.free_starts.split(",")
        for w in args.weights.split(",")
    ]
    for score, weight, free, explore, presence, remember in variants:
        FreeSpace.remember_touch = remember_touch if remember == "on" else (lambda self, image, push: None)
        FreeSpace.on_objects = (
            on_objects if presence == "on" else (lambda self, image, points, within=0: np.ones(len(points), bool))
        )
        config = PlanConfig(
            checkpoint=args.checkpoint, out="/tmp", world=world, steps=args.steps, seed=args.seed, score=score
        )
        scoring.POSITION_WEIGHT = weight
        FreeSpace.check = check if free == "on" else (lambda self, image, valid=None: valid)
        FreeSpace.object_pixels = object_pixels if explore == "objects" else (lambda self, image: None)
        t0 = time.perf_counter()
        outcomes = [run_episode(config, model, args.planner, i, lambda meta: NullSink()) for i in range(args.episodes)]
        start = np.mean([o.distances[0].mean() for o in outcomes]) * 1e3
        final = np.mean([o.distances[-1].mean() for o in outcomes]) * 1e3
        per = ", ".join(f"{100 * (1 - o.distances[-1].mean() / o.distances[0].mean()):.0f}" for o in outcomes)
        print(
            f"| {remember} | {presence} | {score} | {weight} | {free} | {explore} | {start:.0f} | {final:.0f} "
            f"| {100 * (1 - final / start):.0f}% | {sum(o.success for o in outcomes)} / {len(outcomes)} "
            f"| {per} | {sum(len(o.touched) for o in outcomes)} | {time.perf_counter() - t0:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
