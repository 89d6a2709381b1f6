"""PushWorld: one seeded scene (table, arm, objects, cameras) and its physics.

Building a world is the only step that touches robosuite's model classes (sim/scene.py); after that
everything is MuJoCo: the arm's joint targets go into `data.ctrl` and one control step is one
`mj_step(model, data, substeps)` call.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import mujoco
import numpy as np

from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.errors import ArenaError, CameraError, ObjectStateWithheld
from kinet_manip.sim import ycb
from kinet_manip.sim.arena import table_texture
from kinet_manip.sim.cameras import camera_from_sim
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.objects import ObjectSpec, sample_blocks
from kinet_manip.sim.render import VISUAL_GROUP, SceneRenderer
from kinet_manip.sim.robot import load_robot
from kinet_manip.sim.scene import ROBOT_BODY_PREFIXES, Scene, build_scene, parked_poses
from kinet_manip.sim.workspace import OBJECT_MARGIN, PUSH_REGION

GRIPPER_CLOSING_TIME = 0.2  # s for the fingers to close from robosuite's open start (a compact pusher)
MIN_GAP = 0.01  # free space kept between objects at placement (m)
GRIPPER_BODY_PREFIX = "gripper0_"


def footprints_overlap(a: np.ndarray, b: np.ndarray, gap: float = 0.0) -> bool:
    """Whether two convex footprints (corners in order, (k, 2)) come closer than `gap`.

    Separating-axis test on the edge normals of both polygons.
    """
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for nx, ny in np.stack([-edges[:, 1], edges[:, 0]], axis=1):
            n = np.array([nx, ny]) / np.hypot(nx, ny)
            pa, pb = a @ n, b @ n
            if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                return False
    return True


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class PushWorld:
    """A scene built from `config` and `seed`: the same pair gives the same objects, colours,
    background, start poses and images."""

    def __init__(self, config: WorldConfig, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.robot_spec = load_robot(config.robot)
        self._workdir = Path(tempfile.mkdtemp(prefix="kinet_world_"))
        self._renderer: SceneRenderer | None = None
        self._withheld = False
        try:
            self._objects = self._sample_objects()
            # Its own stream: a random table leaves the objects and poses of seed's fixed-table scene unchanged.
            self.table_texture = table_texture(config.background, np.random.default_rng([self.seed, 11]), config.arena)
            self.scene = build_scene(self.objects, self.table_texture, self._workdir, self.robot_spec)
            self._setup_references(self.scene)
            self.cameras = {
                name: camera_from_sim(self.model, self.data, name, config.image_size, config.image_size)
                for name in config.cameras
            }
            self._renderer = SceneRenderer(
                self.model,
                config.image_size,
                config.image_size,
                self.robot_geoms,
                self.object_of_geom,
                self.scenery_geoms,
            )
        except BaseException:
            self.close()
            raise

    # --- construction -------------------------------------------------------------------
    def _sample_objects(self) -> list[ObjectSpec]:
        cfg = self.config
        if cfg.arena == "blocks":
            return sample_blocks(self.rng, cfg.objects, cfg.geometry, self._workdir)
        root = ycb.resolve_root(cfg.ycb_root)
        pool = list(cfg.ycb_objects) if cfg.ycb_objects else None
        return ycb.sample_objects(self.rng, root, cfg.objects, pool)

    def _setup_references(self, scene: Scene) -> None:
        m = self.model = scene.model
        self.data = mujoco.MjData(m)
        self.arm_joints = scene.arm_joints
        self.init_qpos = scene.init_qpos
        arm_ids = [m.joint(j).id for j in scene.arm_joints]
        self.arm_qpos_idx = np.array(m.jnt_qposadr[arm_ids])
        self.arm_dof_idx = np.array(m.jnt_dofadr[arm_ids])
        self.arm_actuators = scene.arm_actuators
        self.ee_site = m.site(self.robot_spec.grip_site).id
        self.control_substeps = int(round(1.0 / self.config.control_freq / m.opt.timestep))
        self.timestep = float(m.opt.timestep)
        body_names = [m.body(i).name for i in range(m.nbody)]
        self.object_bodies = np.array([m.body(name).id for name in scene.object_bodies])
        self.object_qpos_adr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.object_bodies])
        self.object_dof_adr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.object_bodies])
        root_of_geom = m.body_rootid[m.geom_bodyid]
        self.object_of_geom = np.full(m.ngeom, -1, dtype=int)
        for i, body in enumerate(self.object_bodies):
            self.object_of_geom[root_of_geom == m.body_rootid[body]] = i
        robot_body = np.array([name.startswith(ROBOT_BODY_PREFIXES) for name in body_names])
        self.robot_geoms = np.flatnonzero(robot_body[m.geom_bodyid])
        gripper_body = np.array([name.startswith(GRIPPER_BODY_PREFIX) for name in body_names])
        self.gripper_geoms = np.flatnonzero(gripper_body[m.geom_bodyid])
        self.table_geoms = np.array([m.geom("table_collision").id])
        # drawn geoms that can hide no object from a camera over the table: floor, walls, table legs
        scenery = (m.geom_group == VISUAL_GROUP) & (self.object_of_geom < 0) & ~robot_body[m.geom_bodyid]
        scenery[m.geom("table_visual").id] = False
        self.scenery_geoms = np.flatnonzero(scenery)
        # robosuite's start: arm at its default pose, fingers open, objects parked off the table.
        self.data.qpos[self.arm_qpos_idx] = scene.init_qpos
        self.data.ctrl[self.arm_actuators] = scene.arm_controls(scene.init_qpos)
        finger_ids = [m.joint(j).id for j in scene.gripper_joints]
        self.data.qpos[m.jnt_qposadr[finger_ids]] = scene.gripper_init_qpos
        self.data.ctrl[scene.gripper_actuators] = scene.gripper_closed
        for adr, pose in zip(self.object_qpos_adr, parked_poses(len(self.object_qpos_adr))):
            self.data.qpos[adr : adr + 7] = pose
        mujoco.mj_forward(m, self.data)

    # --- state ----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def objects(self) -> list[ObjectSpec]:
        """The objects' specs (shape, size, mass, colour): ground truth, refused inside `withheld()`."""
        self._refuse_if_withheld("geometry")
        return self._objects

    @contextmanager
    def withheld(self) -> Iterator[None]:
        """Inside it, reading the objects' poses or geometry raises ObjectStateWithheld: a planner's code
        runs here, so that it decides from what a robot senses (images, its own arm, the table)."""
        previous, self._withheld = self._withheld, True
        try:
            yield
        finally:
            self._withheld = previous

    def _refuse_if_withheld(self, what: str) -> None:
        if self._withheld:
            raise ObjectStateWithheld(
                f"the objects' {what} was read while planning; a planner sees images, its own arm and the table"
            )

    def object_poses(self) -> np.ndarray:
        """(N, 7): position (m) and orientation quaternion (w, x, y, z, MuJoCo's order) per object."""
        self._refuse_if_withheld("poses")
        return np.concatenate([self.data.xpos[self.object_bodies], self.data.xquat[self.object_bodies]], axis=1)

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Grip-site position (m) and rotation matrix (3x3)."""
        return self.data.site_xpos[self.ee_site].copy(), self.data.site_xmat[self.ee_site].reshape(3, 3).copy()

    def arm_qpos(self) -> np.ndarray:
        return self.data.qpos[self.arm_qpos_idx].copy()

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far, by name (only the non-zero ones)."""
        return {
            mujoco.mjtWarning(i).name: int(self.data.warning[i].number)
            for i in range(len(self.data.warning))
            if self.data.warning[i].number
        }

    # --- set-up ---------------------------------------------------------------------------
    def place_objects(self, restarts: int = 50) -> np.ndarray:
        """Random non-overlapping poses inside the push region and both views; returns (N, 7)."""
        for _ in range(restarts):
            poses = self._try_placement(max_tries=200)
            if poses is not None:
                self.set_object_poses(poses)
                return poses
        raise ArenaError(
            f"could not place {len(self.objects)} objects ({', '.join(o.label or o.kind for o in self.objects)}) "
            f"without overlap inside the push region after {restarts} attempts"
        )

    def _try_placement(self, max_tries: int) -> np.ndarray | None:
        region = PUSH_REGION.shrink(OBJECT_MARGIN)
        # Centres keep OBJECT_MARGIN inside the push region. A block's corners do too; a YCB object's need
        # only stay in the region itself, or five of the shared objects never fit together.
        bounds = PUSH_REGION if self.config.arena == "ycb" else region
        placed: list[np.ndarray] = []  # footprint corners (4, 2) of the objects placed so far
        poses = []
        for spec in self.objects:
            half = (np.array(spec.bbox_max[:2]) - np.array(spec.bbox_min[:2])) / 2
            mid = (np.array(spec.bbox_max[:2]) + np.array(spec.bbox_min[:2])) / 2
            local = mid + half * np.array([[-1, -1], [-1, 1], [1, 1], [1, -1]])
            for _ in range(max_tries):
                xy = self.rng.uniform([region.x_min, region.y_min], [region.x_max, region.y_max])
                yaw = self.rng.uniform(-np.pi, np.pi)
                rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
                corners = local @ rot.T + xy
                if not bounds.contains(corners):
                    continue
                if any(footprints_overlap(corners, other, MIN_GAP) for other in placed):
                    continue
                pose = np.r_[xy, TABLE_TOP_Z + spec.bottom_offset + 0.001, _yaw_quat(yaw)]
                if self._visible(spec, pose):
                    break
            else:
                return None
            placed.append(corners)
            poses.append(pose)
        return np.array(poses)

    def _visible(self, spec: ObjectSpec, pose: np.ndarray) -> bool:
        lo, hi = np.array(spec.bbox_min), np.array(spec.bbox_max)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, pose[3:])
        world = corners @ rot.reshape(3, 3).T + pose[:3]
        return all(cam.in_image(cam.project(world), margin=0.5) for cam in self.cameras.values())

    def set_object_poses(self, poses: np.ndarray) -> None:
        for adr, dof, pose in zip(self.object_qpos_adr, self.object_dof_adr, poses):
            self.data.qpos[adr : adr + 7] = pose
            self.data.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_arm(self, qpos: np.ndarray) -> None:
        """Teleport the arm to `qpos` at rest and make it the actuators' target, and let the fingers
        close (an arm whose fingers start open, the Panda's, would push with them apart)."""
        self.data.qpos[self.arm_qpos_idx] = qpos
        self.data.qvel[self.arm_dof_idx] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.step(qpos, max(1, int(round(GRIPPER_CLOSING_TIME / self.timestep))))

    def snapshot(self) -> mujoco.MjData:
        """A copy of the whole simulation state (the oracle planner tries pushes and comes back)."""
        copy = mujoco.MjData(self.model)
        mujoco.mj_copyData(copy, self.model, self.data)
        return copy

    def restore(self, snapshot: mujoco.MjData) -> None:
        """Return to a `snapshot`, in place (the renderer and the pusher keep references to this MjData)."""
        mujoco.mj_copyData(self.data, self.model, snapshot)
        mujoco.mj_forward(self.model, self.data)

    # --- physics --------------------------------------------------------------------------
    def step(self, arm_target: np.ndarray, substeps: int, record_site: np.ndarray | None = None) -> None:
        """Hold the arm's absolute joint target for `substeps` physics steps: one MuJoCo call.

        record_site, if given, receives the grip-site position after every substep (substeps, 3);
        the same physics, stepped one at a time (for tracking checks at the physics rate).
        """
        self.data.ctrl[self.arm_actuators] = self.scene.arm_controls(arm_target)
        if record_site is None:
            mujoco.mj_step(self.model, self.data, substeps)
            return
        site_xpos = self.data.site_xpos[self.ee_site]
        for i in range(substeps):
            mujoco.mj_step(self.model, self.data)
            record_site[i] = site_xpos

    def settle(self, arm_target: np.ndarray, seconds: float = 0.3) -> None:
        """Let objects come to rest while the arm holds `arm_target`."""
        steps = max(1, int(round(seconds / self.timestep)))
        self.step(arm_target, steps)

    # --- images ---------------------------------------------------------------------------
    def render(self, camera: str) -> np.ndarray:
        """(H, W, 3) uint8 image of `camera`, drawn without the arm (it is out of view at home)."""
        assert self._renderer is not None
        self._require_camera(camera)
        return self._renderer.rgb(self.data, camera)

    def table_image(self, camera: str) -> np.ndarray:
        """(H, W, 3) uint8 image of `camera` with every object parked off the table: the empty table, as
        a robot photographs its workspace before the objects are put down. The state is left as it was."""
        snapshot = self.snapshot()
        try:
            self.set_object_poses(parked_poses(len(self.object_bodies)))
            return self.render(camera)
        finally:
            self.restore(snapshot)

    def render_with_robot(self, camera: str) -> np.ndarray:
        assert self._renderer is not None
        self._require_camera(camera)
        return self._renderer.rgb(self.data, camera, show_robot=True)

    def segmentation(self, camera: str, show_robot: bool = True) -> np.ndarray:
        """(H, W) uint8: 0 background, i + 1 object_i, 255 the arm (drawn unless show_robot=False)."""
        assert self._renderer is not None
        self._require_camera(camera)
        return self._renderer.segmentation(self.data, camera, show_robot=show_robot)

    def _require_camera(self, camera: str) -> None:
        if camera not in self.cameras:
            raise CameraError(f"camera {camera!r} is not rendered in this world; have: {', '.join(self.cameras)}")

    # --- teardown -------------------------------------------------------------------------
    def close(self) -> None:
        """Free the renderer (EGL complains at exit otherwise, pitfall 11)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        shutil.rmtree(self._workdir, ignore_errors=True)

    def __enter__(self) -> PushWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
