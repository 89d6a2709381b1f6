"""What the planner reads off an image against the bare table: occupied pixels, keypoints on objects,
free starts; and the keypoint score's pairs, which leave out keypoints on bare table."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kinet_manip.export import SHIPPED
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.model.graph import Graph
from kinet_manip.planning.free_space import MARGIN_M, FreeSpace
from kinet_manip.planning.scoring import GraphScorer, match, pairs
from kinet_manip.sim.config import WorldConfig


@pytest.fixture(scope="module")
def scene():
    """A three-block scene: its image, the bare table's, the segmentation (evaluation only) and a FreeSpace."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    with PushWorld(WorldConfig(objects=3, cameras=("top",)), seed=3) as world:
        pusher = Pusher(world)
        pusher.reset()
        image, segmentation = world.render("top"), world.segmentation("top", show_robot=False)
        free = FreeSpace(world.table_image("top"), world.cameras["top"], pusher.footprint())
        return image, segmentation, free


def test_occupied_pixels_are_the_objects(scene):
    image, segmentation, free = scene
    occupied = free.occupied(image)
    objects = segmentation > 0
    assert occupied[objects].mean() > 0.99  # every object pixel
    assert occupied[~objects].mean() < 0.02  # and next to no table pixel (edges, shadow)
    assert not free.occupied(free.table.astype(np.uint8)).any()


def test_points_on_objects_are_those_on_or_next_to_an_occupied_pixel(scene):
    from scipy import ndimage

    image, _, free = scene
    distance = ndimage.distance_transform_edt(~free.occupied(image))
    points = {}
    for name, where in (("on", distance == 0), ("beside", distance == 1), ("off", distance > 3)):
        v, u = np.nonzero(where)
        points[name] = np.stack([u, v], axis=1)[:: max(1, len(u) // 50)].astype(float)
    assert free.on_objects(image, points["on"]).all()
    assert free.on_objects(image, points["beside"]).all()  # keypoints sit on edges
    assert not free.on_objects(image, points["off"]).any()
    assert not free.on_objects(free.table.astype(np.uint8), points["on"]).any()  # nothing on a bare table


def _graph(xy: np.ndarray, visual: np.ndarray) -> Graph:
    xy_t, visual_t = torch.tensor(xy, dtype=torch.float32)[None], torch.tensor(visual, dtype=torch.float32)[None]
    k = xy_t.shape[1]
    return Graph(xy_t, visual_t, torch.zeros(1, k, 4), torch.zeros(1, k, k, 3))


def test_pairs_leave_out_keypoints_on_bare_table():
    features = np.eye(4)
    current = _graph(np.array([[0.0, 0.0], [0.5, 0.5], [-0.5, 0.2], [0.9, -0.9]]), features)
    goal = _graph(np.array([[0.1, 0.0], [0.4, 0.5], [-0.5, 0.3], [-0.9, 0.9]]), features[[1, 0, 2, 3]])
    # all present: the assignment of `match` (appearance first: goal 1 looks like current 0)
    rows, columns = pairs(current, goal, np.ones(4, bool), np.ones(4, bool))
    assert rows.tolist() == [0, 1, 2, 3] and columns.tolist() == match(current, goal).tolist() == [1, 0, 2, 3]
    # current keypoint 3 and goal keypoint 2 on bare table: neither is paired
    rows, columns = pairs(current, goal, np.array([1, 1, 1, 0], bool), np.array([1, 1, 0, 1], bool))
    assert 3 not in rows and 2 not in columns and len(rows) == 3
    assert dict(zip(rows.tolist(), columns.tolist()))[0] == 1
    # none present on one side: every keypoint pairs, as without a FreeSpace
    rows, columns = pairs(current, goal, np.zeros(4, bool), np.ones(4, bool))
    assert rows.tolist() == [0, 1, 2, 3] and columns.tolist() == [1, 0, 2, 3]


def test_a_keypoint_takes_the_colour_of_the_object_it_sits_on_not_of_the_table_beside_it(scene):
    from scipy import ndimage

    image, segmentation, free = scene
    edges = segmentation > 0
    edges &= ~ndimage.binary_erosion(edges)  # object pixels with table next to them
    for label in np.unique(segmentation[segmentation > 0]):
        v, u = np.nonzero(edges & (segmentation == label))
        colours = free.colours(image, np.stack([u, v], axis=1)[::5].astype(float))
        inside = image[ndimage.binary_erosion(segmentation == label, iterations=2)].mean(axis=0) / 255.0
        assert np.abs(colours - inside).max(axis=1).mean() < 0.06, label  # the block's, not the table's
    assert not free.colours(image, np.array([[-20.0, -20.0]])).any()  # nothing occupied near it: zero


def test_the_colour_term_pairs_look_alike_keypoints_by_the_colour_they_sit_on():
    same = np.ones((2, 4))  # features that tell nothing apart
    current = _graph(np.array([[0.0, 0.0], [0.3, 0.0]]), same)
    goal = _graph(np.array([[0.0, 0.0], [0.3, 0.0]]), same)
    red, blue = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    both = np.ones(2, bool)
    assert pairs(current, goal, both, both)[1].tolist() == [0, 1]  # position breaks the tie
    # the goal's red keypoint is where the blue one is now: colour overrules position
    rows, columns = pairs(current, goal, both, both, (np.stack([red, blue]), np.stack([blue, red])))
    assert dict(zip(rows.tolist(), columns.tolist())) == {0: 1, 1: 0}


def test_the_score_counts_only_keypoints_on_objects(scene):
    image, _, free = scene
    model = load_trained_model(SHIPPED, kinet_only=True)[0]
    scorer = GraphScorer(model, image, "keypoints", free)
    graph = scorer.encode(image)
    present = scorer.present(graph)
    assert present.dtype == bool and present.shape == (model.config.keypoints,)
    assert np.array_equal(present, free.on_objects(image, scorer.keypoints_px(graph)))
    assert np.array_equal(scorer.goal_present, present)  # the goal is this image
    assert np.array_equal(scorer.colours(graph), free.colours(image, scorer.keypoints_px(graph)))
    assert np.array_equal(scorer.goal_colours, scorer.colours(graph))
    assert scorer.goal_distance(graph) < 1e-6
    # a graph it did not encode last counts every keypoint
    assert scorer.present(scorer.goal).all()
    assert scorer.colours(scorer.goal) is None


def _free_push_near_an_object(image, free, rng):
    """A push whose start is free but within a few pixels of an occupied pixel (where a touch happens)."""
    from scipy import ndimage

    distance = ndimage.distance_transform_edt(~free.occupied(image))
    for _ in range(2000):
        u, v = rng.uniform(8, 56, size=2)
        push = np.array([u, v, u + 6.0, v])
        if 2 <= distance[int(round(v)), int(round(u))] <= 5 and free.check(image)(push[None])[0]:
            return push
    raise AssertionError("no free start next to an object in this scene")


def test_a_touched_start_is_refused_until_the_image_around_it_changes(scene):
    image, _, template = scene
    free = FreeSpace(template.table.astype(np.uint8), template.camera, template.half - MARGIN_M)  # a fresh memory
    push = _free_push_near_an_object(image, free, np.random.default_rng(0))
    far = push + np.array([0.0, 30.0, 0.0, 30.0]) if push[1] < 32 else push - np.array([0.0, 30.0, 0.0, 30.0])
    nudged = push + np.array([0.5, 0.5, 0.5, 0.5])  # the same spot, half a pixel off
    before = free.check(image)(np.stack([push, nudged, far]))
    assert before[:2].all()
    free.remember_touch(image, push)
    check = free.check(image)
    assert not check(push[None])[0] and not check(nudged[None])[0]
    assert check(far[None])[0] == before[2]  # elsewhere as before
    assert len(free.touched(free.occupied(image))) == 1
    # something moved next to the spot: the memory goes, and the start is judged by the image alone
    moved = image.copy()
    u, v = np.rint(push[:2]).astype(int)
    moved[max(v - 4, 0) : v - 2, max(u - 1, 0) : u + 2] = 255 - moved[max(v - 4, 0) : v - 2, max(u - 1, 0) : u + 2]
    assert len(free.touched(free.occupied(moved))) == 0
    assert len(free._touched) == 0  # forgotten for good


def test_a_start_beyond_the_image_reads_its_footprint_at_the_border(scene):
    """Behind an object cut off by the image's edge the start lies beyond the view: the border shows the
    object, which is taken to go on beyond it, so that start is not free; beside it, where the border
    shows bare table, a start as far beyond the view is free."""
    _, _, template = scene
    free = FreeSpace(template.table.astype(np.uint8), template.camera, template.half - MARGIN_M)
    image = template.table.astype(np.uint8).copy()
    image[24:40, 58:] = [200, 30, 30]  # an object cut off by the image's right edge
    camera = template.camera
    reach = int(np.ceil(np.ptp(camera.project(np.array([[0, 0, 0.8], [0, template.half[1], 0.8]]))[:, 0])))
    beyond = 64 + reach + 1  # the whole footprint lies beyond the right edge
    pushes = np.array([[beyond, 32.0, 50.0, 32.0], [beyond, 4.0, 50.0, 4.0], [60.0, 32.0, 50.0, 32.0]])
    assert not camera.on_image(pushes[:2, :2]).any()  # both starts lie beyond the view
    assert free.check(image)(pushes).tolist() == [False, True, False]
    assert free.check(free.table.astype(np.uint8))(pushes).all()  # a bare table: all free
