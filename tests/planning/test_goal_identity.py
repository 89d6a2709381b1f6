"""The goal score knows which object is which: two blocks that swapped places are not at their goals."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from kinet_manip.export import SHIPPED
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.metrics import goal_distances
from kinet_manip.planning.closed_loop import first_feasible
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.planners import PlannerSettings, make_planner
from kinet_manip.planning.scoring import GraphScorer, image_tensor
from kinet_manip.sim.config import WorldConfig


@pytest.fixture(scope="module")
def shipped():
    return load_trained_model(SHIPPED, kinet_only=True)[0]


def _scene(world, pusher):
    """The goal (poses, image), the scene with blocks 0 and 1 swapped (image) and a fresh random scene (image)."""
    pusher.reset()
    goal_poses, goal = world.object_poses(), world.render("top")
    swapped = goal_poses.copy()
    swapped[[0, 1], :3] = goal_poses[[1, 0], :3]
    world.set_object_poses(swapped)
    world.settle(pusher.home_q, 0.3)
    swapped_image = world.render("top")
    world.place_objects()
    world.settle(pusher.home_q, 0.3)
    other = world.render("top")
    world.set_object_poses(swapped)
    world.settle(pusher.home_q, 0.3)
    return goal_poses, goal, swapped_image, other


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_swap_of_two_blocks_scores_far_from_solved(shipped, seed):
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=seed) as world:
        pusher = Pusher(world)
        goal_poses, goal, swapped, other = _scene(world, pusher)
        true_swap = goal_distances(world.object_poses(), goal_poses).mean()
    scorer = GraphScorer(shipped, goal)
    at_goal, swap, elsewhere = (scorer.goal_distance(scorer.encode(im)) for im in (goal, swapped, other))
    assert at_goal < 1e-3 < true_swap
    # a swap is as far from solved, in the score, as a good part of a scene placed anew
    assert swap >= 0.4 * elsewhere, (swap, elsewhere)


def test_graphmpc_started_from_a_swap_moves_both_blocks(shipped):
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=0) as world:
        pusher = Pusher(world, knows_objects=False)
        goal_poses, goal, _, _ = _scene(world, pusher)
        start = world.object_poses()
        camera = world.cameras["top"]
        settings = PlannerSettings(candidates=256)
        planner = make_planner(
            "graphmpc",
            shipped,
            goal,
            settings,
            valid=settings.sampler.in_workspace(camera),
            free_space=FreeSpace(world.table_image("top"), camera, pusher.footprint()),
        )
        rng = np.random.default_rng(0)
        for _ in range(12):
            with world.withheld():
                decision = planner.decide(world.render("top"), rng)
                _, plan, _, _ = first_feasible(pusher, "top", decision.candidates)
            if plan is not None:
                pusher.execute(plan)
        moved = np.linalg.norm(world.object_poses()[:2, :2] - start[:2, :2], axis=1)
        before, after = goal_distances(start, goal_poses), goal_distances(world.object_poses(), goal_poses)
    assert np.all(moved > 0.03), moved
    assert after[:2].mean() < 0.6 * before[:2].mean(), (before, after)


def test_image_tensor_takes_a_read_only_frame_without_a_warning_and_leaves_it_alone():
    frame = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(4, 4, 3)
    frame.flags.writeable = False  # as MCAP-decoded frames are
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pixels = image_tensor(frame, torch.device("cpu"))
    assert pixels.shape == (1, 3, 4, 4) and not frame.flags.writeable
    assert torch.equal(pixels[0, :, 1, 2], torch.from_numpy(frame[1, 2].astype(np.float32) / 255))
