"""Executed pushes per second of one worker (3 blocks, both cameras at 64x64) against the floor.

The floor, measured in the same run on the same model, straight after each push (this machine's speed
drifts within a run): as many physics steps as the push took in one raw mujoco.mj_step call, from the
scene at rest, plus one raw render per camera. ratio_to_floor is total time over total floor;
median_push_ratio the median of the pushes' own ratios. The ratio is what matters (this
machine is shared and noisy); targets: ratio <= 2 (aim 1.5) and >= 8 pushes/s.

    .venv/bin/python bench/push_throughput.py [--pushes 30] [--seed 0] [--robot sawyer|panda|ur5e] [--json out.json]
    .venv/bin/python bench/push_throughput.py --quick   # --pushes 5
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import kinet_manip  # noqa: E402,F401  (MUJOCO_GL=egl before mujoco loads)
from kinet_manip.control.policy import RandomPushPolicy  # noqa: E402
from kinet_manip.control.pusher import Pusher  # noqa: E402
from kinet_manip.errors import PushRejected  # noqa: E402
from kinet_manip.sim.config import WorldConfig  # noqa: E402
from kinet_manip.sim.world import PushWorld  # noqa: E402

QUICK = {"pushes": 5}  # --quick: these instead of the defaults (options given still win)


def measure(pushes: int = 30, seed: int = 0, robot: str = "sawyer", policy_seed=None, warm_up: bool = True) -> dict:
    """One worker's pushes on one world, timed by part, and the floor measured in the same call.
    policy_seed: the push policy's seed (default `seed`); bench/collect_logging.py passes an episode's
    world and policy seeds, without the warm-up push, to time the very pushes of that episode."""
    with PushWorld(WorldConfig(objects=3, cameras=("top", "angled"), image_size=64, robot=robot), seed=seed) as world:
        pusher = Pusher(world)
        pusher.reset()
        policy, rng = RandomPushPolicy(), np.random.default_rng(seed if policy_seed is None else policy_seed)
        if warm_up:  # the first push pays for first calls (mink's solver set-up, lazy imports)
            try:
                pusher.push(policy.sample(rng, world.objects, world.object_poses()))
            except PushRejected:
                pass
        plan_s = exec_s = render_s = floor_physics = floor_render = 0.0
        substeps = executed = rejected = 0
        medians, maxima, ratios = [], [], []
        floor_data = mujoco.MjData(world.model)
        for _ in range(pushes):
            t0 = time.perf_counter()
            try:
                plan = pusher.plan(policy.sample(rng, world.objects, world.object_poses()))
            except PushRejected:
                rejected += 1
                plan_s += time.perf_counter() - t0
                continue
            t1 = time.perf_counter()
            result = pusher.execute(plan)
            t2 = time.perf_counter()
            for cam in world.cameras:
                world.render(cam)
            t3 = time.perf_counter()
            # This push's floor, straight after it (the machine's speed drifts within a run): as many
            # raw physics steps in one call from the scene at rest, and one raw render per camera.
            steps = len(plan.arm_targets) * world.control_substeps
            floor_data.qpos[:], floor_data.qvel[:], floor_data.ctrl[:] = world.data.qpos, 0.0, world.data.ctrl
            t4 = time.perf_counter()
            mujoco.mj_step(world.model, floor_data, steps)
            t5 = time.perf_counter()
            for cam in world.cameras:
                world._renderer.rgb(floor_data, cam)
            t6 = time.perf_counter()
            plan_s, exec_s, render_s = plan_s + t1 - t0, exec_s + t2 - t1, render_s + t3 - t2
            floor_physics, floor_render = floor_physics + t5 - t4, floor_render + t6 - t5
            ratios.append((t3 - t0) / (t6 - t4))
            substeps += steps
            executed += 1
            track = result.tracking_mm()
            medians.append(track["median"])
            maxima.append(track["max"])
        total = plan_s + exec_s + render_s  # rejected pushes cost their planning time, counted here

    per_push = total / max(executed, 1)
    floor = (floor_physics + floor_render) / max(executed, 1)
    out = {
        "robot": robot,
        "pushes": pushes,
        "executed": executed,
        "rejected": rejected,
        "pushes_per_s": executed / total,
        "ms_per_push": per_push * 1e3,
        "floor_ms_per_push": floor * 1e3,
        "ratio_to_floor": per_push / floor,
        "median_push_ratio": float(np.median(ratios)),
        "plan_ms": plan_s / pushes * 1e3,
        "execute_ms": exec_s / max(executed, 1) * 1e3,
        "render_ms": render_s / max(executed, 1) * 1e3,
        "floor_physics_ms": floor_physics / max(executed, 1) * 1e3,
        "floor_render_ms": floor_render / max(executed, 1) * 1e3,
        "physics_steps_per_push": substeps / max(executed, 1),
        "line_error_median_mm": float(np.median(medians)),
        "line_error_max_mm": float(np.max(maxima)),
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pushes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--robot", default="sawyer", help="an arm in robots/ (default sawyer)")
    parser.add_argument("--json", type=str, default=None)
    parser.add_argument("--quick", action="store_true", help="a check in seconds: --pushes 5")
    args = parser.parse_args()
    if args.quick:
        args = parser.parse_args(namespace=argparse.Namespace(**QUICK))
    out = measure(args.pushes, args.seed, args.robot)
    print("| measure | value |\n|---|---|")
    for key, value in out.items():
        print(f"| {key} | {value:.2f} |" if isinstance(value, float) else f"| {key} | {value} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
