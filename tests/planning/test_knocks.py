"""Knocks read from the image: the block a push drives into another carries it on, as the simulator does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.knocks import Knocks
from kinet_manip.sim.config import WorldConfig


@pytest.fixture(scope="module")
def row():
    """Two blocks 7 cm apart along x, the image of them, the Knocks of that image, the camera and a
    FingerWorld that pushes as the planner's arm does (poses: the check's truth only)."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.finger_world import FingerWorld
    from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND
    from kinet_manip.sim.world import PushWorld

    with PushWorld(WorldConfig(objects=2, cameras=("top",)), seed=5) as world:
        pusher = Pusher(world)
        pusher.reset()
        poses = world.object_poses()
        poses[:, 3:] = [1.0, 0.0, 0.0, 0.0]
        poses[0, :2] = [-0.10, 0.0]
        poses[1, :2] = [-0.03, 0.0]
        world.set_object_poses(poses)
        world.settle(pusher.home_q, 0.3)
        poses = world.object_poses()
        image = world.render("top")
        free = FreeSpace(world.table_image("top"), world.cameras["top"], pusher.footprint())
        fingers = FingerWorld(
            world, pusher.push_height, pusher.spec.push_speed, OBJECT_HEIGHT_BOUND["blocks"] - pusher.push_height
        )
        try:
            yield Knocks(free.regions(image)), world.cameras["top"], fingers, poses, image, free
        finally:
            fingers.close()


def _push_px(camera, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(4,) a push on the table from `start` to `end` (x, y m) in the image, as the planner gives it."""
    return np.concatenate([camera.project(np.r_[start, TABLE_TOP_Z]), camera.project(np.r_[end, TABLE_TOP_Z])])


def _seen(camera, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(N, 2) px: how far each object's centre moved in the image."""
    return camera.project(after[:, :3]) - camera.project(before[:, :3])


def _region_of_block(knocks: Knocks, camera, poses, i: int) -> int:
    return int(knocks.region_of(camera.project(poses[i : i + 1, :3]))[0])


def test_a_block_driven_into_another_carries_it_on_as_far_as_the_simulator_says(row):
    knocks, camera, fingers, poses, _, _ = row
    assert len(knocks.regions.areas) == 2
    start, end = np.array([-0.17, 0.0]), np.array([-0.05, 0.0])
    after = fingers.simulate(poses, start, end)
    seen = _seen(camera, poses, after)
    predicted = knocks.displacements(_push_px(camera, start, end)[None])[0]
    a, b = _region_of_block(knocks, camera, poses, 0), _region_of_block(knocks, camera, poses, 1)
    assert np.linalg.norm(predicted[a]) == 0.0  # the pushed block is the model's to predict
    assert np.linalg.norm(seen[1]) > 3.0  # the knock is several pixels in the simulator
    ratio = np.linalg.norm(predicted[b]) / np.linalg.norm(seen[1])
    cosine = predicted[b] @ seen[1] / (np.linalg.norm(predicted[b]) * np.linalg.norm(seen[1]))
    assert 0.5 < ratio < 1.5 and cosine > 0.9, (predicted[b], seen[1])


def test_a_push_that_drives_nothing_into_anything_knocks_nothing(row):
    knocks, camera, fingers, poses, _, _ = row
    for start, end in (
        ([-0.17, 0.10], [-0.05, 0.10]),  # beside both blocks
        ([0.04, 0.0], [0.10, 0.0]),  # away from both
        ([-0.03, -0.08], [-0.03, 0.0]),  # the second block pushed across the row, away from the first
    ):
        predicted = knocks.displacements(_push_px(camera, np.array(start), np.array(end))[None])[0]
        after = fingers.simulate(poses, np.array(start), np.array(end))
        others = np.linalg.norm(_seen(camera, poses, after), axis=1)
        assert np.abs(predicted).max() < 1.0, (start, predicted)
        assert np.sort(others)[0] < 1.0  # and the simulator agrees: at most one block moved


def test_keypoints_move_with_the_region_they_sit_on(row):
    knocks, camera, _, poses, _, _ = row
    push = _push_px(camera, np.array([-0.17, 0.0]), np.array([-0.05, 0.0]))[None]
    keypoints = np.concatenate([camera.project(poses[:, :3]), [[1.0, 1.0]]])  # on each block, and on bare table
    moved = knocks.keypoint_knocks(push, keypoints)[0]
    b = _region_of_block(knocks, camera, poses, 1)
    assert np.allclose(moved[1], knocks.displacements(push)[0, b])
    assert np.allclose(moved[[0, 2]], 0.0)


def test_graphmpc_charges_a_push_that_knocks_an_object_off_its_goal(row):
    """Both blocks at their goal: a push that drives one into the other scores worse than the model alone
    says, by the knocked keypoints' distance, and a push that knocks nothing scores as the model says."""
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.planning.planners import GraphMPC, PlannerSettings

    knocks, camera, _, _, image, free = row
    model = load_trained_model(Path(__file__).parents[2] / "assets/models/kinet-blocks.pt", kinet_only=True)[0]
    planner = GraphMPC(model, image, PlannerSettings(candidates=8), free_space=free)
    into = _push_px(camera, np.array([-0.17, 0.0]), np.array([-0.05, 0.0]))
    beside = _push_px(camera, np.array([-0.17, 0.10]), np.array([-0.05, 0.10]))
    pushes = np.stack([into, beside])
    graph = planner.scorer.encode(image)
    floor = knocks.keypoint_knocks(pushes, planner.scorer.keypoints_px(graph))
    assert np.linalg.norm(floor[0], axis=1).max() > 5.0 and not floor[1].any()
    alone = planner.scorer.score(graph, pushes)
    charged = planner.scorer.score(graph, pushes, floor)
    assert charged[0] < alone[0] - 0.02  # normalised units: at least a pixel a keypoint, averaged
    assert charged[1] == alone[1]
    ranking = planner._rank(graph, pushes, np.random.default_rng(0), None, knocks)
    assert np.allclose(np.sort(ranking.scores), np.sort(charged))
