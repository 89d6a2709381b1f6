"""Reach: where the arm can still push an object back from, in the image, and what the keypoint score
charges for a prediction beyond it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kinet_manip.data.coords import pixels_to_normalised
from kinet_manip.data.table import TABLE_TOP_Z, Region
from kinet_manip.errors import ConfigError
from kinet_manip.model.config import KINetConfig
from kinet_manip.model.kinet import KINet
from kinet_manip.planning import scoring
from kinet_manip.planning.reach import Reach
from kinet_manip.planning.scoring import GraphScorer, match

SIZE = 64
SMALL = KINetConfig(keypoints=4, feature_channels=8, map_size=8, node_dim=16, hidden=32)


@pytest.fixture(scope="module")
def scene(three_blocks):
    """The top camera, a goal image and a start image of three blocks."""
    world, pusher = three_blocks
    pusher.reset()
    goal = world.render("top")
    pusher.reset()
    return world.cameras["top"], goal, world.render("top")


def test_the_map_is_zero_inside_the_region_and_grows_with_the_distance_beyond_it(scene):
    camera = scene[0]
    region = Region(x_min=-0.1, x_max=0.0, y_min=-0.05, y_max=0.05)
    reach = Reach(camera, region, SIZE)
    centre = camera.project(np.array([-0.05, 0.0, TABLE_TOP_Z]))
    points = [camera.project(np.array([x, 0.0, TABLE_TOP_Z])) for x in (-0.02, 0.02, 0.06, 0.10)]
    beyond = reach.beyond(torch.tensor(pixels_to_normalised(np.array([centre, *points]), SIZE, SIZE)).float())
    assert beyond[0] == 0 and beyond[1] == 0  # inside
    assert 0 < beyond[2] < beyond[3] < beyond[4]
    per_px = 2.0 / (SIZE - 1)  # normalised units per pixel
    px_per_m = np.linalg.norm(points[3] - points[2]) / 0.1
    np.testing.assert_allclose(float(beyond[4] - beyond[3]), 0.1 * px_per_m * per_px, rtol=0.1)


def test_a_region_the_camera_does_not_see_is_refused(scene):
    with pytest.raises(ConfigError, match="nowhere"):
        Reach(scene[0], Region(x_min=5.0, x_max=6.0, y_min=5.0, y_max=6.0), SIZE)


def test_the_keypoint_score_charges_only_predictions_further_beyond_the_region_than_their_goal(scene):
    """With a Reach the score is the plain keypoint score minus REACH_WEIGHT times how much further
    beyond the region each predicted keypoint lies than its goal keypoint (mean over keypoints)."""
    torch.manual_seed(0)
    model = KINet(SMALL).eval()
    camera, goal, image = scene
    region = Region(x_min=-0.06, x_max=-0.04, y_min=-0.01, y_max=0.01)  # small: most keypoints lie beyond it
    reach = Reach(camera, region, SIZE)
    plain, charged = GraphScorer(model, goal, "keypoints"), GraphScorer(model, goal, "keypoints", reach=reach)
    here = plain.encode(image)
    pushes = np.random.default_rng(0).uniform(0, 63, (32, 4))
    columns = match(here, plain.goal)
    with torch.no_grad():
        xy = model.predict(here, torch.from_numpy(pixels_to_normalised(pushes, SIZE, SIZE)).float()).xy_next
    extra = (reach.beyond(xy) - reach.beyond(plain.goal.xy[:, columns])).clamp(min=0).mean(dim=-1).numpy()
    expected = plain.score(here, pushes) - scoring.REACH_WEIGHT * extra
    np.testing.assert_allclose(charged.score(here, pushes), expected, rtol=1e-5, atol=1e-6)
    assert np.ptp(extra) > 0  # the charge tells pushes apart
