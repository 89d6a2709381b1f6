"""The push primitive: a start and an end point on the table become an arm motion.

home -> above the start -> down to push height -> straight to the end -> up -> home (-> hold).
The whole motion is planned kinematically with mink first (one IK iteration per control step,
the target sent 2/sqrt(kp) ahead to cancel the controller's lag) and checked:
reachable, no contact with the table or itself, not landing on an object. Only a plan that
passes is executed: each joint target goes to the arm's MuJoCo position actuators for one control
step of physics (sim/scene.py).

Two ways to know the scene. Collection's pusher (`knows_objects=True`) checks a plan against the
objects where they are and clears the tallest of them. A planner's pusher (`knows_objects=False`)
knows what a robot knows: the table, its own arm and reach, and how tall its arena's objects can be
(workspace.OBJECT_HEIGHT_BOUND). It plans without the objects, and on the way down it feels for them:
when the gripper presses on anything but the table or itself (the force a wrist sensor reads), the
arm stops, lifts straight up and goes home, and the result says when it touched (`PushResult.touched`;
its /push reason is schema.TOUCHED).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from kinet_manip.control.ik import ArmIK
from kinet_manip.control.trajectory import Segment, Trajectory, min_jerk
from kinet_manip.data.table import TABLE_REGION, TABLE_TOP_Z
from kinet_manip.errors import CameraError, PushRejected
from kinet_manip.sim.scene import parked_poses
from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND, PUSH_REGION, START_REGION
from kinet_manip.sim.world import PushWorld

MIN_PUSH = 0.005  # m
MAX_PUSH = 0.30  # m
HOLD_TIME = 0.1  # s at home after the push (the arm is hidden from images; objects settle during transfer_out)
MAX_IK_RESIDUAL = 0.01  # m: a plan whose IK stays further than this from its target is unreachable
IK_CONVERGED = 0.002  # m: below this one IK iteration per control step is enough
EXTRA_IK_ITERATIONS = 4
TOUCH_FORCE = 0.5  # N: a contact force on the arm above this, on its way down, is an object met
REJECT_REASONS = (
    "invalid",
    "too_short",
    "too_long",
    "off_table",
    "outside_region",
    "unreachable",
    "hits_table",
    "self_collision",
    "lands_on_object",
)


@dataclass(frozen=True)
class Push:
    """A push on the table plane: start and end (x, y) in metres, optionally from a camera's pixels."""

    start: np.ndarray
    end: np.ndarray
    camera: str | None = None
    start_px: np.ndarray | None = None
    end_px: np.ndarray | None = None

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.asarray(self.end) - np.asarray(self.start)))

    def describe(self) -> dict:
        out = {"start_world": np.round(self.start, 5).tolist(), "end_world": np.round(self.end, 5).tolist()}
        if self.camera is not None:
            out.update(
                camera=self.camera,
                start_px=np.round(self.start_px, 3).tolist(),
                end_px=np.round(self.end_px, 3).tolist(),
            )
        return out


@dataclass
class PushPlan:
    push: Push
    trajectory: Trajectory
    push_z: float
    arm_targets: np.ndarray  # (K, 7) absolute joint targets, one per control step
    ee_targets: np.ndarray  # (K, 3) where the IK aimed the grip site at each step


@dataclass
class PushResult:
    """What an executed push did, at control rate (K steps) and at physics rate for the grip site."""

    plan: PushPlan
    times: np.ndarray  # (K,) seconds since the push began, at the end of each control step
    ee_pos: np.ndarray  # (K, 3)
    ee_mat: np.ndarray  # (K, 3, 3)
    joint_q: np.ndarray  # (K, 7)
    joint_qd: np.ndarray  # (K, 7) rad/s
    object_poses: np.ndarray  # (K, N, 7) positions and wxyz quaternions
    site_path: np.ndarray  # (P, 3) grip site: after every control step, or every physics step when traced
    site_times: np.ndarray  # (P,) seconds since the push began, of each site_path row
    objects_before: np.ndarray  # (N, 7)
    objects_after: np.ndarray  # (N, 7)
    wall_time: float
    line_error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # m, along the push segment
    touched: float | None = None  # s since the push began when the gripper met an object on its way down

    def tracking_mm(self) -> dict[str, float]:
        """Median and max distance (mm) of the grip site from the commanded push line (at the rate of site_path)."""
        return {"median": float(np.median(self.line_error) * 1e3), "max": float(np.max(self.line_error) * 1e3)}


def _distance_to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    s = np.clip(((points - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=1)


class Pusher:
    """Plans and executes pushes in a PushWorld with its arm (world.robot_spec: heights, speeds, home,
    gains); owns the arm's camera-clear home pose.

    knows_objects: True for collection (plans are checked against the objects as they are); False for
    a planner, which plans from the table, the arm and the arena's height bound and feels its way down
    (the module's docstring)."""

    def __init__(self, world: PushWorld, knows_objects: bool = True) -> None:
        self.world = world
        self.knows_objects = knows_objects
        self.spec = spec = world.robot_spec
        self.dt = 1.0 / world.config.control_freq
        self.lead = spec.lead / np.sqrt(spec.kp)
        self.push_height = spec.push_height
        self.home_ee = np.array([spec.home[0], spec.home[1], TABLE_TOP_Z + spec.home[2]])
        arm = world.scene.arm
        self.ik = ArmIK(
            arm.model,
            spec.grip_site,
            arm.arm_qpos_idx,
            arm.arm_dof_idx,
            scene_qpos=arm.scene_qpos(world.model),
            position_cost=spec.position_cost,
            orientation_cost=spec.orientation_cost,
            posture_cost=spec.posture_cost,
        )
        start = world.data.qpos.copy()
        start[world.arm_qpos_idx] = world.init_qpos
        self.ik.reset(start)
        residual = self.ik.solve(self.home_ee)
        if residual > 1e-3:
            raise PushRejected(
                "unreachable", f"{spec.name}'s home pose {self.home_ee.tolist()} is {residual * 1e3:.1f} mm off"
            )
        self.home_q = self.ik.arm_q
        self._scratch = mujoco.MjData(world.model)
        self._robot_geom = np.zeros(world.model.ngeom, dtype=bool)
        self._robot_geom[world.robot_geoms] = True
        # The closed gripper's own parts touch each other (finger pads, knuckles): its mechanism, not a collision.
        self._gripper_geom = np.zeros(world.model.ngeom, dtype=bool)
        self._gripper_geom[world.gripper_geoms] = True
        self._table_geom = np.zeros(world.model.ngeom, dtype=bool)
        self._table_geom[world.table_geoms] = True
        self._known_geom = self._robot_geom | self._table_geom  # what the arm may touch without an object being there
        # A planner's kinematic check sees a scene without objects: theirs stay parked off the table.
        object_qpos = (world.object_qpos_adr[:, None] + np.arange(7)).ravel()
        self._own_qpos = np.setdiff1d(np.arange(world.model.nq), object_qpos)
        for adr, pose in zip(world.object_qpos_adr, parked_poses(len(world.object_qpos_adr))):
            self._scratch.qpos[adr : adr + 7] = pose

    # --- episode set-up ------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Arm at home, objects at fresh random poses, everything at rest; returns object poses."""
        self.world.set_arm(self.home_q)
        self.world.place_objects()
        self.world.settle(self.home_q, 0.3)
        return self.world.object_poses()

    def footprint(self) -> np.ndarray:
        """(2,) half extents (x, y) in metres, about the grip site, of the gripper's parts that come lower
        than the arena's objects can stand (workspace.OBJECT_HEIGHT_BOUND) while the arm pushes: what must
        come down on bare table. The same parts the oracle's finger world pushes with."""
        from kinet_manip.sim.finger_world import footprint

        return footprint(self.world, OBJECT_HEIGHT_BOUND[self.world.config.arena] - self.push_height)

    # --- planning ----------------------------------------------------------------------------------
    def push_from_pixels(self, camera: str, start_px, end_px) -> Push:
        """A Push from (u, v) pixels of `camera`, mapped onto the table plane. The end must be in the image;
        the start may lie beyond it (behind an object at the image's edge), on the table."""
        if camera not in self.world.cameras:
            raise CameraError(f"camera {camera!r} is not rendered in this world; have: {', '.join(self.world.cameras)}")
        cam = self.world.cameras[camera]
        px = np.array([start_px, end_px], dtype=float)
        if px.shape != (2, 2) or not np.all(np.isfinite(px)):
            raise PushRejected("invalid", f"pixels must be finite (u, v) pairs, got {px.tolist()}")
        try:
            points = np.stack([cam.pixel_to_table(px[0], in_view=False), cam.pixel_to_table(px[1])])
        except CameraError as exc:
            raise PushRejected("off_table", str(exc)) from exc
        return Push(points[0, :2], points[1, :2], camera=camera, start_px=px[0], end_px=px[1])

    def plan(self, push: Push, height: float | None = None) -> PushPlan:
        """Check `push` and plan its joint targets at the grip-site `height` above the table (the arm's
        push height); raises PushRejected (nothing moves) if it fails."""
        height = self.push_height if height is None else height
        if not np.isfinite(height):
            raise PushRejected("invalid", f"height must be finite, got {height!r}")
        start, end = self.check(push)
        trajectory, push_z = self._trajectory(start, end, height)
        return self._rollout(push, trajectory, push_z)

    def check(self, push: Push) -> tuple[np.ndarray, np.ndarray]:
        """The checks of a push that need no IK: finite ends on the table, the end in the push region and
        the start in the start region around it (sim/workspace.py), a length within bounds; returns its
        start and end, or raises PushRejected."""
        start, end = np.asarray(push.start, dtype=float), np.asarray(push.end, dtype=float)
        if start.shape != (2,) or end.shape != (2,) or not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))):
            raise PushRejected(
                "invalid", f"start and end must be finite (x, y) points, got {start.tolist()} -> {end.tolist()}"
            )
        for label, p, name, region in (("start", start, "start", START_REGION), ("end", end, "push", PUSH_REGION)):
            if not TABLE_REGION.contains(p):
                raise PushRejected(
                    "off_table", f"{label} {np.round(p, 3).tolist()} is off the table ({TABLE_REGION.describe()})"
                )
            if not region.contains(p):
                raise PushRejected(
                    "outside_region",
                    f"{label} {np.round(p, 3).tolist()} is outside the {name} region {region.describe()}",
                )
        length = float(np.linalg.norm(end - start))
        if length < MIN_PUSH:
            raise PushRejected("too_short", f"length {length:.4f} m is below {MIN_PUSH} m")
        if length > MAX_PUSH:
            raise PushRejected("too_long", f"length {length:.3f} m is above {MAX_PUSH} m")
        return start, end

    def clear_z(self, push_z: float) -> float:
        """The height the gripper travels at between pushes: the arm's clearance above the tallest object
        (a planner's pusher: above the arena's height bound), and at least 5 cm above the push."""
        if self.knows_objects:
            tallest = max(spec.height for spec in self.world.objects)
        else:
            tallest = OBJECT_HEIGHT_BOUND[self.world.config.arena]
        return max(TABLE_TOP_Z + tallest + self.spec.clearance, push_z + 0.05)

    def _trajectory(self, start: np.ndarray, end: np.ndarray, height: float) -> tuple[Trajectory, float]:
        world = self.world
        push_z = TABLE_TOP_Z + height
        spec = self.spec
        clear_z = self.clear_z(push_z)
        ee_now, _ = world.ee_pose()
        a, b = np.r_[start, push_z], np.r_[end, push_z]
        above_a, above_b = np.r_[start, clear_z], np.r_[end, clear_z]
        vertical = max(0.3, (clear_z - push_z) / spec.vertical_speed)
        home = self.home_ee.copy()
        return (
            Trajectory(
                [
                    Segment("transfer_in", ee_now, above_a, spec.transfer_time),
                    Segment("descend", above_a, a, vertical),
                    Segment("push", a, b, max(0.4, float(np.linalg.norm(b - a)) / spec.push_speed)),
                    Segment("ascend", b, above_b, vertical),
                    Segment("transfer_out", above_b, home, spec.transfer_time),
                    Segment("hold", home, home, HOLD_TIME),
                ]
            ),
            push_z,
        )

    def _rollout(self, push: Push, trajectory: Trajectory, push_z: float) -> PushPlan:
        """Joint targets per control step: mink IK up to the end of the ascent, then a joint-space
        minimum-jerk return to the exact home configuration (a redundant arm's IK would otherwise
        drift through its null space from push to push, into self-contact)."""
        world, ik, dt = self.world, self.ik, self.dt
        ik.reset(world.data.qpos, posture=self._home_full())
        steps = int(np.ceil(trajectory.duration / dt))
        arm_targets = np.empty((steps, len(world.arm_qpos_idx)))
        ee_targets = np.empty((steps, 3))
        return_start, _ = trajectory.window("transfer_out")
        return_time = trajectory.duration - return_start
        q_from: np.ndarray | None = None
        for k in range(steps):
            t_cmd = k * dt + dt / 2 + self.lead
            segment = trajectory.segment_at(k * dt)
            if t_cmd < return_start:
                target = trajectory.position(t_cmd)
                q = self._ik_step(target, k * dt, segment)
            else:
                if q_from is None:
                    q_from = ik.arm_q
                s = min_jerk(np.array((t_cmd - return_start) / (return_time - HOLD_TIME)))
                q = q_from + (self.home_q - q_from) * float(s)
                target = None
            site = self._check_contacts(q, segment, k * dt)
            ee_targets[k] = site if target is None else target
            arm_targets[k] = q
        return PushPlan(push, trajectory, push_z, arm_targets, ee_targets)

    def _ik_step(self, target: np.ndarray, t: float, segment: str) -> np.ndarray:
        # One iteration per control step, a few more on fast transfers before judging.
        residual = self.ik.solve(target, iterations=1 + EXTRA_IK_ITERATIONS, tol=IK_CONVERGED, dt=self.dt)
        q = self.ik.arm_q
        if not np.all(np.isfinite(q)) or residual > MAX_IK_RESIDUAL:
            raise PushRejected(
                "unreachable",
                f"IK is {residual * 1e3:.0f} mm from {np.round(target, 3).tolist()} at t = {t:.2f} s ({segment})",
            )
        return q

    def _home_full(self) -> np.ndarray:
        q = self.world.data.qpos.copy()
        q[self.world.arm_qpos_idx] = self.home_q
        return q

    def _check_contacts(self, arm_q: np.ndarray, segment: str, t: float) -> np.ndarray:
        """Kinematic collision check of the planned pose against the current scene; returns the
        grip-site position of that pose."""
        world, scratch = self.world, self._scratch
        if self.knows_objects:
            scratch.qpos[:] = world.data.qpos
        else:
            scratch.qpos[self._own_qpos] = world.data.qpos[self._own_qpos]
        scratch.qpos[world.arm_qpos_idx] = arm_q
        mujoco.mj_kinematics(world.model, scratch)
        mujoco.mj_collision(world.model, scratch)
        g1, g2 = scratch.contact.geom1, scratch.contact.geom2  # (ncon,) each: one array read, no loop over contacts
        r1, r2 = self._robot_geom[g1], self._robot_geom[g2]
        robot = r1 | r2
        if not robot.any():
            return scratch.site_xpos[world.ee_site].copy()
        g1, g2, r1, r2 = g1[robot], g2[robot], r1[robot], r2[robot]
        other = np.where(r1, g2, g1)
        where = f"at t = {t:.2f} s ({segment})"
        if self._table_geom[other].any():
            raise PushRejected("hits_table", f"the gripper would touch the table {where}")
        own = r1 & r2 & ~(self._gripper_geom[g1] & self._gripper_geom[g2])
        if own.any():
            i = int(np.flatnonzero(own)[0])
            names = f"{world.model.geom(int(g1[i])).name} / {world.model.geom(int(g2[i])).name}"
            raise PushRejected("self_collision", f"the arm would touch itself ({names}) {where}")
        hit = world.object_of_geom[other[~(r1 & r2)]]
        if segment in ("transfer_in", "descend") and (hit >= 0).any():
            obj = int(hit[hit >= 0][0])
            raise PushRejected(
                "lands_on_object", f"the gripper would hit {world.objects[obj].name} on its way down {where}"
            )
        return scratch.site_xpos[world.ee_site].copy()

    # --- execution -----------------------------------------------------------------------------------
    def execute(self, plan: PushPlan, trace: bool = False) -> PushResult:
        """Run a checked plan on the arm's position actuators; returns what happened.

        trace: also record the grip site after every physics step (site_path at the physics rate, for
        tracking checks); the same physics, stepped one step per MuJoCo call. A planner's pusher steps
        the way down one physics step at a time, feeling for objects; if it meets one, the rest of the
        plan is dropped for a lift and a return home (`_retreat`), and the result's plan is what ran.
        """
        world = self.world
        substeps = world.control_substeps
        t0_wall, t0_sim = time.perf_counter(), world.time
        rows: dict[str, list[np.ndarray]] = {
            k: [] for k in ("times", "ee_pos", "ee_mat", "joint_q", "joint_qd", "objects")
        }
        traced: list[np.ndarray] = []
        before = world.object_poses()
        data, site = world.data, world.ee_site
        feel_until = -1.0 if self.knows_objects else plan.trajectory.window("descend")[1]
        touched: float | None = None

        def run(q: np.ndarray, feel: bool) -> bool:
            """One control step; whether it was cut short by touch."""
            sites = np.empty((substeps, 3)) if trace else None
            if feel:
                done = self._step_feeling(q, substeps, sites)
            else:
                world.step(q, substeps, record_site=sites)
                done = substeps
            rows["times"].append(data.time - t0_sim)
            rows["ee_pos"].append(data.site_xpos[site].copy())
            rows["ee_mat"].append(data.site_xmat[site].reshape(3, 3).copy())
            rows["joint_q"].append(data.qpos[world.arm_qpos_idx].copy())
            rows["joint_qd"].append(data.qvel[world.arm_dof_idx].copy())
            rows["objects"].append(world.object_poses())
            if sites is not None:
                traced.append(sites[:done])
            return done < substeps

        for k, q in enumerate(plan.arm_targets):
            if run(q, k * self.dt < feel_until):
                touched = data.time - t0_sim
                retreat = self._retreat(plan)
                for q_back in retreat.arm_targets:
                    run(q_back, False)
                plan = PushPlan(
                    plan.push,
                    plan.trajectory,
                    plan.push_z,
                    np.concatenate([plan.arm_targets[: k + 1], retreat.arm_targets]),
                    np.concatenate([plan.ee_targets[: k + 1], retreat.ee_targets]),
                )
                break
        wall = time.perf_counter() - t0_wall
        times, ee_pos = np.array(rows["times"]), np.array(rows["ee_pos"])
        if trace:
            site_path = np.concatenate(traced)
            site_times = (np.arange(len(site_path)) + 1) * world.timestep
        else:
            site_path, site_times = ee_pos, times
        line_error = np.zeros(0)
        if touched is None:
            t_start, t_end = plan.trajectory.window("push")
            on_line = (site_times >= t_start) & (site_times <= t_end)
            a, b = np.r_[plan.push.start, plan.push_z], np.r_[plan.push.end, plan.push_z]
            line_error = _distance_to_segment(site_path[on_line], a, b)
        return PushResult(
            plan=plan,
            times=times,
            ee_pos=ee_pos,
            ee_mat=np.array(rows["ee_mat"]),
            joint_q=np.array(rows["joint_q"]),
            joint_qd=np.array(rows["joint_qd"]),
            object_poses=np.array(rows["objects"]),
            site_path=site_path,
            site_times=site_times,
            objects_before=before,
            objects_after=world.object_poses(),
            wall_time=wall,
            line_error=line_error,
            touched=touched,
        )

    def _step_feeling(self, q: np.ndarray, substeps: int, sites: np.ndarray | None) -> int:
        """Up to `substeps` physics steps towards joint target q, one at a time, stopping after the
        first in which the arm presses on something other than the table or itself; returns how many ran."""
        world = self.world
        for i in range(substeps):
            world.step(q, 1)
            if sites is not None:
                sites[i] = world.data.site_xpos[world.ee_site]
            if self._touching():
                return i + 1
        return substeps

    def _touching(self) -> bool:
        """Whether a contact presses on the arm with more than TOUCH_FORCE newtons from a geom that is
        neither the table nor the arm: what a wrist force sensor tells the arm's controller."""
        world = self.world
        contact = world.data.contact
        g1, g2 = contact.geom1, contact.geom2
        foreign = (self._robot_geom[g1] & ~self._known_geom[g2]) | (self._robot_geom[g2] & ~self._known_geom[g1])
        if not foreign.any():
            return False
        force = np.zeros(6)
        for i in np.flatnonzero(foreign):
            mujoco.mj_contactForce(world.model, world.data, int(i), force)
            if force[0] > TOUCH_FORCE:
                return True
        return False

    def _retreat(self, plan: PushPlan) -> PushPlan:
        """After a touch: straight up from where the grip site is to the travel height, then home and
        hold, as a push ends. If IK cannot plan the lift, the joints go home directly."""
        spec, world = self.spec, self.world
        ee_now, _ = world.ee_pose()
        above = np.r_[ee_now[:2], self.clear_z(plan.push_z)]
        home = self.home_ee.copy()
        trajectory = Trajectory(
            [
                Segment("ascend", ee_now, above, max(0.3, float(above[2] - ee_now[2]) / spec.vertical_speed)),
                Segment("transfer_out", above, home, spec.transfer_time),
                Segment("hold", home, home, HOLD_TIME),
            ]
        )
        try:
            return self._rollout(plan.push, trajectory, plan.push_z)
        except PushRejected:
            steps = int(np.ceil((spec.transfer_time + HOLD_TIME) / self.dt))
            q_from = world.arm_qpos()
            s = min_jerk(np.arange(1, steps + 1) * self.dt / spec.transfer_time)[:, None]
            arm_targets = q_from + (self.home_q - q_from) * s
            return PushPlan(plan.push, trajectory, plan.push_z, arm_targets, np.repeat(home[None], steps, axis=0))

    def push(self, push: Push, height: float | None = None, trace: bool = False) -> PushResult:
        """Plan, check and execute; raises PushRejected before anything moves if the push is refused."""
        return self.execute(self.plan(push, height), trace=trace)
