"""FingerWorld: the table and objects of a PushWorld with only the gripper's low parts, checked against
the PushWorld itself and against the real arm's pushes from the same state."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from kinet_manip.control.pusher import Push, Pusher
from kinet_manip.errors import ConfigError, PushRejected
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.finger_world import FingerWorld, option_names
from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND, PUSH_REGION
from kinet_manip.sim.world import PushWorld

SEED = 0  # its block 0 has bare table 4 cm behind each face and no other block in the way of these pushes
HEADINGS = (0.0, np.pi / 2, np.pi, -np.pi / 2)


def _fingers(world: PushWorld) -> FingerWorld:
    spec = world.robot_spec
    return FingerWorld(
        world, spec.push_height, spec.push_speed, OBJECT_HEIGHT_BOUND[world.config.arena] - spec.push_height
    )


@pytest.fixture(scope="module")
def blocks():
    world = PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=SEED)
    pusher = Pusher(world, knows_objects=False)
    pusher.reset()
    with world.withheld():  # built as a planner would: from the specs it may not read through world.objects
        fingers = _fingers(world)
    yield world, pusher, fingers
    fingers.close()
    world.close()


def _behind(world: PushWorld, poses: np.ndarray, i: int, heading: float, gap: float = 0.04, length: float = 0.10):
    """(start, end): a push through object i's centre along `heading`, starting `gap` behind its back edge."""
    spec = world._objects[i]
    w, x, y, z = poses[i, 3:]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    corners = np.array(
        [[cx, cy] for cx in (spec.bbox_min[0], spec.bbox_max[0]) for cy in (spec.bbox_min[1], spec.bbox_max[1])]
    )
    corners = corners @ np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    d = np.array([np.cos(heading), np.sin(heading)])
    start = poses[i, :2] - (np.max(corners @ d) + gap) * d
    return start, start + length * d


def _real_push(world: PushWorld, pusher: Pusher, start: np.ndarray, end: np.ndarray):
    """The arm's push from the current state, which is restored after: (poses after, touched?)."""
    snapshot = world.snapshot()
    try:
        result = pusher.push(Push(start, end))
        return world.object_poses(), result.touched is not None
    finally:
        world.restore(snapshot)


def _colliding_geoms(model: mujoco.MjModel, body: int) -> list[int]:
    root = model.body_rootid[body]
    geoms = np.flatnonzero(
        (model.body_rootid[model.geom_bodyid] == root) & ((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    )
    return sorted(geoms, key=lambda g: model.geom(g).name)


def _assert_same_objects(world: PushWorld, fingers: FingerWorld) -> None:
    src, dst = world.model, fingers.model
    for b_src, b_dst in zip(world.object_bodies, fingers.object_bodies):
        assert src.body_subtreemass[b_src] == dst.body_subtreemass[b_dst]
        assert np.array_equal(src.body_inertia[b_src], dst.body_inertia[b_dst])
        g_src, g_dst = _colliding_geoms(src, b_src), _colliding_geoms(dst, b_dst)
        assert len(g_src) == len(g_dst) > 0
        for field in (
            "geom_type",
            "geom_size",
            "geom_friction",
            "geom_condim",
            "geom_solref",
            "geom_solimp",
            "geom_pos",
            "geom_quat",
        ):
            assert np.array_equal(getattr(src, field)[g_src], getattr(dst, field)[g_dst]), field
        assert np.array_equal(src.body_mass[src.geom_bodyid[g_src]], dst.body_mass[dst.geom_bodyid[g_dst]])
    table_src, table_dst = src.geom("table_collision").id, dst.geom("table_collision").id
    for field in ("geom_type", "geom_size", "geom_friction", "geom_pos", "geom_solref", "geom_solimp"):
        assert np.array_equal(getattr(src, field)[table_src], getattr(dst, field)[table_dst]), field


def test_objects_table_and_physics_options_are_the_push_worlds(blocks):
    world, _, fingers = blocks
    _assert_same_objects(world, fingers)
    names = option_names(world.model.opt)
    assert {"timestep", "gravity", "solver", "integrator", "cone", "impratio", "iterations", "disableflags"} <= set(
        names
    )
    for name in names:
        assert np.array_equal(getattr(world.model.opt, name), getattr(fingers.model.opt, name)), name


def test_the_finger_is_the_grippers_low_geoms_where_they_are_at_home(blocks):
    """Each copied geom has its source's shape and contact parameters, and sits about the grip site as
    the arm's own geom does with the arm at home (fingers closed, gripper pointing down)."""
    world, pusher, fingers = blocks
    src, m = world.model, fingers.model
    assert fingers.finger_geoms and all(g in world.gripper_geoms for g, _, _ in fingers.finger_geoms)
    assert np.allclose(world.arm_qpos(), pusher.home_q, atol=1e-3)  # at home since pusher.reset()
    site = world.data.site_xpos[world.ee_site].copy()
    data = mujoco.MjData(m)
    data.qpos[fingers._finger_qpos : fingers._finger_qpos + 3] = site
    mujoco.mj_kinematics(m, data)
    for k, (g, _, _) in enumerate(fingers.finger_geoms):
        copy = m.geom(f"kinet_finger_{k}").id
        for field in (
            "geom_type",
            "geom_size",
            "geom_friction",
            "geom_condim",
            "geom_solref",
            "geom_solimp",
            "geom_margin",
            "geom_gap",
            "geom_priority",
            "geom_contype",
            "geom_conaffinity",
        ):
            assert np.allclose(getattr(src, field)[g], getattr(m, field)[copy]), field
        assert np.linalg.norm(data.geom_xpos[copy] - world.data.geom_xpos[g]) < 1e-3
        assert np.allclose(data.geom_xmat[copy], world.data.geom_xmat[g], atol=1e-2)


def test_a_push_through_a_block_moves_it_along_the_push_as_the_arm_does(blocks):
    world, pusher, fingers = blocks
    poses = world.object_poses()
    for heading in HEADINGS:
        start, end = _behind(world, poses, 0, heading)
        after = fingers.simulate(poses, start, end)
        assert not fingers.touched
        moved = after[0, :2] - poses[0, :2]
        direction = np.array([np.cos(heading), np.sin(heading)])
        angle = np.degrees(np.arccos(moved @ direction / np.linalg.norm(moved)))
        assert 0.04 < np.linalg.norm(moved) < 0.10 and angle < 30.0, (heading, moved, angle)
        assert np.all(np.linalg.norm(after[1:, :3] - poses[1:, :3], axis=1) < 0.002)
        real, touched = _real_push(world, pusher, start, end)
        assert not touched
        assert np.linalg.norm(after[0, :2] - real[0, :2]) < 0.02, heading


def test_pushes_like_the_planners_candidates_end_where_the_arm_leaves_the_objects(blocks):
    """Random pushes a few centimetres behind a point of a block, through it, 4-15 cm long; the arm's
    own push from the same state is the truth. Seen: the pushed block's median difference 2-4 mm,
    the largest about 1 cm; every block's largest difference under 1.5 cm."""
    world, pusher, fingers = blocks
    poses = world.object_poses()
    rng = np.random.default_rng(7)
    pushed, worst, tried = [], [], 0
    while len(pushed) < 10:
        tried += 1
        assert tried < 100
        i = int(rng.integers(len(poses)))
        heading = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.cos(heading), np.sin(heading)])
        anchor = poses[i, :2] + rng.uniform(-0.015, 0.015, size=2)
        start = anchor - (world._objects[i].footprint_radius + rng.uniform(0.01, 0.04)) * direction
        end = start + rng.uniform(0.04, 0.15) * direction
        if not (PUSH_REGION.contains(start) and PUSH_REGION.contains(end)):
            continue
        try:
            real, touched = _real_push(world, pusher, start, end)
        except PushRejected:
            continue
        after = fingers.simulate(poses, start, end)
        assert fingers.touched == touched
        error = np.linalg.norm(after[:, :2] - real[:, :2], axis=1)
        pushed.append(error[i])
        worst.append(error.max())
    print(
        f"finger world vs arm over {len(pushed)} pushes: pushed block median {np.median(pushed) * 100:.2f} cm, "
        f"max {np.max(pushed) * 100:.2f} cm; any block max {np.max(worst) * 100:.2f} cm"
    )
    assert np.median(pushed) < 0.01
    assert np.max(worst) < 0.03


def test_a_push_through_empty_table_moves_nothing(blocks):
    world, _, fingers = blocks
    poses = world.object_poses()
    corners = PUSH_REGION.corners()
    far = corners[np.argmax([np.min(np.linalg.norm(poses[:, :2] - c, axis=1)) for c in corners])]
    direction = (PUSH_REGION.centre - far) / np.linalg.norm(PUSH_REGION.centre - far)
    start, end = far + 0.01 * direction, far + 0.06 * direction
    assert np.min(np.linalg.norm(poses[:, :2] - end, axis=1)) > 0.08
    for shortcuts in (True, False):  # the shortcuts skip every step; all of them simulated, nothing moves either
        fingers.shortcuts = shortcuts
        try:
            after = fingers.simulate(poses, start, end)
        finally:
            fingers.shortcuts = True
        assert np.all(np.linalg.norm(after[:, :3] - poses[:, :3], axis=1) < 0.001)


def test_the_shortcuts_change_the_outcome_by_well_under_a_millimetre(blocks):
    world, _, fingers = blocks
    poses = world.object_poses()
    for heading in HEADINGS[:2]:
        start, end = _behind(world, poses, 0, heading)
        quick = fingers.simulate(poses, start, end)
        steps = fingers.steps
        fingers.shortcuts = False
        try:
            full = fingers.simulate(poses, start, end)
        finally:
            fingers.shortcuts = True
        assert steps < 0.7 * fingers.steps
        assert np.max(np.linalg.norm(quick[:, :3] - full[:, :3], axis=1)) < 0.0005


def test_landing_on_a_block_stops_the_descent_as_the_arm_feels_it(blocks):
    world, pusher, fingers = blocks
    poses = world.object_poses()
    start, end = poses[0, :2], poses[0, :2] + [0.05, 0.0]
    after = fingers.simulate(poses, start, end)
    assert fingers.touched
    assert np.all(np.linalg.norm(after[:, :3] - poses[:, :3], axis=1) < 0.003)
    real, touched = _real_push(world, pusher, start, end)
    assert touched and np.linalg.norm(real[0, :2] - poses[0, :2]) < 0.003


def test_simulate_leaves_the_push_world_alone_and_repeats_itself(blocks):
    world, _, fingers = blocks
    before = world.snapshot()
    poses = world.object_poses()
    start, end = _behind(world, poses, 0, HEADINGS[1])
    first = fingers.simulate(poses, start, end)
    fingers.simulate(poses, *_behind(world, poses, 1, 0.0))  # another push in between
    again = fingers.simulate(poses, start, end)
    assert np.array_equal(first, again)
    assert np.array_equal(world.data.qpos, before.qpos) and np.array_equal(world.data.qvel, before.qvel)
    assert world.data.time == before.time


def test_a_ten_centimetre_push_takes_milliseconds(blocks):
    world, _, fingers = blocks
    poses = world.object_poses()
    start, end = _behind(world, poses, 0, HEADINGS[0])
    t0 = time.process_time()
    for _ in range(20):
        fingers.simulate(poses, start, end)
    ms = (time.process_time() - t0) / 20 * 1e3
    print(f"simulate(): {ms:.1f} ms of CPU time a 10 cm push with 3 blocks ({fingers.steps} physics steps)")
    assert ms < 40.0  # 5-8 ms on a core shared with other work; loose, for slower machines


def test_bad_arguments_name_the_value(blocks):
    world, _, fingers = blocks
    with pytest.raises(ConfigError, match="push_speed"):
        FingerWorld(world, 0.02, 0.0, 0.03)
    with pytest.raises(ConfigError, match="reach"):
        FingerWorld(world, 0.02, 0.17, float("nan"))
    with pytest.raises(ConfigError, match=r"\(3, 7\)"):
        fingers.simulate(np.zeros((2, 7)), np.zeros(2), np.ones(2))
    with pytest.raises(ConfigError, match="start and end"):
        fingers.simulate(world.object_poses(), np.zeros(3), np.ones(2))


def _one_push(config: WorldConfig, seed: int, heading: float = np.pi / 2) -> list[str]:
    """Build the finger world of `config`, compare its objects, and push object 0 as the arm does;
    returns the objects' kinds."""
    world = PushWorld(config, seed=seed)
    try:
        pusher = Pusher(world, knows_objects=False)
        pusher.reset()
        with _fingers(world) as fingers:
            _assert_same_objects(world, fingers)
            poses = world.object_poses()
            start, end = _behind(world, poses, 0, heading)
            after = fingers.simulate(poses, start, end)
            real, touched = _real_push(world, pusher, start, end)
            assert not fingers.touched and not touched
            assert np.linalg.norm(after[0, :2] - poses[0, :2]) > 0.02
            assert np.linalg.norm(after[0, :2] - real[0, :2]) < 0.02
        assert not fingers._workdir.exists()
        return [o.kind for o in world._objects]
    finally:
        world.close()


def test_held_out_shapes_prisms_from_mesh_files_included():
    assert "prism" in _one_push(WorldConfig(objects=3, cameras=("top",), geometry="ood"), seed=1)


def test_ycb_objects(ycb_root):
    _one_push(WorldConfig(arena="ycb", ycb_root=ycb_root, objects=3, cameras=("top",)), seed=1)
