"""Objects the image shows at their goal are left alone, and a planner with nothing left to do pushes nothing."""

from __future__ import annotations

import numpy as np
import pytest

from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.settled import CLEARANCE_PX, settled
from kinet_manip.sim.config import WorldConfig


@pytest.fixture(scope="module")
def scenes():
    """Three blocks: the goal image; block 0 moved 4 cm; blocks 0 and 1 swapped; block 1 moved against block 2;
    the pixel centroids of the goal's blocks (segmentation: evaluation only); and the FreeSpace."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=3) as world:
        pusher = Pusher(world)
        pusher.reset()
        goal_poses = world.object_poses()
        images = {"goal": world.render("top")}
        segmentation = world.segmentation("top", show_robot=False)
        ids = [i for i in np.unique(segmentation) if i > 0]
        centroids = [np.argwhere(segmentation == i)[:, ::-1].mean(axis=0) for i in ids]
        variants = {"moved": goal_poses.copy(), "swapped": goal_poses.copy(), "touching": goal_poses.copy()}
        variants["moved"][0, 0] += 0.04
        variants["swapped"][[0, 1], :3] = goal_poses[[1, 0], :3]
        towards = goal_poses[2, :2] - goal_poses[1, :2]
        variants["touching"][1, :2] = goal_poses[2, :2] - 0.05 * towards / np.linalg.norm(towards)
        for name, poses in variants.items():
            world.set_object_poses(poses)
            world.settle(pusher.home_q, 0.3)
            images[name] = world.render("top")
        free = FreeSpace(world.table_image("top"), world.cameras["top"], pusher.footprint())
        return images, np.array(centroids), free


def test_the_regions_of_an_image_are_its_objects(scenes):
    images, centroids, free = scenes
    regions = free.regions(images["goal"])
    assert len(regions.areas) == 3
    # each block's region centroid within half a pixel of its segmentation centroid
    nearest = np.linalg.norm(regions.centres[:, None] - centroids[None], axis=-1).min(axis=1)
    assert nearest.max() < 0.5, nearest
    assert np.linalg.norm(regions.colours[:, None] - regions.colours[None], axis=-1)[~np.eye(3, dtype=bool)].min() > 0.3


def test_only_the_objects_at_their_goal_are_settled(scenes):
    images, _, free = scenes
    goal = free.regions(images["goal"])
    same = settled(goal, goal)
    assert same.every and same.mask.sum() == goal.areas.sum()
    now = free.regions(images["moved"])
    moved = settled(now, goal)
    assert not moved.every
    colour = np.linalg.norm(now.colours - goal.colours[0], axis=1)
    block0 = now.labels == np.argmin(colour) + 1  # the moved block's region, found by its colour
    assert not moved.mask[block0].any()
    assert moved.mask.sum() == now.areas.sum() - block0.sum() > 0


def test_swapped_or_touching_blocks_are_not_settled(scenes):
    images, _, free = scenes
    goal = free.regions(images["goal"])
    swapped = settled(free.regions(images["swapped"]), goal)
    assert not swapped.every
    assert swapped.mask.sum() < 0.5 * goal.areas.sum()  # the two swapped blocks are not at their goals
    touching = free.regions(images["touching"])
    assert len(touching.areas) == 2  # blocks 1 and 2 show as one region
    assert not settled(touching, goal).every


def test_a_push_through_a_settled_object_is_refused_and_one_beside_it_is_not(scenes):
    images, _, free = scenes
    goal = free.regions(images["goal"])
    at_goal = settled(goal, goal)
    u, v = goal.centres[0]
    through = [u - 8, v, u + 8, v]
    far = np.argwhere(~at_goal.mask)  # (v, u) of pixels of bare table
    distance = np.linalg.norm(far - goal.centres[:, None, ::-1], axis=-1).min(axis=0)
    v1, u1 = far[np.argmax(distance)]
    away = [u1, v1, u1 + 0.1, v1]
    assert at_goal.keeps_clear(np.array([through, away]), CLEARANCE_PX).tolist() == [False, True]


def test_graphmpc_at_its_goal_pushes_nothing_and_one_object_off_its_goal_is_pushed(scenes):
    from kinet_manip.export import SHIPPED
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.planning.planners import PlannerSettings, make_planner

    images, _, free = scenes
    model = load_trained_model(SHIPPED, kinet_only=True)[0]
    planner = make_planner("graphmpc", model, images["goal"], PlannerSettings(candidates=64), free_space=free)
    rng = np.random.default_rng(0)
    assert len(planner.decide(images["goal"], rng).candidates) == 0
    decision = planner.decide(images["moved"], rng)
    assert len(decision.candidates) == 64
    at_goal = settled(free.regions(images["moved"]), free.regions(images["goal"]))
    assert at_goal.keeps_clear(decision.candidates, CLEARANCE_PX).all()
    random = make_planner("random", model, images["goal"], PlannerSettings(candidates=64), free_space=free)
    assert len(random.decide(images["goal"], rng).candidates) == 64  # the floor does not hold


@pytest.mark.parametrize("label", ["006_mustard_bottle", "035_power_drill"])
def test_a_region_centre_stays_with_the_object_whichever_way_it_is_turned(ycb_root, label):
    """Turned about in place, an asymmetric object's pixel centroid swings around where its pose puts it
    (4-6 px apart between turns for the bottle and the drill); the centre of its smallest rectangle stays
    within a pixel of one place, so a turned object at its goal is seen there (poses read to check, as
    evaluation reads them)."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.planning.free_space import _rect_centre
    from kinet_manip.sim.world import PushWorld

    config = WorldConfig(arena="ycb", ycb_root=ycb_root, ycb_objects=(label,), objects=1, cameras=("top",))
    with PushWorld(config, seed=0) as world:
        pusher = Pusher(world)
        pusher.reset()
        free = FreeSpace(world.table_image("top"), world.cameras["top"], pusher.footprint())
        pose = world.object_poses()[0].copy()
        pose[:2] = [-0.03, 0.04]
        rect, centroid = [], []
        for yaw in np.linspace(0.0, 2 * np.pi, 8, endpoint=False):
            pose[3:] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]  # w, x, y, z: a turn about the vertical
            world.set_object_poses(pose[None])
            world.settle(pusher.home_q, 0.3)
            image = world.render("top")
            regions = free.regions(image)
            assert len(regions.areas) == 1
            where = world.cameras["top"].project(world.object_poses()[:1, :3])[0]
            v, u = np.nonzero(free.occupied(image))
            rect.append(regions.centres[0] - where)
            centroid.append(np.stack([u, v], axis=1).mean(axis=0) - where)
            assert np.allclose(regions.centres[0], _rect_centre(np.stack([u, v], axis=1).astype(float)))

    def spread(offsets):
        return max(np.linalg.norm(a - b) for a in offsets for b in offsets)

    assert spread(rect) < 1.0 < 3.0 < spread(centroid), (spread(rect), spread(centroid))
