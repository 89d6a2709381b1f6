"""The scene's MuJoCo model, built from robosuite's model classes, with the arm controlled inside MuJoCo.

robosuite provides what it models well: the robot, its mount and gripper, the table arena, objects and
textures. Its environments and controllers are not used: robosuite's joint-position controller ran in
Python at every physics step. Here the arm's torque motors become MuJoCo position actuators with the
same law (gain kp and critical damping, scaled by each joint's inertia at home) and the robot's bodies
are gravity-compensated by MuJoCo, so one control step is one `mj_step(model, data, substeps)` call.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)
from robosuite.models.bases import robot_base_factory
from robosuite.models.grippers import gripper_factory
from robosuite.models.robots import create_robot
from robosuite.models.tasks import ManipulationTask

from kinet_manip.sim.arena import build_arena, light_task
from kinet_manip.sim.models import build_object
from kinet_manip.sim.objects import ObjectSpec
from kinet_manip.sim.robot import RobotSpec
from kinet_manip.sim.workspace import TABLE_FULL_SIZE

ARM = "right"  # robosuite's name for a single arm
ROBOT_IDN = 0
GRIPPER_CLOSE_CALLS = 20  # robosuite's grippers move a fifth of the way per action; 20 calls saturate every one
PARKED = (2.0, 2.0, 0.2)  # objects wait here, apart and off the table, until PushWorld places them


@dataclass(frozen=True)
class Scene:
    """A compiled scene and what PushWorld needs to drive it.

    arm_joints: the arm's joint names, base to wrist (robosuite's names, e.g. robot0_right_j0)
    arm_actuators: ids of the arm's position actuators, in arm_joints' order
    gripper_actuators, gripper_closed: the gripper's actuator ids and the controls that close it
    init_qpos: robosuite's default arm configuration
    gripper_joints, gripper_init_qpos: the finger joints and robosuite's start for them
    object_bodies: each object's root body name, in the order of the ObjectSpecs
    """

    model: mujoco.MjModel
    arm_joints: tuple[str, ...]
    arm_actuators: np.ndarray
    gripper_actuators: np.ndarray
    gripper_closed: np.ndarray
    init_qpos: np.ndarray
    gripper_joints: tuple[str, ...]
    gripper_init_qpos: np.ndarray
    object_bodies: tuple[str, ...]


def build_scene(objects: list[ObjectSpec], table_texture: str | None, workdir: Path, spec: RobotSpec) -> Scene:
    """The arm of `spec` in front of the table with `objects`; compiled, gains set, objects parked."""
    robot = create_robot(spec.robosuite, idn=ROBOT_IDN)
    robot.add_base(robot_base_factory(robot.default_base, idn=ROBOT_IDN))
    robot.update_joints()
    robot.update_actuators()
    gripper_name = robot.default_gripper[ARM] if spec.gripper == "default" else spec.gripper
    gripper = gripper_factory(gripper_name, idn=f"{ROBOT_IDN}_{ARM}")
    robot.add_gripper(gripper, robot.eef_name[ARM])
    robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
    mujoco_objects = [build_object(s, workdir) for s in objects]
    task = ManipulationTask(mujoco_arena=build_arena(table_texture), mujoco_robots=[robot], mujoco_objects=mujoco_objects)
    root = task.root
    light_task(root)
    _exclude_contacts(root, spec.contact_excludes)
    arm_actuator_names = _position_actuators(root, robot.joints)
    _compensate_gravity(root, prefixes=(robot.naming_prefix, gripper.naming_prefix))
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))

    arm_actuators = np.array([model.actuator(name).id for name in arm_actuator_names])
    gripper_actuators = np.array([model.actuator(name).id for name in gripper.actuators])
    scene = Scene(
        model=model,
        arm_joints=tuple(robot.joints),
        arm_actuators=arm_actuators,
        gripper_actuators=gripper_actuators,
        gripper_closed=_closed_controls(gripper, model.actuator_ctrlrange[gripper_actuators]),
        init_qpos=np.array(robot.init_qpos, dtype=float),
        gripper_joints=tuple(gripper.joints),
        gripper_init_qpos=np.array(gripper.init_qpos, dtype=float),
        object_bodies=tuple(obj.root_body for obj in mujoco_objects),
    )
    _set_gains(scene, spec.kp)
    return scene


def _exclude_contacts(root: ET.Element, pairs: tuple[tuple[str, str], ...]) -> None:
    contact = root.find("contact")
    if contact is None:
        contact = ET.SubElement(root, "contact")
    for body1, body2 in pairs:
        ET.SubElement(contact, "exclude", body1=body1, body2=body2)


def _position_actuators(root: ET.Element, arm_joints: list[str]) -> list[str]:
    """Replace the arm's torque motors by position actuators with the motors' torque limits; returns
    their names in joint order. Gains are placeholders until _set_gains."""
    actuators = root.find("actuator")
    by_joint = {m.get("joint"): m for m in actuators.findall("motor")}
    names = []
    for joint in arm_joints:
        motor = by_joint[joint]
        name = f"{joint}_position"
        attrib = {"name": name, "joint": joint, "kp": "1", "kv": "1", "ctrllimited": "false"}
        if motor.get("ctrlrange") is not None:
            attrib.update(forcelimited="true", forcerange=motor.get("ctrlrange"))
        position = ET.Element("position", attrib)
        index = list(actuators).index(motor)
        actuators.remove(motor)
        actuators.insert(index, position)
        names.append(name)
    return names


def _compensate_gravity(root: ET.Element, prefixes: tuple[str, ...]) -> None:
    """MuJoCo cancels gravity on the robot's bodies (robosuite's controller added it to its torques)."""
    for body in root.iter("body"):
        if (body.get("name") or "").startswith(prefixes):
            body.set("gravcomp", "1")


def _closed_controls(gripper, ctrlrange: np.ndarray) -> np.ndarray:
    """The gripper's controls once robosuite's own action mapping has fully closed it."""
    gripper.current_action = np.zeros(gripper.dof)
    for _ in range(GRIPPER_CLOSE_CALLS):
        action = gripper.format_action(np.ones(gripper.dof))
    low, high = ctrlrange[:, 0], ctrlrange[:, 1]
    return (low + high) / 2 + (high - low) / 2 * np.asarray(action, dtype=float)


def _set_gains(scene: Scene, kp: float) -> None:
    """Per joint: stiffness kp and critical damping 2 sqrt(kp), times the joint's inertia at the home
    configuration (robosuite's law, tau = M (kp e - kd qdot), with M's diagonal), so `lead` in a robot
    file keeps its meaning: a critically damped joint lags a ramp by 2 / sqrt(kp) seconds."""
    model = scene.model
    data = mujoco.MjData(model)
    dofs = model.jnt_dofadr[[model.joint(j).id for j in scene.arm_joints]]
    data.qpos[model.jnt_qposadr[[model.joint(j).id for j in scene.arm_joints]]] = scene.init_qpos
    mujoco.mj_forward(model, data)
    inertia = np.empty(len(dofs))
    unit, column = np.zeros(model.nv), np.zeros(model.nv)
    for i, dof in enumerate(dofs):
        unit[:] = 0.0
        unit[dof] = 1.0
        mujoco.mj_mulM(model, data, column, unit)
        inertia[i] = column[dof]
    stiffness, damping = kp * inertia, 2.0 * np.sqrt(kp) * inertia
    model.actuator_gainprm[scene.arm_actuators, 0] = stiffness
    model.actuator_biasprm[scene.arm_actuators, 1] = -stiffness
    model.actuator_biasprm[scene.arm_actuators, 2] = -damping
