"""YCB episodes: the default objects rest below the palm, in poses a push does not tip (measured in
docs/notes/ycb-rest-poses.md), so they neither topple nor turn the push sampler's draws into
rejections; the default draw narrows with the scene so that its objects fit the push region."""

from __future__ import annotations

import numpy as np
import pytest

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import NullSink, record_episode
from kinet_manip.sim import ycb
from kinet_manip.sim.config import WorldConfig

MAX_REJECTED_SHARE = 0.10
TILTED_DEG = 20.0
SMALL = {"007_tuna_fish_can", "008_pudding_box", "009_gelatin_box", "010_potted_meat_can"}
LOW = SMALL | {
    "004_sugar_box",
    "006_mustard_bottle",
    "035_power_drill",
}  # every shared object that rests below the palm


def _tilt_deg(wxyz: np.ndarray) -> np.ndarray:
    x, y = wxyz[..., 1], wxyz[..., 2]
    return np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))


def _specs(root) -> dict:
    return {o: ycb.load_object(root, o, o) for o in ycb.list_objects(root)}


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
    specs = _specs(ycb_root)
    pool = ycb.default_pool(specs, 1)
    assert set(pool) == LOW and len(pool) >= 5
    assert max(specs[o].height for o in pool) <= ycb.DEFAULT_MAX_HEIGHT < palm_above_table


def test_the_default_pool_narrows_with_the_scene_so_that_its_objects_fit(ycb_root):
    specs = _specs(ycb_root)
    pools = [set(ycb.default_pool(specs, n)) for n in range(1, 6)]
    assert pools[0] == LOW
    assert pools[1] == LOW - {"035_power_drill"}
    assert pools[2] == SMALL | {"004_sugar_box"}
    assert pools[3] == SMALL
    assert pools[4] == SMALL | {"004_sugar_box"}
    drawn = {s.label for seed in range(40) for s in ycb.sample_objects(np.random.default_rng(seed), ycb_root, 1)}
    assert drawn == LOW


@pytest.mark.slow
def test_five_ycb_objects_of_the_default_draw_are_placed_and_pushed_without_tipping(ycb_root):
    """Scenes of five: their corners kept inside the push region, every draw of several seeds is placed;
    a short episode of random pushes tips none of them."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    for seed in range(3):
        with PushWorld(
            WorldConfig(arena="ycb", objects=5, cameras=("top",), image_size=32, ycb_root=ycb_root), seed=seed
        ) as world:
            Pusher(world).reset()
            assert len(world.object_poses()) == 5
    config = CollectConfig(
        WorldConfig(arena="ycb", ycb_root=ycb_root, image_size=32, cameras=("top",)), objects=(5, 5), pushes=5, seed=3
    )
    sink = _Recorder()
    record_episode(config, 0, lambda meta: sink)
    executed = [p for p in sink.pushes if p["executed"]]
    assert len(executed) == 5 and len(sink.pushes) - len(executed) <= 2
    tilt = _tilt_deg(np.stack(sink.boundaries)[..., 3:])
    assert tilt.max() < TILTED_DEG, tilt.max()


def test_rest_poses(ycb_root):
    """Boxes on their largest face, the drill and the mustard bottle on the side their convex hull
    rests on lowest, cylinders standing; every pose centred over the body origin, its bottom on it."""

    def extents(spec):
        return sorted(np.round(np.subtract(spec.bbox_max, spec.bbox_min), 3))

    spam = ycb.load_object(ycb_root, "010_potted_meat_can", "object_0")  # 9.6 x 5.2 x 8.2 cm standing
    assert spam.mesh.quat is not None
    assert spam.height == pytest.approx(0.052)
    assert spam.mesh.collision_pos == pytest.approx((0.0, 0.0, 0.026))
    cracker = ycb.load_object(ycb_root, "003_cracker_box", "object_0")
    assert (
        cracker.height == pytest.approx(0.066) and cracker.height > ycb.DEFAULT_MAX_HEIGHT
    )  # flat, yet above the palm
    drill = ycb.load_object(ycb_root, "035_power_drill", "object_0")
    assert drill.mesh.collision == "hull" and drill.height == pytest.approx(0.057, abs=0.001)
    assert extents(drill) == pytest.approx([0.057, 0.184, 0.187], abs=0.002)
    mustard = ycb.load_object(ycb_root, "006_mustard_bottle", "object_0")  # lying on its front, as its hull rests
    assert mustard.height == pytest.approx(0.058, abs=0.001) and mustard.mesh.quat is not None
    assert extents(mustard) == pytest.approx([0.058, 0.096, 0.191], abs=0.002)
    assert ycb.load_object(ycb_root, "006_mustard_bottle", "object_0", rest="-z").height == pytest.approx(
        0.191, abs=0.002
    )
    can = ycb.load_object(ycb_root, "005_tomato_soup_can", "object_0")  # a cylinder stands: lying, it rolls
    assert can.mesh.quat is None and can.height == pytest.approx(0.10)
    assert ycb.load_object(ycb_root, "005_tomato_soup_can", "object_0", rest="lowest").height == pytest.approx(0.066)
    for spec in (spam, cracker, drill, mustard, can):
        assert spec.bbox_min[2] == pytest.approx(0.0) and np.allclose(np.add(spec.bbox_min[:2], spec.bbox_max[:2]), 0.0)
    with pytest.raises(ycb.YCBError, match="'sideways'.*-z, .*lowest"):
        ycb.load_object(ycb_root, "003_cracker_box", "object_0", rest="sideways")


@pytest.mark.slow
@pytest.mark.parametrize(
    "objects",
    [
        ("035_power_drill",),  # the widest set of each scene size the default draw allows
        ("006_mustard_bottle", "004_sugar_box"),
        ("004_sugar_box", "008_pudding_box", "010_potted_meat_can"),
        tuple(sorted(SMALL)),
    ],
)
def test_the_widest_default_sets_are_placed(ycb_root, objects):
    from kinet_manip.sim.world import PushWorld

    config = WorldConfig(arena="ycb", objects=len(objects), ycb_root=ycb_root, ycb_objects=objects, image_size=32)
    for seed in range(4):
        with PushWorld(config, seed=seed) as world:
            for _ in range(3):
                world.place_objects()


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
@pytest.mark.parametrize(
    "objects, pool, index",
    [
        # Episode 4 of seed 1 used to draw the soup and chef cans: a third of its draws were refused
        # (the palm landing on the cans) and the cans toppled.
        (3, None, 4),
        (1, ("035_power_drill",), 0),
        (2, ("006_mustard_bottle", "004_sugar_box"), 0),
    ],
)
def test_a_short_ycb_episode_reaches_its_pushes_with_few_rejections_and_nothing_tipped(ycb_root, objects, pool, index):
    world = WorldConfig(arena="ycb", ycb_root=ycb_root, ycb_objects=pool, image_size=32, cameras=("top",))
    config = CollectConfig(world, objects=(objects, objects), pushes=8, seed=1)
    sink = _Recorder()
    stats = record_episode(config, index, lambda metadata: sink)
    assert stats.executed == config.pushes
    rejected = [p["reason"] for p in sink.pushes if not p["executed"]]
    assert len(rejected) <= MAX_REJECTED_SHARE * len(sink.pushes), rejected
    poses = np.stack(sink.boundaries)  # (pushes + 1, N, 7), MuJoCo's wxyz
    assert len(poses) == config.pushes + 1
    assert np.all(_tilt_deg(poses[..., 3:]) <= TILTED_DEG), np.round(_tilt_deg(poses[..., 3:]), 1)
    moved = np.linalg.norm(poses[-1, :, :2] - poses[0, :, :2], axis=1)
    assert np.all(moved > 0.01), moved  # the pushes reach the objects


def test_a_relative_ycb_root_is_read_from_the_working_directory(ycb_root, tmp_path, monkeypatch):
    """MuJoCo reads mesh paths against the model's folder, so the root must reach it absolute."""
    monkeypatch.chdir(ycb_root.parent)
    resolved = ycb.resolve_root(ycb_root.name)
    assert resolved.is_absolute() and resolved == ycb_root.resolve()
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ycb.YCBError, match=repr(ycb_root.name)):
        ycb.resolve_root(ycb_root.name)
