"""YCB episodes: the default objects are pushed by the fingers alone, so they neither topple nor
turn the push sampler's draws into rejections."""

from __future__ import annotations

import numpy as np
import pytest

from kinet_manip.collection.episode import NullSink, record_episode
from kinet_manip.collection.config import CollectConfig
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim import ycb

MAX_REJECTED_SHARE = 0.10
TILTED_DEG = 20.0


def _tilt_deg(wxyz: np.ndarray) -> np.ndarray:
    x, y = wxyz[..., 1], wxyz[..., 2]
    return np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))


def test_default_ycb_objects_rest_below_the_palm(one_block, ycb_root):
    """While pushing, the lowest point of the gripper above the fingers (palm and wrist) stays above
    every object the default draw can pick, as that object rests."""
    world, pusher = one_block
    world.set_arm(pusher.home_q)  # the gripper points down at home as during a push
    site = world.data.site_xpos[world.ee_site]
    lowest = np.inf
    for g in world.robot_geoms:  # the colliding geoms of the hand and wrist, above the fingers
        name = world.model.geom(g).name
        if not (world.model.geom_contype[g] or world.model.geom_conaffinity[g]) or "finger" in name:
            continue
        aabb = world.model.geom_aabb[g]
        rot = world.data.geom_xmat[g].reshape(3, 3)
        half = np.abs(rot) @ aabb[3:]
        centre = world.data.geom_xpos[g] + rot @ aabb[:3]
        if np.linalg.norm(centre[:2] - site[:2]) < 0.15:
            lowest = min(lowest, centre[2] - half[2] - site[2])
    assert 0.02 < lowest < 0.1, lowest  # the palm: 4 cm above the grip site on the Sawyer, 2.6 cm on the Panda
    palm_above_table = pusher.push_height + lowest
    assert palm_above_table > ycb.DEFAULT_MAX_HEIGHT
    pool = ycb.sample_objects(np.random.default_rng(0), ycb_root, 4)
    assert {s.label for s in pool} == {"007_tuna_fish_can", "008_pudding_box", "009_gelatin_box", "010_potted_meat_can"}
    assert all(s.height <= ycb.DEFAULT_MAX_HEIGHT for s in pool)


def test_a_box_rests_on_its_largest_face(ycb_root):
    spam = ycb.load_object(ycb_root, "010_potted_meat_can", "object_0")  # 9.6 x 5.2 x 8.2 cm standing
    assert spam.mesh.quat is not None
    assert spam.height == pytest.approx(0.052)
    assert spam.bbox_min[2] == pytest.approx(0.0) and np.allclose(np.add(spam.bbox_min[:2], spam.bbox_max[:2]), 0.0)
    assert spam.mesh.collision_pos == pytest.approx((0.0, 0.0, 0.026))
    can = ycb.load_object(ycb_root, "005_tomato_soup_can", "object_0")  # a cylinder stands: lying, it rolls
    assert can.mesh.quat is None and can.height == pytest.approx(0.10)


class _Recorder(NullSink):
    """Keeps the /push records and the object poses at every image boundary."""

    def __init__(self) -> None:
        self.pushes: list[dict] = []
        self.boundaries: list[np.ndarray] = []
        self._last = None

    def push(self, t_ns, record) -> None:
        self.pushes.append(record)

    def objects(self, t_ns, poses) -> None:
        self._last = np.array(poses)

    def image(self, t_ns, camera, rgb, segmentation) -> None:
        self.boundaries.append(self._last)


@pytest.mark.slow
def test_a_short_ycb_episode_reaches_its_pushes_with_few_rejections_and_nothing_tipped(ycb_root):
    # Episode 4 of seed 1 used to draw the soup and chef cans: a third of its draws were refused
    # (the palm landing on the cans) and the cans toppled.
    config = CollectConfig(WorldConfig(arena="ycb", ycb_root=ycb_root, image_size=32, cameras=("top",)), objects=(3, 3), pushes=6, seed=1)
    sink = _Recorder()
    stats = record_episode(config, 4, lambda metadata: sink)
    assert stats.executed == config.pushes
    rejected = [p["reason"] for p in sink.pushes if not p["executed"]]
    assert len(rejected) <= MAX_REJECTED_SHARE * len(sink.pushes), rejected
    poses = np.stack(sink.boundaries)  # (pushes + 1, N, 7), MuJoCo's wxyz
    assert len(poses) == config.pushes + 1
    assert np.all(_tilt_deg(poses[..., 3:]) <= TILTED_DEG), np.round(_tilt_deg(poses[..., 3:]), 1)


def test_a_relative_ycb_root_is_read_from_the_working_directory(ycb_root, tmp_path, monkeypatch):
    """MuJoCo reads mesh paths against the model's folder, so the root must reach it absolute."""
    monkeypatch.chdir(ycb_root.parent)
    resolved = ycb.resolve_root(ycb_root.name)
    assert resolved.is_absolute() and resolved == ycb_root.resolve()
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ycb.YCBError, match=repr(ycb_root.name)):
        ycb.resolve_root(ycb_root.name)
