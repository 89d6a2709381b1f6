"""The model in assets/models: small, loads as a checkpoint, and its keypoints sit on the blocks of a new scene."""

from __future__ import annotations

import numpy as np

from kinet_manip.export import MODELS, SHIPPED, SHIPPED_MODELS
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.metrics import on_object_share
from kinet_manip.planning.scoring import image_tensor


def test_the_shipped_model_is_small_and_puts_its_keypoints_on_the_blocks(three_blocks):
    world, pusher = three_blocks
    assert SHIPPED.stat().st_size <= 5e6
    model = load_trained_model(SHIPPED, kinet_only=True)[0]
    assert model.config.image_size == 64 and model.config.keypoints == 10
    shares = []
    for _ in range(3):  # three scenes it never saw
        world.place_objects()
        world.settle(pusher.home_q, 0.3)
        image = world.render("top")
        xy = model.detect(image_tensor(image, "cpu")).xy[0].detach().numpy()
        assert xy.shape == (10, 2) and np.all(np.abs(xy) <= 1)
        uv = (xy + 1) * 63 / 2
        shares.append(on_object_share(uv, world.segmentation("top", show_robot=False)))
    assert min(shares) >= 0.8, shares


def test_one_small_model_per_kind_of_scene():
    files = sorted(MODELS.glob("*.pt"))
    assert sorted(p.name for p in files) == sorted(SHIPPED_MODELS.values())
    assert all(p.stat().st_size <= 1e6 for p in files) and sum(p.stat().st_size for p in files) <= 8e6
    for path in files:
        model = load_trained_model(path, kinet_only=True)[0]
        assert model.config.image_size == 64 and model.config.keypoints == 10, path.name
