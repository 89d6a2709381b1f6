"""Does mink's IK get cheaper on a model that holds only the arm? One IK step on the full scene
(arm, gripper, table, three free-jointed blocks) against the same arm compiled alone.

    .venv/bin/python bench/ik_step.py [--steps 300]

Both follow the same targets from the same start; the joints they reach are compared, and the time per
`ArmIK.step` (mink's `solve_ik` with quadprog, then integration) is reported for each.
"""

from __future__ import annotations

import argparse
import time
import xml.etree.ElementTree as ET

import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly)
import mujoco
import numpy as np
from robosuite.models.bases import robot_base_factory
from robosuite.models.grippers import gripper_factory
from robosuite.models.robots import create_robot
from robosuite.models.world import MujocoWorldBase

from kinet_manip.control.ik import ArmIK
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.scene import ARM, ROBOT_IDN
from kinet_manip.sim.workspace import TABLE_FULL_SIZE
from kinet_manip.sim.world import PushWorld


def arm_only(spec) -> mujoco.MjModel:
    """The arm, its mount and gripper where build_scene puts them, and nothing else."""
    robot = create_robot(spec.robosuite, idn=ROBOT_IDN)
    robot.add_base(robot_base_factory(robot.default_base, idn=ROBOT_IDN))
    robot.add_gripper(gripper_factory(robot.default_gripper[ARM], idn=f"{ROBOT_IDN}_{ARM}"), robot.eef_name[ARM])
    robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
    world = MujocoWorldBase()
    world.merge(robot)
    return mujoco.MjModel.from_xml_string(ET.tostring(world.root, encoding="unicode"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args()
    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=0) as world:
        spec, full = world.robot_spec, world.model
        alone = arm_only(spec)
        arm = [alone.joint(name).id for name in world.arm_joints]
        qpos_of = np.array([full.jnt_qposadr[full.joint(alone.joint(j).name).id] for j in range(alone.njnt)])
        costs = dict(position_cost=spec.position_cost, orientation_cost=spec.orientation_cost, posture_cost=spec.posture_cost)
        iks = {"full scene": ArmIK(full, spec.grip_site, world.arm_qpos_idx, world.arm_dof_idx, **costs),
               "arm alone": ArmIK(alone, spec.grip_site, alone.jnt_qposadr[arm], alone.jnt_dofadr[arm], **costs)}
        q = world.data.qpos.copy()
        q[world.arm_qpos_idx] = world.init_qpos
        iks["full scene"].reset(q)
        iks["arm alone"].reset(q[qpos_of])
        start = iks["full scene"].site_position()
        k = np.arange(args.steps)[:, None]
        targets = start + 0.1 * np.hstack([np.sin(k / 10), np.cos(k / 13) - 1, -0.5 * np.sin(k / 7)])
        print(f"| model | nv | ms per IK step |\n|---|---|---|")
        reached = {}
        for name, ik in iks.items():
            for target in targets[:20]:  # first calls out of the timing
                ik.step(target, 0.05)
            t0 = time.perf_counter()
            for target in targets[20:]:
                ik.step(target, 0.05)
            print(f"| {name} | {ik.model.nv} | {(time.perf_counter() - t0) / (len(targets) - 20) * 1e3:.3f} |")
            reached[name] = ik.arm_q
        print(f"\nlargest joint difference at the end: {np.abs(reached['full scene'] - reached['arm alone']).max():.2e} rad")


if __name__ == "__main__":
    main()
