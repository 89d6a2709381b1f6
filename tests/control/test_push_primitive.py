"""The push primitive: tracking, effect on a block, and refusals that leave the scene untouched."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import push_through

from kinet_manip.control.pusher import REJECT_REASONS, Push, Pusher, PushResult
from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.errors import KinetError, ObjectStateWithheld, PushRejected
from kinet_manip.sim.workspace import PUSH_REGION


def _block_at_centre(world, pusher, yaw: float) -> np.ndarray:
    pusher.reset()
    spec = world.objects[0]
    pose = np.r_[PUSH_REGION.centre, TABLE_TOP_Z + spec.bottom_offset, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    world.set_object_poses(pose[None])
    world.settle(pusher.home_q, 0.2)
    return world.object_poses()[0]


@pytest.mark.parametrize("heading_deg", [0.0, 135.0, -90.0])
def test_push_tracks_the_line_and_moves_the_block_along_it(one_block, heading_deg):
    world, pusher = one_block
    pose = _block_at_centre(world, pusher, yaw=0.0)
    heading = np.deg2rad(heading_deg)
    half = np.array(world.objects[0].bbox_max[:2])
    back = float(np.abs(half * [np.cos(heading), np.sin(heading)]).sum()) + 0.025
    result = pusher.push(push_through(pose, heading, back=back, length=0.10), trace=True)
    track = result.tracking_mm()
    assert track["median"] <= 10.0 and track["max"] <= 20.0, track
    moved = result.objects_after[0, :2] - result.objects_before[0, :2]
    assert np.linalg.norm(moved) >= 0.06, moved
    direction = np.array([np.cos(heading), np.sin(heading)])
    angle = np.degrees(np.arccos(moved @ direction / np.linalg.norm(moved)))
    assert angle <= 30.0, angle
    assert np.all(np.isfinite(result.joint_q)) and world.warnings() == {}
    # back at the camera-clear home, at rest
    assert np.linalg.norm(world.ee_pose()[0] - pusher.home_ee) < 0.02  # back home (images are taken now)


def test_push_from_pixels_starts_where_the_pixel_points(one_block):
    world, pusher = one_block
    pose = _block_at_centre(world, pusher, yaw=0.0)
    cam = world.cameras["top"]
    start_w = np.r_[pose[:2] - [world.objects[0].bbox_max[0] + 0.025, 0.0], TABLE_TOP_Z]
    end_w = start_w + [0.10, 0.0, 0.0]
    push = pusher.push_from_pixels("top", cam.project(start_w), cam.project(end_w))
    assert np.linalg.norm(push.start - start_w[:2]) < 1e-6
    plan = pusher.plan(push)
    t0, _ = plan.trajectory.window("push")
    k = int(round(t0 * world.config.control_freq))
    assert np.linalg.norm(plan.ee_targets[k][:2] - start_w[:2]) < 0.01


def _snapshot(world):
    return world.data.qpos.copy(), world.data.qvel.copy(), world.time


@pytest.mark.parametrize(
    "push, height, reason",
    [
        (Push(np.array([0.0, 0.0]), np.array([0.5, 0.0])), 0.02, "off_table"),
        (Push(np.array([0.0, 0.0]), np.array([0.2, 0.0])), 0.02, "outside_region"),
        (Push(np.array([-0.1, 0.1]), np.array([-0.1, 0.1001])), 0.02, "too_short"),
        (Push(np.array([np.nan, 0.0]), np.array([0.0, 0.0])), 0.02, "invalid"),
        (Push(np.array([-0.1, -0.15]), np.array([-0.1, -0.05])), -0.01, "hits_table"),
    ],
)
def test_refused_pushes_name_a_reason_and_move_nothing(one_block, push, height, reason):
    world, pusher = one_block
    pusher.reset()
    before = _snapshot(world)
    with pytest.raises(PushRejected) as info:
        pusher.push(push, height=height)
    assert info.value.reason == reason and reason in REJECT_REASONS
    assert isinstance(info.value, KinetError)
    after = _snapshot(world)
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1]) and before[2] == after[2]


def test_a_push_that_would_land_on_an_object_is_refused(one_block):
    world, pusher = one_block
    pose = _block_at_centre(world, pusher, yaw=0.0)
    with pytest.raises(PushRejected) as info:
        pusher.push(Push(pose[:2].copy(), pose[:2] + [0.08, 0.0]))
    assert info.value.reason == "lands_on_object"


def test_a_planners_pusher_feels_the_block_on_its_way_down_lifts_and_goes_home(one_block):
    """The same push with the objects unknown: planned (nothing in the check reads them), the arm stops at
    the first touch, lifts and returns home, and the block all but stays where it was."""
    world, pusher = one_block
    blind = Pusher(world, knows_objects=False)
    pose = _block_at_centre(world, pusher, yaw=0.0)
    push = Push(pose[:2].copy(), pose[:2] + [0.08, 0.0])
    result = blind.push(push, trace=True)
    descend_end = result.plan.trajectory.window("descend")[1]
    assert result.touched is not None and result.touched < descend_end
    assert len(result.plan.arm_targets) == len(result.times) < len(blind.plan(push).arm_targets) + 10
    assert result.site_path[-1][2] > TABLE_TOP_Z + 0.2 and result.line_error.size == 0
    assert np.linalg.norm(world.ee_pose()[0] - blind.home_ee) < 0.02  # back home: the next image is camera-clear
    assert np.linalg.norm(result.objects_after[0, :2] - result.objects_before[0, :2]) < 0.002
    lowest = result.site_path[:, 2].min() - TABLE_TOP_Z
    assert lowest > blind.push_height + 0.01  # it stopped well above push height: on the block's top
    # a push from behind the block runs to its end with the same pusher, untouched
    back = world.objects[0].bbox_max[0] + 0.025
    full = blind.push(push_through(world.object_poses()[0], 0.0, back=back, length=0.08))
    assert full.touched is None and np.linalg.norm(full.objects_after[0, :2] - full.objects_before[0, :2]) >= 0.04


def test_a_planners_pusher_plans_the_same_with_the_objects_anywhere(one_block):
    """Its plan reads neither the objects' poses nor their shapes: moved away, the same joint targets."""
    world, pusher = one_block
    blind = Pusher(world, knows_objects=False)
    pose = _block_at_centre(world, pusher, yaw=0.0)
    push = Push(pose[:2] - [0.05, 0.0], pose[:2] + [0.05, 0.0])
    world.set_object_poses(
        pose[None]
    )  # the same forward pass as after the move below (mj_step leaves the sites a step behind)
    here = blind.plan(push)
    world.set_object_poses(np.r_[pose[:2] + [0.0, 0.12], pose[2:]][None])
    with world.withheld():
        there = blind.plan(push)
        with pytest.raises(ObjectStateWithheld):
            world.object_poses()
        with pytest.raises(ObjectStateWithheld):
            _ = world.objects
    np.testing.assert_array_equal(here.arm_targets, there.arm_targets)
    world.object_poses()  # readable again outside


def test_a_planners_push_from_beyond_the_image_brings_back_a_block_at_the_views_edge(one_block):
    """A block half out of the top view, beside the push region: a planner's push (it knows no object)
    starts behind it where the camera sees nothing, and the block comes back into the push region."""
    world, _ = one_block
    pusher = Pusher(world, knows_objects=False)
    pusher.reset()
    camera = world.cameras["top"]
    spec = world.objects[0]
    edge = camera.pixel_to_plane(np.array([-0.5, 31.5]), TABLE_TOP_Z)[:2]  # the view's edge, beside the region
    before = world.object_poses()
    world.set_object_poses(np.r_[edge, TABLE_TOP_Z + spec.bottom_offset, 1, 0, 0, 0][None])
    world.settle(pusher.home_q, 0.2)
    start_px = camera.project(np.r_[edge + [0.0, float(spec.bbox_max[1]) + 0.04], TABLE_TOP_Z])
    end_px = camera.project(np.r_[edge - [0.0, 0.12], TABLE_TOP_Z])
    assert not camera.in_image(start_px) and camera.in_image(end_px)
    result = pusher.push(pusher.push_from_pixels("top", start_px, end_px))
    assert result.touched is None and PUSH_REGION.contains(result.objects_after[0, :2])
    world.set_object_poses(before)
    world.settle(pusher.home_q, 0.2)


def test_pixels_off_the_region_the_image_or_the_table_are_refused_a_start_may_lie_beyond_the_image(one_block):
    world, pusher = one_block
    with pytest.raises(PushRejected) as info:
        pusher.plan(pusher.push_from_pixels("angled", (32.0, 0.0), (32.0, 10.0)))
    assert info.value.reason == "outside_region"
    with pytest.raises(PushRejected) as info:
        pusher.push_from_pixels("top", (10.0, 10.0), (-3.0, 5.0))  # an end outside the image
    assert info.value.reason == "off_table" and "-3.0" in str(info.value)
    beyond = pusher.push_from_pixels("top", (-3.0, 5.0), (10.0, 10.0))  # a start beyond it, on the table
    np.testing.assert_allclose(world.cameras["top"].project(np.r_[beyond.start, TABLE_TOP_Z]), [-3.0, 5.0], atol=1e-6)
    with pytest.raises(PushRejected) as info:
        pusher.push_from_pixels("top", (-300.0, 5.0), (10.0, 10.0))  # a start beyond the table
    assert info.value.reason == "off_table" and "-300.0" in str(info.value)
    with pytest.raises(KinetError):
        pusher.push_from_pixels("side", (1.0, 1.0), (2.0, 2.0))


def test_result_records_are_consistent(one_block):
    world, pusher = one_block
    pose = _block_at_centre(world, pusher, yaw=0.0)
    back = world.objects[0].bbox_max[0] + 0.025
    result: PushResult = pusher.push(push_through(pose, 0.0, back=back, length=0.08), trace=True)
    steps = len(result.plan.arm_targets)
    assert result.times.shape == (steps,) and np.all(np.diff(result.times) > 0)
    assert result.site_path.shape == (steps * world.control_substeps, 3)
    assert result.object_poses.shape == (steps, 1, 7)
    np.testing.assert_allclose(result.object_poses[-1], result.objects_after)


def test_a_traced_push_is_the_same_physics_as_an_untraced_one(one_block):
    world, pusher = one_block
    pose = _block_at_centre(world, pusher, yaw=0.0)
    push = push_through(pose, 0.0, back=world.objects[0].bbox_max[0] + 0.025, length=0.06)
    start = world.snapshot()
    world.restore(start)
    plain = pusher.push(push)
    after_plain = world.data.qpos.copy()
    world.restore(start)
    traced = pusher.push(push, trace=True)
    np.testing.assert_array_equal(world.data.qpos, after_plain)  # bit for bit: one call of n steps is n calls of one
    np.testing.assert_array_equal(traced.ee_pos, plain.ee_pos)
    substeps = world.control_substeps
    np.testing.assert_array_equal(traced.site_path[substeps - 1 :: substeps], plain.site_path)


def test_ik_on_the_arm_alone_reaches_the_joints_it_reaches_on_the_whole_scene(one_block):
    """The pusher solves IK on the arm compiled alone (sim.scene.ArmModel); the scene's other joints
    (fingers held, objects free) must change nothing about the arm joints mink reaches."""
    from kinet_manip.control.ik import ArmIK

    world, pusher = one_block
    spec, arm = world.robot_spec, world.scene.arm
    costs = dict(
        position_cost=spec.position_cost, orientation_cost=spec.orientation_cost, posture_cost=spec.posture_cost
    )
    whole = ArmIK(world.model, spec.grip_site, world.arm_qpos_idx, world.arm_dof_idx, **costs)
    alone = ArmIK(
        arm.model, spec.grip_site, arm.arm_qpos_idx, arm.arm_dof_idx, scene_qpos=arm.scene_qpos(world.model), **costs
    )
    assert arm.model.nv < world.model.nv
    start = world.data.qpos.copy()
    for ik in (whole, alone):
        ik.reset(start)
    np.testing.assert_array_equal(whole.site_position(), alone.site_position())
    for k in range(40):
        target = whole.site_position() + 0.004 * np.array([np.cos(k / 5), np.sin(k / 7), -0.5])
        np.testing.assert_allclose(alone.step(target, 0.05), whole.step(target, 0.05), atol=1e-12, rtol=0)


def test_a_push_may_start_outside_the_push_region_to_bring_a_block_back_from_its_edge(one_block):
    """A block at the push region's edge is pushed back towards the middle by a push that starts behind
    it, outside the region; the start region bounds that, and the end stays in the push region."""
    from kinet_manip.sim.workspace import START_REGION

    world, pusher = one_block
    pusher.reset()
    spec = world.objects[0]
    edge = np.array([PUSH_REGION.x_max - 0.01, 0.0])
    world.set_object_poses(np.r_[edge, TABLE_TOP_Z + spec.bottom_offset, 1, 0, 0, 0][None])
    world.settle(pusher.home_q, 0.2)
    start = edge + [float(spec.bbox_max[0]) + 0.035, 0.0]
    assert START_REGION.contains(start) and not PUSH_REGION.contains(start)
    result = pusher.push(Push(start, edge - [0.08, 0.0]))
    assert result.objects_after[0, 0] < edge[0] - 0.03  # the block came back towards the middle
    for push, says in (
        (
            Push(np.array([START_REGION.x_max + 0.01, 0.0]), np.array([0.05, 0.0])),
            f"start [{round(START_REGION.x_max + 0.01, 3)}, 0.0] is outside the start region",
        ),
        (
            Push(np.array([0.0, 0.0]), np.array([PUSH_REGION.x_max + 0.01, 0.0])),
            "end [0.13, 0.0] is outside the push region",
        ),
    ):
        with pytest.raises(PushRejected) as info:
            pusher.check(push)
        assert info.value.reason == "outside_region" and says in str(info.value), str(info.value)
