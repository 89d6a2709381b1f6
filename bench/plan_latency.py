"""Planning latency per decision, and one closed-loop step broken into plan, IK, simulation and rendering.

Floor, measured in the same run: encoding one image (the part every decision pays); each decision is
reported in ms and as a multiple of it. Target: at most 50 ms for 256 candidates. The closed-loop
table has no floor: it splits a step's wall time into shares.

    .venv/bin/python bench/plan_latency.py [--checkpoint RUN] [--rounds 20] [--steps 10] [--threads 1]
    .venv/bin/python bench/plan_latency.py --quick   # --rounds 3 --steps 2

Decisions: GraphMPC with 256 and 1024 candidates (one batched forward pass each) and CEM (3 iterations,
horizon 3) on a real frame, each with the closed loop's candidate checks (push region and a free start
under the gripper's footprint), median of --rounds decisions. The closed-loop table runs one GraphMPC
episode of --steps steps and splits each step's wall time. Latency does not depend on the weights, so
without --checkpoint a fresh default-size model is used.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.collection.episode import NullSink
from kinet_manip.control.pusher import Pusher
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.model.config import KINetConfig
from kinet_manip.model.kinet import KINet
from kinet_manip.planning.closed_loop import run_episode
from kinet_manip.planning.config import PlanConfig
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.planners import PlannerSettings, make_planner
from kinet_manip.planning.scoring import image_tensor
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.world import PushWorld

QUICK = {"rounds": 3, "steps": 2}  # --quick: these instead of the defaults (options given still win)


def median_ms(fn, rounds: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, default=None)
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the targets are for one core)")
    p.add_argument("--quick", action="store_true", help="a check in seconds: --rounds 3 --steps 2")
    args = p.parse_args()
    if args.quick:
        args = p.parse_args(namespace=argparse.Namespace(**QUICK))
    for dtype in (np.float32, np.float64):
        np.finfo(dtype)
    torch.set_flush_denormal(True)
    torch.set_num_threads(args.threads)
    model = load_trained_model(args.checkpoint, kinet_only=True)[0] if args.checkpoint else KINet(KINetConfig()).eval()
    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=0) as world:
        pusher = Pusher(world, knows_objects=False)
        pusher.reset()
        goal = world.render("top")
        pusher.reset()
        image = world.render("top")
        camera = world.cameras["top"]
        free_space = FreeSpace(world.table_image("top"), camera, pusher.footprint())
    rng = np.random.default_rng(0)
    with torch.no_grad():
        floor = median_ms(lambda: model.encode(image_tensor(image, torch.device("cpu"))), args.rounds)
    rows = []
    for name, n in (("graphmpc", 256), ("graphmpc", 1024), ("cem", 256)):
        settings = PlannerSettings(candidates=n)
        planner = make_planner(
            name,
            model,
            goal,
            settings,
            valid=settings.sampler.in_workspace(camera),
            free_space=free_space,
        )
        rows.append((name, n, median_ms(lambda planner=planner: planner.decide(image, rng), args.rounds)))
    print(
        f"CPU, {torch.get_num_threads()} threads, K = {model.config.keypoints}, {model.config.image_size} px; "
        f"median of {args.rounds} decisions\n"
    )
    print("| decision | candidates | ms | x floor |\n|---|---|---|---|")
    print(f"| encode one image (floor) | - | {floor:.1f} | 1.0x |")
    for name, n, ms in rows:
        extra = ", horizon 3, 3 iterations" if name == "cem" else ""
        print(f"| {name}{extra} | {n} | {ms:.1f} | {ms / floor:.1f}x |")

    with tempfile.TemporaryDirectory() as tmp:
        config = PlanConfig(checkpoint=Path(tmp), out=Path(tmp), steps=args.steps, seed=1)
        outcome = run_episode(config, model, "graphmpc", 0, lambda meta: NullSink())
    t = {k: np.array(v) for k, v in outcome.timing.items()}
    total = sum(t[k] for k in t)
    executed = sum(p is not None for p in outcome.pushes)
    print(f"\nclosed loop: GraphMPC, 256 candidates, {args.steps} steps ({executed} executed), mean per step\n")
    print("| part | ms | share |\n|---|---|---|")
    labels = {
        "plan": "plan (encode, sample, predict, score)",
        "ik": "push primitive: pixels -> table, mink IK plan and checks",
        "sim": "simulation (MuJoCo, the arm's actuators)",
        "render": "render and log the boundary",
    }
    for k, label in labels.items():
        print(f"| {label} | {1e3 * t[k].mean():.1f} | {100 * t[k].sum() / total.sum():.0f}% |")
    print(f"| whole step | {1e3 * total.mean():.1f} | 100% |")


if __name__ == "__main__":
    main()
