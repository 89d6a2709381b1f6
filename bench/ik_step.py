"""IK cost: ms per `ArmIK.step` on the full scene against the arm compiled alone, as `Pusher` uses it.

No floor and no ratio: the two models' ms per step are timed one after the other in the same run
(compare the rows, not runs), beside the largest difference of the joints they reach.

    .venv/bin/python bench/ik_step.py [--steps 300]
    .venv/bin/python bench/ik_step.py --quick   # --steps 60: 20 untimed first calls, 40 timed

Does mink's IK get cheaper on a model that holds only the arm? The full scene is the arm, gripper,
table and three free-jointed blocks; the arm alone is sim.scene.ArmModel. Both follow the same
targets from the same start; the time per `ArmIK.step` is mink's `solve_ik` with quadprog, then
integration.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.control.ik import ArmIK
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.scene import arm_model
from kinet_manip.sim.world import PushWorld

WARM_UP = 20  # steps before the timing: first calls out of it
QUICK = {"steps": 60}  # --quick: these instead of the defaults (options given still win)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300, help=f"IK steps per model, the first {WARM_UP} untimed")
    p.add_argument("--quick", action="store_true", help="a check in seconds: --steps 60")
    args = p.parse_args()
    if args.quick:
        args = p.parse_args(namespace=argparse.Namespace(**QUICK))
    if args.steps <= WARM_UP:
        p.error(f"--steps must be more than the {WARM_UP} untimed first steps")
    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=0) as world:
        spec, full = world.robot_spec, world.model
        alone = arm_model(spec)
        costs = dict(
            position_cost=spec.position_cost, orientation_cost=spec.orientation_cost, posture_cost=spec.posture_cost
        )
        iks = {
            "full scene": ArmIK(full, spec.grip_site, world.arm_qpos_idx, world.arm_dof_idx, **costs),
            "arm alone": ArmIK(
                alone.model,
                spec.grip_site,
                alone.arm_qpos_idx,
                alone.arm_dof_idx,
                scene_qpos=alone.scene_qpos(full),
                **costs,
            ),
        }
        q = world.data.qpos.copy()
        q[world.arm_qpos_idx] = world.init_qpos
        for ik in iks.values():
            ik.reset(q)
        start = iks["full scene"].site_position()
        k = np.arange(args.steps)[:, None]
        targets = start + 0.1 * np.hstack([np.sin(k / 10), np.cos(k / 13) - 1, -0.5 * np.sin(k / 7)])
        print("| model | nv | ms per IK step |\n|---|---|---|")
        reached = {}
        for name, ik in iks.items():
            for target in targets[:WARM_UP]:  # first calls out of the timing
                ik.step(target, 0.05)
            t0 = time.perf_counter()
            for target in targets[WARM_UP:]:
                ik.step(target, 0.05)
            print(f"| {name} | {ik.model.nv} | {(time.perf_counter() - t0) / (len(targets) - WARM_UP) * 1e3:.3f} |")
            reached[name] = ik.arm_q
        print(
            "\nlargest joint difference at the end: "
            f"{np.abs(reached['full scene'] - reached['arm alone']).max():.2e} rad"
        )


if __name__ == "__main__":
    main()
