"""The robosuite task: an arm (sim/robot.py's RobotSpec) in front of a table with the objects to push.

Rewards and success are not defined (data collection and planning decide what a push is for).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.tasks import ManipulationTask

from kinet_manip.sim.arena import build_arena, light_task
from kinet_manip.sim.models import build_object
from kinet_manip.sim.objects import ObjectSpec
from kinet_manip.sim.robot import RobotSpec
from kinet_manip.sim.workspace import TABLE_FULL_SIZE



def joint_position_controller(robot: str, kp: float) -> dict:
    """The robot's composite controller config with the arm on absolute JOINT_POSITION control."""
    config = load_composite_controller_config(robot=robot)
    arm = config["body_parts"]["right"]
    for key in ("output_max", "output_min", "position_limits", "orientation_limits", "uncouple_pos_ori", "input_ref_frame"):
        arm.pop(key, None)
    arm.update(type="JOINT_POSITION", input_type="absolute", kp=kp, damping_ratio=1.0, impedance_mode="fixed")
    return config


class PushTask(ManipulationEnv):
    """robosuite env holding the table arena, the arm and `objects` (no cameras in obs)."""

    def __init__(
        self,
        objects: list[ObjectSpec],
        table_texture: str | None,
        workdir: Path,
        robot: RobotSpec,
        control_freq: int = 20,
        seed: int | None = None,
    ) -> None:
        self.object_specs = list(objects)
        self.table_texture = table_texture
        self.workdir = Path(workdir)
        self.robot_spec = robot
        super().__init__(
            robots=robot.robosuite,
            gripper_types=robot.gripper,
            controller_configs=joint_position_controller(robot.robosuite, robot.kp),
            initialization_noise=None,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            control_freq=control_freq,
            lite_physics=True,
            horizon=10**9,
            ignore_done=True,
            hard_reset=False,
            seed=seed,
        )

    def _load_model(self) -> None:
        super()._load_model()
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(robot_model.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
        self.mujoco_objects = [build_object(spec, self.workdir) for spec in self.object_specs]
        self.model = ManipulationTask(
            mujoco_arena=build_arena(self.table_texture),
            mujoco_robots=[robot_model],
            mujoco_objects=self.mujoco_objects,
        )
        light_task(self.model.root)
        contact = self.model.root.find("contact")
        if contact is None:
            contact = ET.SubElement(self.model.root, "contact")
        for body1, body2 in self.robot_spec.contact_excludes:
            ET.SubElement(contact, "exclude", body1=body1, body2=body2)

    def _reset_internal(self) -> None:
        super()._reset_internal()
        # Objects are placed by PushWorld.reset; park them apart above the floor meanwhile.
        for i, obj in enumerate(self.mujoco_objects):
            self.sim.data.set_joint_qpos(obj.joints[0], np.array([2.0 + 0.3 * i, 2.0, 0.2, 1, 0, 0, 0]))

    def reward(self, action=None) -> float:
        return 0.0

    def _check_success(self) -> bool:
        return False
