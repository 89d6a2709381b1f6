"""FingerWorld: a PushWorld's table and objects with only the arm's low gripper parts, for fast what-ifs.

The arm's transfers never reach the objects; only the gripper's lowest parts do, while they come down to
push height, push and lift. So trying a push needs the table, the objects and those parts alone: here,
copies of the arm's colliding gripper geoms on one kinematic body whose origin is the grip site, moved
along the push primitive's descend, push and ascend segments with its minimum-jerk time law
(control/pusher.py), then held up while the objects come to rest.

    fingers = FingerWorld(
        world, spec.push_height, spec.push_speed, reach=OBJECT_HEIGHT_BOUND["blocks"] - spec.push_height
    )
    after = fingers.simulate(world.object_poses(), start, end)   # (N, 7); `world` itself is not touched

The objects are built from the PushWorld's own specs (same shapes, masses, friction) and the physics
options are copied from its model. Left out: the arm's compliance, its few degrees of wrist sway, its
tracking error (the finger follows its path exactly) and the transfers before and after.

Why a heavy body on three slide joints whose position and velocity are set along the path, not a mocap
body: MuJoCo gives a mocap body no velocity, so its contacts see a pushed object slide along a finger
that in fact carries it. With the arm's own grip-site path replayed on 18 pushes, a mocap finger left
the blocks a median 1.8 cm from where the arm left them, the jointed one 0.4 cm.

Why it is fast: nothing can move while every object is at rest and the finger keeps clear of them all
(oriented bounding boxes, GAP apart), so those steps are skipped: the descent onto bare table, the
start of the push before the finger reaches a block, the lift once it rises clear of resting objects,
the rest of the settling once they stop. An object the path never comes near, standing apart from the
others, is taken out of the contact solver (frozen) until another object comes close. A 10 cm push
through one of 3 blocks then runs 215 to 335 of its 745 physics steps, and ends < 1 mm from where
all 745 steps leave the objects.
"""

from __future__ import annotations

import shutil
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)

# isort: split

from robosuite.models.tasks import ManipulationTask

from kinet_manip.control.ik import (
    DOWN,
)  # the grip site's orientation while pushing: z down at the table, x along world +x
from kinet_manip.control.trajectory import min_jerk
from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.errors import ConfigError
from kinet_manip.sim.arena import build_arena
from kinet_manip.sim.models import build_object
from kinet_manip.sim.render import VISUAL_GROUP
from kinet_manip.sim.scene import parked_poses
from kinet_manip.sim.world import GRIPPER_CLOSING_TIME, PushWorld

FINGER_BODY = "kinet_finger"
LIFT = 0.05  # m: the finger comes down from this far above push height and goes back up as far
SETTLE_TIME = 0.3  # s with the finger held up after the push, for the objects to come to rest
PARK = (0.0, 0.0, 3.0)  # the finger waits here between pushes, far above the table and every object
FINGER_MASS = 100.0  # kg: contacts barely change the finger's velocity within a chunk of steps
CHUNK = 4  # physics steps per setting of the finger's velocity (piecewise linear between path points 8 ms apart)
TOUCH_FORCE = 0.5  # N: pressing on an object this hard on the way down stops the descent (the Pusher's wrist threshold)
CLOSING_TIME = 2.5 * GRIPPER_CLOSING_TIME  # s: the fingers close from robosuite's open start and stop moving
GAP = 0.002  # m: the finger's box and an object's boxes this far apart do not touch (a step moves the finger < 1 mm)
TOUCH_DEPTH = 0.0005  # m: boxes overlapping less than this only touch (contacts at rest sink about 0.1 mm)
WAKE_GAP = (
    0.01  # m: a frozen object comes back once another's bounding circle is this close (< 3 mm a chunk at push speed)
)
FASTEST = 1.0  # m/s: no point of an object moves faster (pushes peak at 0.32 m/s); paces the waking checks
REST_SPEED = 1e-3  # m/s and rad/s: every object slower than this is at rest
COPIED_GEOM_FIELDS = (
    "friction",
    "condim",
    "solref",
    "solimp",
    "margin",
    "gap",
    "priority",
    "contype",
    "conaffinity",
    "group",
)
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


class FingerWorld:
    """The table and the objects of a PushWorld with a kinematic body carrying the arm's low gripper geoms.

    push_height: grip site above the table top while pushing (m); push_speed: mean speed along the push (m/s);
    reach: the colliding gripper geoms whose bottom comes lower than this above the grip site (m, gripper
    pointing down, fingers closed) are copied: the parts that can meet an object while the arm pushes.
    After `simulate`, `touched` says whether the finger met an object on its way down (it then lifted
    from there, as the Pusher does, and pushed nothing) and `steps` how many physics steps it ran.
    """

    def __init__(self, world: PushWorld, push_height: float, push_speed: float, reach: float) -> None:
        for name, value, low in (
            ("push_height", push_height, 0.0),
            ("push_speed", push_speed, 1e-3),
            ("reach", reach, 0.0),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not value >= low
                or not np.isfinite(value)
            ):
                raise ConfigError(f"FingerWorld {name} must be a finite number of at least {low}, got {value!r}")
        self.push_z = TABLE_TOP_Z + float(push_height)
        self.push_speed = float(push_speed)
        self.vertical_speed = float(world.robot_spec.vertical_speed)
        self.vertical_time = max(0.3, LIFT / self.vertical_speed)
        self.touched, self.steps = False, 0
        self.shortcuts = (
            True  # False: every step of the path simulated (the reference the shortcuts are checked against)
        )
        self._workdir = Path(tempfile.mkdtemp(prefix="kinet_fingers_"))
        try:
            self.finger_geoms = low_gripper_geoms(world, float(reach))
            if not self.finger_geoms:
                raise ConfigError(
                    f"no colliding gripper geom of {world.robot_spec.name} comes lower than "
                    f"reach {reach!r} m above its grip site"
                )
            self.model = self._build(world)
            self.data = mujoco.MjData(self.model)
        except BaseException:
            self.close()
            raise
        m = self.model
        self.timestep = float(m.opt.timestep)
        self.object_bodies = np.array([m.body(world.model.body(int(b)).name).id for b in world.object_bodies])
        self.object_qpos_adr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.object_bodies])
        self.object_dof_adr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.object_bodies])
        finger = m.body(FINGER_BODY).id
        self._finger_qpos = int(
            m.jnt_qposadr[m.body_jntadr[finger]]
        )  # three slide joints: world x, y, z of the grip site
        self._finger_dof = int(m.jnt_dofadr[m.body_jntadr[finger]])
        self._object_dofs = (self.object_dof_adr[:, None] + np.arange(6)).ravel()
        self._finger_geom = m.geom_bodyid == finger
        object_root = np.isin(m.body_rootid[m.geom_bodyid], m.body_rootid[self.object_bodies])
        colliding = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self._object_geom = object_root & colliding & ~self._finger_geom
        self._object_geoms = np.flatnonzero(self._object_geom)
        roots = m.body_rootid[m.geom_bodyid[self._object_geoms]]
        self._geom_object = (roots[:, None] == m.body_rootid[self.object_bodies][None]).astype(
            np.int32
        )  # (G, N) one-hot
        self._contype = m.geom_contype[self._object_geoms].copy()
        self._conaffinity = m.geom_conaffinity[self._object_geoms].copy()
        self._finger_boxes = _finger_boxes(
            m, np.flatnonzero(self._finger_geom)
        )  # (F, 2, 3) each geom's lo, hi about the site
        self._finger_box = self._finger_boxes[:, 0].min(axis=0), self._finger_boxes[:, 1].max(axis=0)
        # (6N, N): |qvel| @ it bounds each object's fastest point (speed plus spin times radius)
        self._rest_weights = np.zeros((len(self._object_dofs), len(self.object_bodies)))
        self._object_radius = _object_radius(m, self.object_bodies, self._object_geom)
        self._frozen = np.zeros(len(self.object_bodies), dtype=bool)
        self._reach_apart = (
            self._object_radius[:, None] + self._object_radius[None] + WAKE_GAP
        )  # (N, N) centres closer may touch
        for i, radius in enumerate(self._object_radius):
            self._rest_weights[6 * i : 6 * i + 3, i] = 1.0
            self._rest_weights[6 * i + 3 : 6 * i + 6, i] = radius
        self._force = np.zeros(6)
        self._place_finger(np.array(PARK))
        mujoco.mj_kinematics(m, self.data)

    # --- construction -------------------------------------------------------------------------------
    def _build(self, world: PushWorld) -> mujoco.MjModel:
        """The arena and the objects from the PushWorld's specs, the finger on its slide joints, its options."""
        objects = [
            build_object(spec, self._workdir) for spec in world._objects
        ]  # not .objects: it raises inside withheld()
        task = ManipulationTask(mujoco_arena=build_arena(world.table_texture), mujoco_robots=[], mujoco_objects=objects)
        root = task.root
        _drop_drawing(root)
        asset, worldbody = root.find("asset"), root.find("worldbody")
        body = ET.SubElement(worldbody, "body", name=FINGER_BODY, pos="0 0 0", gravcomp="1")
        ET.SubElement(body, "inertial", pos="0 0 0", mass=_fmt(FINGER_MASS), diaginertia="1 1 1")
        for axis, name in zip(np.eye(3), "xyz"):
            ET.SubElement(
                body,
                "joint",
                name=f"{FINGER_BODY}_{name}",
                type="slide",
                axis=_fmt(axis),
                limited="false",
                damping="0",
                armature="0",
                frictionloss="0",
                stiffness="0",
            )
        src = world.model
        for k, (g, pos, rot) in enumerate(self.finger_geoms):
            attrs = {
                "name": f"{FINGER_BODY}_{k}",
                "pos": _fmt(DOWN @ pos),
                "quat": _fmt(_quat(DOWN @ rot)),
                "rgba": "0.2 0.2 0.2 1",
            }
            attrs.update({field: _fmt(getattr(src, f"geom_{field}")[g]) for field in COPIED_GEOM_FIELDS})
            kind = mujoco.mjtGeom(int(src.geom_type[g]))
            attrs["type"] = kind.name.removeprefix("mjGEOM_").lower()
            if kind == mujoco.mjtGeom.mjGEOM_MESH:
                mesh = int(src.geom_dataid[g])
                adr, n = src.mesh_vertadr[mesh], src.mesh_vertnum[mesh]
                ET.SubElement(asset, "mesh", name=attrs["name"], vertex=_fmt(src.mesh_vert[adr : adr + n].ravel()))
                attrs["mesh"] = attrs["name"]
            else:
                attrs["size"] = _fmt(src.geom_size[g][: _SIZE_COUNT.get(kind, 3)])
            ET.SubElement(body, "geom", **attrs)
        model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        _copy_options(src.opt, model.opt)
        return model

    # --- simulation --------------------------------------------------------------------------------
    def simulate(self, object_poses: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """The objects' poses (N, 7: position, wxyz quaternion) after the finger pushes from `start` to
        `end` (x, y in metres) with the objects at rest at `object_poses` before: down to push height,
        along the line, up, then SETTLE_TIME s held up. The PushWorld is not used."""
        poses = np.asarray(object_poses, dtype=float)
        if poses.shape != (len(self.object_bodies), 7) or not np.all(np.isfinite(poses)):
            raise ConfigError(
                f"object_poses must be finite ({len(self.object_bodies)}, 7) poses, got shape {poses.shape}"
            )
        a, b = (np.asarray(p, dtype=float) for p in (start, end))
        if a.shape != (2,) or b.shape != (2,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ConfigError(f"start and end must be finite (x, y) points, got {a.tolist()} -> {b.tolist()}")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)  # also clears the solver's warm start: the same call gives the same answer
        for adr, pose in zip(self.object_qpos_adr, poses):
            d.qpos[adr : adr + 7] = pose
        self.touched, self.steps = False, 0
        low, low_end = np.r_[a, self.push_z], np.r_[b, self.push_z]
        descend = _path(low + [0, 0, LIFT], low, self.vertical_time, self.timestep)
        push = _path(low, low_end, max(0.4, float(np.linalg.norm(b - a)) / self.push_speed), self.timestep)
        ascend = _path(low_end, low_end + [0, 0, LIFT], self.vertical_time, self.timestep)
        self._place_finger(descend[0])
        path = np.concatenate([descend, push[1:], ascend[1:]])
        try:
            if self.shortcuts:
                self._freeze(~self._near(path).any(axis=0))
            self._follow(path, len(descend))
        finally:
            self._wake(self._frozen.copy())
        mujoco.mj_kinematics(m, d)
        after = np.concatenate([d.xpos[self.object_bodies], d.xquat[self.object_bodies]], axis=1)
        self._place_finger(np.array(PARK))
        return after

    def _follow(self, path: np.ndarray, descent: int) -> None:
        """Move the finger along `path` (one point per physics step, the first `descent` points its way
        down), then hold it up for SETTLE_TIME s. On the way down it goes one step at a time and lifts
        straight up from where an object first presses on it; further on, CHUNK steps at a time (position
        set at a chunk's start, the velocity that reaches the chunk's end). With shortcuts, whenever every
        object is at rest the points that keep clear of them all are skipped, and the rest of the path and
        the settling when all of it does."""
        m, d, dt = self.model, self.data, self.timestep
        q, v = slice(self._finger_qpos, self._finger_qpos + 3), slice(self._finger_dof, self._finger_dof + 3)
        near: np.ndarray | None = None  # per point of the path: may come within GAP of an object at rest
        rising = _rising_from(path)
        wake_check = 0  # the step count from which a frozen object may need waking
        k = 1  # the finger is at point k - 1
        while k < len(path):
            rest = self._at_rest()
            if self._frozen.any() and not rest and self.steps >= wake_check:  # objects at rest come no closer
                wake_check = self.steps + int(min(self._wake_neighbours(), 1.0) / (FASTEST * dt))
            if self.shortcuts and rest:
                near = self._near(path).any(axis=1) if near is None else near
                ahead = np.flatnonzero(near[k:])
                if not len(ahead) or (k - 1 >= rising and self._clear_above(path[k - 1])):
                    return
                k += int(ahead[0])
            else:
                near = None
            feeling = k < descent and not self.touched
            n = 1 if feeling else min(CHUNK - (k - 1) % CHUNK, len(path) - k)  # chunks on a fixed grid of the path
            d.qpos[q] = path[k - 1]
            d.qvel[v] = (path[k - 1 + n] - path[k - 1]) / (n * dt)
            mujoco.mj_step(m, d, n)
            self.steps += n
            k += n
            if feeling and d.ncon and self._pressed():
                self.touched = True
                here = d.qpos[q].copy()
                up = np.r_[here[:2], self.push_z + LIFT]
                path = np.concatenate(
                    [path[: k - 1], _path(here, up, max(0.3, float(up[2] - here[2]) / self.vertical_speed), dt)]
                )
                near, rising = None, k - 1
        d.qpos[q], d.qvel[v] = path[-1], 0.0
        left = int(round(SETTLE_TIME / dt))
        while left > 0:
            n = min(CHUNK, left)
            d.qvel[v] = 0.0
            mujoco.mj_step(m, d, n)
            self.steps += n
            left -= n
            if self.shortcuts and self._at_rest():
                return
            if self._frozen.any() and self.steps >= wake_check:
                wake_check = self.steps + int(min(self._wake_neighbours(), 1.0) / (FASTEST * dt))

    def _freeze(self, candidates: np.ndarray) -> None:
        """Take the objects among `candidates` (N,) bool that stand apart from every other object out of
        the simulation: no contacts, gravity compensated, at rest where they are (the finger's path
        keeps clear of them; `_wake_neighbours` returns them once another object comes close)."""
        self._frozen[:] = candidates
        self._wake_neighbours()
        frozen = np.flatnonzero(self._frozen)
        if len(frozen):
            geoms = self._object_geoms[self._geom_object[:, frozen].any(axis=1) > 0]
            self.model.geom_contype[geoms] = 0
            self.model.geom_conaffinity[geoms] = 0
            self.model.body_gravcomp[self.object_bodies[frozen]] = 1.0

    def _wake_neighbours(self) -> float:
        """Return every frozen object that an object in the simulation could reach within WAKE_GAP; returns
        how far the closest pair of an object in the simulation and a frozen one still are from that (m)."""
        xy = self.data.xpos[self.object_bodies, :2]
        gaps = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(axis=2)) - self._reach_apart  # (N, N), < 0: may touch
        while True:
            active = ~self._frozen
            close = self._frozen & (gaps[:, active] < 0.0).any(axis=1)
            if not close.any():
                return float(gaps[self._frozen][:, active].min()) if self._frozen.any() and active.any() else np.inf
            self._wake(close)

    def _wake(self, objects: np.ndarray) -> None:
        """Put `objects` (N,) bool, frozen ones, back into the simulation, at rest where they are."""
        for i in np.flatnonzero(objects & self._frozen):
            geoms = self._geom_object[:, i] > 0
            self.model.geom_contype[self._object_geoms[geoms]] = self._contype[geoms]
            self.model.geom_conaffinity[self._object_geoms[geoms]] = self._conaffinity[geoms]
            self.model.body_gravcomp[self.object_bodies[i]] = 0.0
            self.data.qvel[self.object_dof_adr[i] : self.object_dof_adr[i] + 6] = 0.0
            self._frozen[i] = False

    def _at_rest(self) -> bool:
        """Whether no point of any object moves faster than REST_SPEED: per object, the sum of its velocity's
        components plus its spin's times its radius (a bound on its fastest point; one product a check)."""
        return bool((np.abs(self.data.qvel[self._object_dofs]) @ self._rest_weights).max() < REST_SPEED)

    def _clear_above(self, site: np.ndarray) -> bool:
        """Whether the finger at `site` can rise straight up without pressing into an object as the objects
        are now: each of its geoms' boxes lies above each object geom's box or beside it, apart (up to
        TOUCH_DEPTH) along world x or y or a horizontal axis of the object geom; moving up changes neither."""
        corners, axes = self._object_boxes()
        boxes = self._finger_boxes + site  # (F, 2, 3) lo, hi in the world
        f_lo, f_hi = boxes[:, 0], boxes[:, 1]
        above = f_lo[:, None, 2] >= corners[None, :, :, 2].max(axis=2) - TOUCH_DEPTH  # (F, G)
        flat = axes[:, [0, 1, 3, 4], :2]  # (G, 4, 2): world x, world y and the geom's two horizontal axes
        extent = np.einsum("gak,gck->gac", flat, corners[:, :, :2])  # (G, 4, 8)
        centre, half = (f_lo[:, :2] + f_hi[:, :2]) / 2, (f_hi[:, :2] - f_lo[:, :2]) / 2
        mid = np.einsum("fk,gak->fga", centre, flat)
        reach = np.einsum("fk,gak->fga", half, np.abs(flat))
        apart = (mid - reach >= extent.max(axis=2) - TOUCH_DEPTH) | (mid + reach <= extent.min(axis=2) + TOUCH_DEPTH)
        return bool(np.all(above | apart.any(axis=2)))

    def _object_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """(G, 8, 3) the world corners of each object geom's box as the objects are now, and (G, 5, 3) the
        axes that may separate the finger from it: world x, y, z and the geom's x and y axes made horizontal."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        g = self._object_geoms
        rot = d.geom_xmat[g].reshape(-1, 3, 3)
        local = m.geom_aabb[g][:, None, :3] + _CORNERS[None] * m.geom_aabb[g][:, None, 3:]
        corners = d.geom_xpos[g][:, None] + np.einsum("gij,gkj->gki", rot, local)
        flat = rot[:, :, :2].transpose(0, 2, 1).copy()  # (G, 2, 3) the geoms' x and y axes
        flat[:, :, 2] = 0.0
        norm = np.linalg.norm(flat, axis=2, keepdims=True)
        flat = np.where(norm > 1e-6, flat / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0]))
        return corners, np.concatenate([np.broadcast_to(np.eye(3), (len(g), 3, 3)), flat], axis=1)

    def _near(self, path: np.ndarray) -> np.ndarray:
        """(K, N) per point of `path` and object: whether the finger there may come within GAP of the object
        as the objects are now. The finger's world-axis box against each object geom's oriented box,
        separated along world x, y or z or either horizontal axis of the geom (a separating axis proves them apart)."""
        corners, axes = self._object_boxes()
        extent = np.einsum("gak,gck->gac", axes, corners)  # (G, 5, 8)
        lo, hi = self._finger_box
        half, mid = np.abs(axes) @ ((hi - lo) / 2), axes @ ((hi + lo) / 2)  # (G, 5)
        centre = np.einsum("pk,gak->pga", path, axes) + mid  # (K, G, 5)
        touching = (centre - half < extent.max(axis=2) + GAP) & (centre + half > extent.min(axis=2) - GAP)
        return (touching.all(axis=2).astype(np.int32) @ self._geom_object) > 0

    def _pressed(self) -> bool:
        """Whether an object presses on the finger with more than TOUCH_FORCE newtons."""
        d = self.data
        g1, g2 = d.contact.geom1, d.contact.geom2
        hits = np.flatnonzero(
            (self._finger_geom[g1] & self._object_geom[g2]) | (self._finger_geom[g2] & self._object_geom[g1])
        )
        for i in hits:
            mujoco.mj_contactForce(self.model, d, int(i), self._force)
            if self._force[0] > TOUCH_FORCE:
                return True
        return False

    def _place_finger(self, site: np.ndarray) -> None:
        """The grip site at `site` (world), at rest."""
        self.data.qpos[self._finger_qpos : self._finger_qpos + 3] = site
        self.data.qvel[self._finger_dof : self._finger_dof + 3] = 0.0

    # --- teardown ------------------------------------------------------------------------------------
    def close(self) -> None:
        """Remove the folder the prism meshes were written to."""
        shutil.rmtree(self._workdir, ignore_errors=True)

    def __enter__(self) -> FingerWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# size entries MuJoCo reads per geom type (the rest of geom_size is padding)
_SIZE_COUNT = {mujoco.mjtGeom.mjGEOM_SPHERE: 1, mujoco.mjtGeom.mjGEOM_CAPSULE: 2, mujoco.mjtGeom.mjGEOM_CYLINDER: 2}


def _fmt(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(values))


def _path(a: np.ndarray, b: np.ndarray, duration: float, dt: float) -> np.ndarray:
    """(K + 1, 3) the points of a minimum-jerk segment from a to b, one per physics step from t = 0."""
    steps = max(1, int(np.ceil(duration / dt - 1e-9)))
    s = min_jerk(np.arange(steps + 1) * dt / duration)[:, None]
    return a + (b - a) * s


def _quat(rot: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, dtype=float).ravel())
    return quat


def _finger_boxes(m: mujoco.MjModel, geoms: np.ndarray) -> np.ndarray:
    """(F, 2, 3): per finger geom, the lowest and highest corner of its world-axis box about the grip site
    (the finger at qpos0, the site at the origin)."""
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    boxes = []
    for g in geoms:
        rot = data.geom_xmat[g].reshape(3, 3)
        corners = data.geom_xpos[g] + (m.geom_aabb[g][:3] + _CORNERS * m.geom_aabb[g][3:]) @ rot.T
        boxes.append([corners.min(axis=0), corners.max(axis=0)])
    return np.array(boxes)


def _object_radius(m: mujoco.MjModel, bodies: np.ndarray, object_geom: np.ndarray) -> np.ndarray:
    """(N,) per object, how far its collision geoms reach from its body's origin (m)."""
    data = mujoco.MjData(m)
    mujoco.mj_kinematics(m, data)
    radius = np.zeros(len(bodies))
    for i, body in enumerate(bodies):
        geoms = np.flatnonzero(object_geom & (m.body_rootid[m.geom_bodyid] == m.body_rootid[body]))
        reach = np.linalg.norm(data.geom_xpos[geoms] - data.xpos[body], axis=1) + m.geom_rbound[geoms]
        radius[i] = reach.max()
    return radius


def _rising_from(path: np.ndarray) -> int:
    """The index of the point from which `path` only goes straight up (len(path) - 1 when its last step moves
    sideways)."""
    sideways = np.flatnonzero(np.any(np.diff(path[:, :2], axis=0) != 0.0, axis=1))
    return int(sideways[-1]) + 1 if len(sideways) else 0


def low_gripper_geoms(world: PushWorld, reach: float) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(geom id, position, rotation) in the grip site's frame of every colliding gripper geom whose bottom
    comes lower than `reach` above the grip site while the gripper points down (DOWN), fingers closed.

    The fingers are closed on a scratch copy of the PushWorld's state as PushWorld.set_arm closes them
    (robosuite's open start, the closing controls, the arm held still, the objects parked), held until
    they stop, so the answer does not depend on the state the world is in."""
    m, scene = world.model, world.scene
    scratch = mujoco.MjData(m)
    scratch.qpos[world.arm_qpos_idx] = world.init_qpos
    fingers = [m.joint(j).id for j in scene.gripper_joints]
    scratch.qpos[m.jnt_qposadr[fingers]] = scene.gripper_init_qpos
    for adr, pose in zip(world.object_qpos_adr, parked_poses(len(world.object_qpos_adr))):
        scratch.qpos[adr : adr + 7] = pose
    scratch.ctrl[world.arm_actuators] = scene.arm_controls(world.init_qpos)
    scratch.ctrl[scene.gripper_actuators] = scene.gripper_closed
    mujoco.mj_forward(m, scratch)
    mujoco.mj_step(m, scratch, max(1, int(round(CLOSING_TIME / world.timestep))))
    mujoco.mj_kinematics(m, scratch)
    site_pos, site_rot = scratch.site_xpos[world.ee_site], scratch.site_xmat[world.ee_site].reshape(3, 3)
    low = []
    for g in world.gripper_geoms:
        if not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        rot = site_rot.T @ scratch.geom_xmat[g].reshape(3, 3)
        pos = site_rot.T @ (scratch.geom_xpos[g] - site_pos)
        down = DOWN @ rot  # the geom's axes in the world while the gripper points down
        centre, half = DOWN @ pos + down @ m.geom_aabb[g][:3], np.abs(down) @ m.geom_aabb[g][3:]
        if centre[2] - half[2] < reach:
            low.append((int(g), pos, rot))
    return low


def footprint(world: PushWorld, reach: float) -> np.ndarray:
    """(2,) half extents (x, y) in metres, about the grip site pointing down, of the geoms
    `low_gripper_geoms` finds: what of the gripper must come down on bare table."""
    m = world.model
    extent = np.zeros(2)
    for g, pos, rot in low_gripper_geoms(world, reach):
        down = DOWN @ rot
        centre, half = DOWN @ pos + down @ m.geom_aabb[g][:3], np.abs(down) @ m.geom_aabb[g][3:]
        extent = np.maximum(extent, np.abs(centre[:2]) + half[:2])
    return extent


def _drop_drawing(root: ET.Element) -> None:
    """Remove what only images use: geoms that collide with nothing in the drawn group (their mass does
    not count: robosuite's inertiagrouprange is 0 0), lights and cameras, and the meshes, materials and
    textures then unused, so that no texture is decoded and no visual mesh parsed."""
    for body in [root.find("worldbody"), *root.iter("body")]:
        for geom in body.findall("geom"):
            if geom.get("group") == str(VISUAL_GROUP) and geom.get("contype") == "0" and geom.get("conaffinity") == "0":
                body.remove(geom)
        for tag in ("light", "camera"):
            for element in body.findall(tag):
                body.remove(element)
    for geom in root.iter("geom"):
        geom.attrib.pop("material", None)
    used_meshes = {geom.get("mesh") for geom in root.iter("geom")}
    for asset in root.iter("asset"):
        for element in list(asset):
            if element.tag in ("material", "texture") or (
                element.tag == "mesh" and element.get("name") not in used_meshes
            ):
                asset.remove(element)


def option_names(opt: mujoco.MjOption) -> list[str]:
    """The names of an MjOption's fields (timestep, gravity, solver, integrator, cone, flags...)."""
    return [name for name in dir(opt) if not name.startswith("_") and not callable(getattr(opt, name))]


def _copy_options(src: mujoco.MjOption, dst: mujoco.MjOption) -> None:
    """Every physics option of `src` onto `dst`."""
    for name in option_names(src):
        value = getattr(src, name)
        setattr(dst, name, value.copy() if isinstance(value, np.ndarray) else value)
