"""The scene's MuJoCo model, built from robosuite's model classes, with the arm controlled inside MuJoCo.

robosuite provides what it models well: the robot, its mount and gripper, the table arena, objects and
textures. Its environments and controllers are not used: robosuite's joint-position controller ran in
Python at every physics step, tau = M(q) (kp e - kd qdot) + gravity, clipped to the motors' limits.

Here that law lives in the model. With M taken at robosuite's default arm pose (over the table),
kp M = sum_k kp mu_k v_k v_k^T over M's eigenpairs, so one MuJoCo position actuator per eigenvector
v_k, acting on a fixed tendon of length v_k . q with gain kp mu_k and damping 2 sqrt(kp) mu_k, gives
the torque kp M e - 2 sqrt(kp) M qdot. Its target is v_k . q_target, set once per control step
(`Scene.arm_controls`). The motors' torque limits become the joints' actuator force limits
(`actuatorfrcrange`), and MuJoCo compensates gravity on the robot's bodies (`gravcomp`). One control
step is then one `mj_step(model, data, substeps)` call, with no Python per physics step.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)

# isort: split

from robosuite.models.bases import robot_base_factory
from robosuite.models.grippers import gripper_factory
from robosuite.models.robots import create_robot
from robosuite.models.tasks import ManipulationTask
from robosuite.models.world import MujocoWorldBase

from kinet_manip.data.table import TABLE_FULL_SIZE
from kinet_manip.sim.arena import build_arena, light_task
from kinet_manip.sim.models import build_object
from kinet_manip.sim.objects import ObjectSpec
from kinet_manip.sim.render import VISUAL_GROUP
from kinet_manip.sim.robot import RobotSpec

ARM = "right"  # robosuite's name for a single arm
ROBOT_IDN = 0
GRIPPER_CLOSE_CALLS = 20  # robosuite's grippers move a fifth of the way per action; 20 calls saturate every one
PARKED = (2.0, 2.0, 0.2)  # objects wait here, apart and off the table, until PushWorld places them


def parked_poses(n: int) -> np.ndarray:
    """(n, 7) poses (position, wxyz quaternion) of n objects parked off the table, 0.3 m apart."""
    return np.array([(PARKED[0] + 0.3 * i, PARKED[1], PARKED[2], 1.0, 0.0, 0.0, 0.0) for i in range(n)])


ROBOT_BODY_PREFIXES = ("robot0_", "gripper0_", "fixed_mount0_")  # the arm, its gripper and its mount


@dataclass(frozen=True)
class ArmModel:
    """The arm with its mount and gripper compiled alone, placed as in every scene: the model mink
    solves IK on (nv 9 against a scene's 27 to 39; the same joints, 12-24% less time a step) and where
    the arm's inertia is taken.

    arm_qpos_idx, arm_dof_idx: the arm joints' addresses in this model
    inertia: (7, 7) the arm joints' block of the joint-space inertia at robosuite's default pose
    """

    model: mujoco.MjModel
    arm_qpos_idx: np.ndarray
    arm_dof_idx: np.ndarray
    inertia: np.ndarray

    def scene_qpos(self, scene: mujoco.MjModel) -> np.ndarray:
        """(nq,) the address in `scene`'s qpos of each of this model's joint positions (joints by name)."""
        return np.array([scene.jnt_qposadr[scene.joint(self.model.joint(j).name).id] for j in range(self.model.njnt)])


_ARM_MODELS: dict[RobotSpec, ArmModel] = {}  # one per arm: the same in every scene


@dataclass(frozen=True)
class Scene:
    """A compiled scene and what PushWorld needs to drive it.

    arm_joints: the arm's joint names, base to wrist (robosuite's names, e.g. robot0_right_j0)
    arm_actuators: ids of the arm's position actuators, one per mode of the mass matrix
    modes: (7, 7) rows v_k: actuator k's tendon length is modes[k] . q
    gripper_actuators, gripper_closed: the gripper's actuator ids and the controls that close it
    init_qpos: robosuite's default arm configuration
    gripper_joints, gripper_init_qpos: the finger joints and robosuite's start for them
    object_bodies: each object's root body name, in the order of the ObjectSpecs
    arm: the arm compiled alone (IK)
    """

    model: mujoco.MjModel
    arm_joints: tuple[str, ...]
    arm_actuators: np.ndarray
    modes: np.ndarray
    gripper_actuators: np.ndarray
    gripper_closed: np.ndarray
    init_qpos: np.ndarray
    gripper_joints: tuple[str, ...]
    gripper_init_qpos: np.ndarray
    object_bodies: tuple[str, ...]
    arm: ArmModel

    def arm_controls(self, arm_target: np.ndarray) -> np.ndarray:
        """The arm actuators' controls that hold the joints at `arm_target`."""
        return self.modes @ arm_target


def build_scene(objects: list[ObjectSpec], table_texture: str | None, workdir: Path, spec: RobotSpec) -> Scene:
    """The arm of `spec` in front of the table with `objects`; compiled, gains set, objects parked."""
    robot, gripper = _placed_robot(spec)
    mujoco_objects = [build_object(s, workdir) for s in objects]
    task = ManipulationTask(
        mujoco_arena=build_arena(table_texture), mujoco_robots=[robot], mujoco_objects=mujoco_objects
    )
    root = task.root
    _drop_robot_visuals(root)
    _drop_undrawn_assets(root)
    light_task(root)
    _exclude_contacts(root, spec.contact_excludes)
    _compensate_gravity(root, prefixes=(robot.naming_prefix, gripper.naming_prefix))
    init_qpos = np.array(robot.init_qpos, dtype=float)
    arm = arm_model(spec)
    mu, vectors = np.linalg.eigh(arm.inertia)
    modes = vectors.T
    arm_actuator_names = _mode_actuators(root, robot.joints, modes, spec.kp * mu, 2.0 * np.sqrt(spec.kp) * mu)
    model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))

    gripper_actuators = np.array([model.actuator(name).id for name in gripper.actuators])
    return Scene(
        model=model,
        arm_joints=tuple(robot.joints),
        arm_actuators=np.array([model.actuator(name).id for name in arm_actuator_names]),
        modes=modes,
        gripper_actuators=gripper_actuators,
        gripper_closed=_closed_controls(gripper, model.actuator_ctrlrange[gripper_actuators]),
        init_qpos=init_qpos,
        gripper_joints=tuple(gripper.joints),
        gripper_init_qpos=np.array(gripper.init_qpos, dtype=float),
        object_bodies=tuple(obj.root_body for obj in mujoco_objects),
        arm=arm,
    )


def _placed_robot(spec: RobotSpec):
    """robosuite's robot of `spec` on its mount, with its gripper, where the table's arena wants it."""
    robot = create_robot(spec.robosuite, idn=ROBOT_IDN)
    robot.add_base(robot_base_factory(robot.default_base, idn=ROBOT_IDN))
    robot.update_joints()
    robot.update_actuators()
    gripper_name = robot.default_gripper[ARM] if spec.gripper == "default" else spec.gripper
    gripper = gripper_factory(gripper_name, idn=f"{ROBOT_IDN}_{ARM}")
    robot.add_gripper(gripper, robot.eef_name[ARM])
    robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
    return robot, gripper


def arm_model(spec: RobotSpec) -> ArmModel:
    """The arm of `spec` compiled alone (built once per arm and process)."""
    if spec not in _ARM_MODELS:
        robot, _ = _placed_robot(spec)
        world = MujocoWorldBase()
        world.merge(robot)
        _drop_robot_visuals(world.root)
        model = mujoco.MjModel.from_xml_string(ET.tostring(world.root, encoding="unicode"))
        ids = [model.joint(j).id for j in robot.joints]
        _ARM_MODELS[spec] = ArmModel(
            model,
            np.array(model.jnt_qposadr[ids]),
            np.array(model.jnt_dofadr[ids]),
            _arm_mass_matrix(model, robot.joints, np.array(robot.init_qpos, dtype=float)),
        )
    return _ARM_MODELS[spec]


def _drop_robot_visuals(root: ET.Element) -> None:
    """Remove the robot's visual geoms and the meshes only they used. No image shows the arm (it is out
    of view at every push boundary), yet parsing their 45 MB of OBJ files took 1.4 s of each process's
    first scene and uploading them 0.6 s of its render context. Inertia comes from the collision geoms
    and the bodies' own inertials (robosuite's inertiagrouprange is 0 0), so physics is unchanged."""
    for body in root.iter("body"):
        if (body.get("name") or "").startswith(ROBOT_BODY_PREFIXES):
            for geom in body.findall("geom"):
                if geom.get("group") == str(VISUAL_GROUP):
                    body.remove(geom)
    _remove_unused(root, "mesh", {geom.get("mesh") for geom in root.iter("geom")})


def _drop_undrawn_assets(root: ET.Element) -> None:
    """Remove materials no element uses and textures no kept material uses, the skybox's among them
    (renders leave the skybox out): each texture is uploaded into every render context, and the
    arena's unused table and sky textures were 9.6 of its 14 MB."""
    _remove_unused(root, "material", {e.get("material") for e in root.iter() if e.get("material")})
    _remove_unused(root, "texture", {e.get("texture") for e in root.iter() if e.tag != "texture" and e.get("texture")})


def _remove_unused(root: ET.Element, tag: str, used: set[str | None]) -> None:
    """Remove every <asset> child `tag` whose name is not in `used`."""
    for asset in root.iter("asset"):
        for element in asset.findall(tag):
            if element.get("name") not in used:
                asset.remove(element)


def _exclude_contacts(root: ET.Element, pairs: tuple[tuple[str, str], ...]) -> None:
    contact = root.find("contact")
    if contact is None:
        contact = ET.SubElement(root, "contact")
    for body1, body2 in pairs:
        ET.SubElement(contact, "exclude", body1=body1, body2=body2)


def _mode_actuators(
    root: ET.Element, arm_joints: list[str], modes: np.ndarray, stiffness: np.ndarray, damping: np.ndarray
) -> list[str]:
    """Replace the arm's torque motors by one position actuator per mode (a fixed tendon over the arm's
    joints) and move the motors' torque limits onto the joints; returns the actuators' names."""
    actuators = root.find("actuator")
    motors = {m.get("joint"): m for m in actuators.findall("motor")}
    joints = {j.get("name"): j for j in root.iter("joint")}
    for name in arm_joints:
        limits = motors[name].get("ctrlrange")
        if limits is not None:
            joints[name].attrib.update(actuatorfrclimited="true", actuatorfrcrange=limits)
        actuators.remove(motors[name])
    tendons = root.find("tendon")
    if tendons is None:
        tendons = ET.SubElement(root, "tendon")
    names = []
    for k, (mode, kp, kv) in enumerate(zip(modes, stiffness, damping)):
        tendon = ET.SubElement(tendons, "fixed", name=f"arm_mode{k}")
        for joint, coef in zip(arm_joints, mode):
            ET.SubElement(tendon, "joint", joint=joint, coef=f"{coef:.17g}")
        names.append(f"arm_mode{k}_position")
        ET.SubElement(
            actuators,
            "position",
            name=names[-1],
            tendon=f"arm_mode{k}",
            kp=f"{kp:.17g}",
            kv=f"{kv:.17g}",
            ctrllimited="false",
        )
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


def _arm_mass_matrix(model: mujoco.MjModel, arm_joints: list[str], arm_qpos: np.ndarray) -> np.ndarray:
    """The arm joints' block of the joint-space inertia (armature included) with the arm at `arm_qpos`."""
    data = mujoco.MjData(model)
    ids = [model.joint(j).id for j in arm_joints]
    data.qpos[model.jnt_qposadr[ids]] = arm_qpos
    mujoco.mj_forward(model, data)
    dofs = model.jnt_dofadr[ids]
    block = np.empty((len(dofs), len(dofs)))
    unit, column = np.zeros(model.nv), np.zeros(model.nv)
    for i, dof in enumerate(dofs):
        unit[:] = 0.0
        unit[dof] = 1.0
        mujoco.mj_mulM(model, data, column, unit)
        block[:, i] = column[dofs]
    return (block + block.T) / 2
