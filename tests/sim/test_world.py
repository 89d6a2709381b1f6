"""The push world: arenas, cameras, learning images, determinism and bad input."""

from __future__ import annotations

import tempfile
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import ARM_PARAMS, ARMS
from robosuite.utils import camera_utils  # after sim.world, which imports robosuite quietly

from kinet_manip.control.pusher import Pusher
from kinet_manip.data.schema import ROBOT_LABEL
from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.errors import (
    ArenaError,
    CameraError,
    ConfigError,
    KinetError,
    YCBError,
)
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.render import SCENERY_GROUP, VISUAL_GROUP
from kinet_manip.sim.workspace import PUSH_REGION
from kinet_manip.sim.world import PushWorld


def _run_one_second(config: WorldConfig, seed: int = 0) -> dict:
    with PushWorld(config, seed=seed) as world:
        pusher = Pusher(world)
        pusher.reset()
        world.settle(pusher.home_q, 1.0)
        poses = world.object_poses()
        assert np.all(np.isfinite(poses))
        # objects rest on the table, inside the push region
        assert np.all(np.abs(poses[:, 2] - TABLE_TOP_Z) < 0.25)
        assert all(PUSH_REGION.contains(p[:2]) for p in poses)
        return world.warnings()


# Every block arena with the default arm; every other arm with both geometries and both backgrounds.
BLOCK_ARENAS = [(n, g, b, ARMS[0]) for n in (1, 5) for g in ("train", "ood") for b in ("fixed", "random")] + [
    case for arm in ARMS[1:] for case in ((1, "train", "fixed", arm), (5, "ood", "random", arm))
]


@pytest.mark.slow
@pytest.mark.parametrize("objects, geometry, background, robot", BLOCK_ARENAS)
def test_block_arenas_step_one_second_without_warnings(objects, geometry, background, robot):
    assert (
        _run_one_second(
            WorldConfig(objects=objects, geometry=geometry, background=background, robot=robot), seed=objects
        )
        == {}
    )


@pytest.mark.slow
@pytest.mark.parametrize("objects", [1, 4])  # four: all of the default draw of four in ../shared/ycb
@pytest.mark.parametrize("robot", ARMS)
def test_ycb_arena_steps_one_second_without_warnings(ycb_root, objects, robot):
    assert _run_one_second(WorldConfig(arena="ycb", objects=objects, ycb_root=ycb_root, robot=robot), seed=3) == {}


@pytest.mark.slow
def test_ycb_contact_uses_the_manifest_primitive_else_a_hull(ycb_root, tmp_path):
    from kinet_manip.sim import ycb

    box = ycb.load_object(ycb_root, "003_cracker_box", "object_0")
    assert box.mesh.collision == "box" and box.mass == pytest.approx(0.453)
    assert box.height == pytest.approx(0.066)  # a box rests on its largest face: 21 x 16 cm
    # An official-download layout without manifest.json: the convex hull of the mesh, on the face it rests on lowest.
    (tmp_path / "003_cracker_box").symlink_to(ycb_root / "003_cracker_box")
    hull = ycb.load_object(tmp_path, "003_cracker_box", "object_0")
    assert hull.mesh.collision == "hull" and hull.mass > 0
    extents = lambda spec: sorted(np.subtract(spec.bbox_max, spec.bbox_min))  # noqa: E731
    assert extents(hull) == pytest.approx(extents(box), abs=0.02)
    assert hull.height == pytest.approx(box.height, abs=0.01)
    assert ycb.load_object(tmp_path, "003_cracker_box", "object_0", rest="-z").height == pytest.approx(
        0.21, abs=0.02
    )  # as the mesh stands
    with PushWorld(
        WorldConfig(arena="ycb", objects=1, ycb_root=tmp_path, ycb_objects=("003_cracker_box",)), seed=0
    ) as world:
        geoms = [g for g in range(world.model.ngeom) if world.object_of_geom[g] == 0 and world.model.geom_contype[g]]
        assert [world.model.geom_type[g] for g in geoms] == [mujoco.mjtGeom.mjGEOM_MESH]


def test_images_for_learning_contain_no_robot_pixels(three_blocks):
    world, pusher = three_blocks
    for _ in range(2):
        for camera in world.cameras:
            seg = world.segmentation(camera, show_robot=True)
            assert np.count_nonzero(seg == ROBOT_LABEL) == 0, camera
            assert set(np.unique(seg)) <= {0, 1, 2, 3}
            # hiding the arm is only a speed-up: the picture is the same with it drawn
            assert np.array_equal(world.render(camera), world.render_with_robot(camera))
        from kinet_manip.control.policy import RandomPushPolicy

        pusher.push(RandomPushPolicy().sample(np.random.default_rng(1), world.objects, world.object_poses()))


def test_colour_images_draw_no_sites(three_blocks):
    """robosuite's site markers are in no image (the arm's grip-site cylinder showed in the angled
    camera while the arm itself was hidden): the pictures do not change when every site is made invisible."""
    world, _ = three_blocks
    before = {camera: (world.render(camera), world.render_with_robot(camera)) for camera in world.cameras}
    alpha = world.model.site_rgba[:, 3].copy()
    world.model.site_rgba[:, 3] = 0.0
    try:
        for camera in world.cameras:
            assert np.array_equal(world.render(camera), before[camera][0]), camera
            assert np.array_equal(world.render_with_robot(camera), before[camera][1]), camera
    finally:
        world.model.site_rgba[:, 3] = alpha


@pytest.mark.parametrize("arena", ["blocks", "ycb"])
def test_segmentations_drawn_without_the_scenery_label_every_pixel_as_with_it(arena, ycb_root):
    """The floor, walls and table legs hide no object and no part of the arm from either camera, at
    rest, after pushes and with the arm reaching over the table."""
    from kinet_manip.control.policy import RandomPushPolicy
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.errors import PushRejected

    config = WorldConfig(objects=4, arena=arena, ycb_root=str(ycb_root) if arena == "ycb" else None, image_size=64)
    with PushWorld(config, seed=3) as world:
        pusher = Pusher(world)
        pusher.reset()
        assert len(world.scenery_geoms) >= 3

        def check() -> None:
            for camera in world.cameras:
                for show_robot in (False, True):
                    without = world.segmentation(camera, show_robot=show_robot)
                    world.model.geom_group[world.scenery_geoms] = VISUAL_GROUP
                    try:
                        assert np.array_equal(without, world.segmentation(camera, show_robot=show_robot)), (
                            camera,
                            show_robot,
                        )
                    finally:
                        world.model.geom_group[world.scenery_geoms] = SCENERY_GROUP

        rng = np.random.default_rng(0)
        for _ in range(3):
            check()
            try:
                pusher.push(RandomPushPolicy().sample(rng, world.objects, world.object_poses()))
            except PushRejected:
                pass
        world.set_arm(world.init_qpos)
        check()


def test_the_segmentation_sees_the_arm_when_it_is_in_view(three_blocks):
    world, pusher = three_blocks
    q = world.init_qpos  # robosuite's default pose reaches over the table
    world.set_arm(q)
    try:
        assert np.count_nonzero(world.segmentation("top") == ROBOT_LABEL) > 50
        assert np.count_nonzero(world.segmentation("top", show_robot=False) == ROBOT_LABEL) == 0
    finally:
        world.set_arm(pusher.home_q)


def test_both_cameras_see_the_whole_push_region(three_blocks):
    world, _ = three_blocks
    corners = np.c_[PUSH_REGION.corners(), np.full(4, TABLE_TOP_Z)]
    for name, cam in world.cameras.items():
        uv = cam.project(corners)
        assert cam.in_image(uv), (name, uv)


def test_pixel_table_pixel_round_trip_within_one_pixel(three_blocks):
    world, _ = three_blocks
    rng = np.random.default_rng(0)
    for cam in world.cameras.values():
        xy = rng.uniform([PUSH_REGION.x_min, PUSH_REGION.y_min], [PUSH_REGION.x_max, PUSH_REGION.y_max], size=(200, 2))
        world_pts = np.c_[xy, np.full(len(xy), TABLE_TOP_Z)]
        uv = cam.project(world_pts)
        back = cam.pixel_to_table(uv)
        assert np.max(np.linalg.norm(cam.project(back) - uv, axis=1)) < 1.0
        assert np.max(np.linalg.norm(back - world_pts, axis=1)) < 1e-6
        # the float projection agrees with robosuite's integer (row, col) projection of the same K and pose
        world_to_pixel = np.eye(4)
        world_to_pixel[:3, :3] = cam.K
        rows_cols = camera_utils.project_points_from_world_to_camera(
            world_pts, world_to_pixel @ np.linalg.inv(cam.cam_to_world), cam.height, cam.width
        )
        assert np.max(np.abs(rows_cols[:, ::-1] - uv)) <= 0.5 + 1e-9
        pixels = rng.uniform(4, cam.width - 4, size=(100, 2))
        assert np.max(np.linalg.norm(cam.project(cam.pixel_to_table(pixels)) - pixels, axis=1)) < 1.0


def test_object_centres_project_onto_their_masks(three_blocks):
    world, _ = three_blocks
    for cam_name, cam in world.cameras.items():
        seg = world.segmentation(cam_name)
        for i, pose in enumerate(world.object_poses()):
            top = pose[:3] + [0, 0, world.objects[i].bbox_max[2]]
            u, v = np.round(cam.project(top)).astype(int)
            assert seg[v, u] == i + 1, (cam_name, i)


@pytest.mark.slow
def test_same_seed_same_world(ycb_root):
    def snapshot(config, seed):
        with PushWorld(config, seed=seed) as world:
            pusher = Pusher(world)
            poses = pusher.reset()
            return (
                [o.describe() for o in world.objects],
                world.table_texture,
                poses,
                [world.render(c) for c in world.cameras],
            )

    config = WorldConfig(objects=4, geometry="ood", background="random")
    a, b, c = snapshot(config, 7), snapshot(config, 7), snapshot(config, 8)
    assert a[0] == b[0] and a[1] == b[1]
    assert np.array_equal(a[2], b[2]) and all(np.array_equal(x, y) for x, y in zip(a[3], b[3]))
    assert a[0] != c[0] and not np.array_equal(a[2], c[2])
    ycb = WorldConfig(arena="ycb", objects=2, ycb_root=ycb_root)
    assert snapshot(ycb, 1)[0] == snapshot(ycb, 1)[0]


@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        ({"objects": 0}, ArenaError, ["objects", "0", "1 to 5"]),
        ({"objects": 6}, ArenaError, ["objects", "6", "1 to 5"]),
        ({"arena": "kitchen"}, ArenaError, ["arena", "kitchen", "blocks", "ycb"]),
        ({"geometry": "huge"}, ArenaError, ["geometry", "huge", "train", "ood"]),
        ({"background": "sky"}, ArenaError, ["background", "sky", "fixed", "random"]),
        ({"cameras": ("side",)}, CameraError, ["cameras", "side", "top", "angled"]),
        ({"image_size": 0}, ConfigError, ["image_size", "0"]),
    ],
)
def test_bad_config_raises_a_clear_error(kwargs, error, words):
    with pytest.raises(error) as info:
        WorldConfig(**kwargs)
    assert isinstance(info.value, KinetError)
    assert all(w in str(info.value) for w in words), str(info.value)


def _world_dirs() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob("kinet_world_*")}


def test_bad_ycb_roots_raise_and_build_nothing(tmp_path, monkeypatch):
    monkeypatch.delenv("KINET_YCB_ROOT", raising=False)
    before = _world_dirs()
    missing = tmp_path / "nowhere"
    for root, words in (
        (missing, ["nowhere", "does not exist"]),
        (tmp_path, ["holds no objects"]),
        (None, ["KINET_YCB_ROOT"]),
    ):
        with pytest.raises(YCBError) as info:
            PushWorld(WorldConfig(arena="ycb", objects=2, ycb_root=root), seed=0)
        assert all(w in str(info.value) for w in words), str(info.value)
    assert _world_dirs() == before and not missing.exists()


def test_too_many_ycb_objects_for_the_pool(ycb_root):
    with pytest.raises(YCBError, match="pool holds 1"):
        PushWorld(WorldConfig(arena="ycb", objects=2, ycb_root=ycb_root, ycb_objects=("003_cracker_box",)), seed=0)
    four = ("007_tuna_fish_can", "008_pudding_box", "009_gelatin_box", "010_potted_meat_can")
    with pytest.raises(YCBError, match="pool holds 4"):
        PushWorld(WorldConfig(arena="ycb", objects=5, ycb_root=ycb_root, ycb_objects=four), seed=0)


@pytest.mark.slow
def test_a_random_table_keeps_the_scene_of_the_fixed_one():
    """The texture has its own random stream, so a background test faces the same objects and poses."""
    from kinet_manip.sim.world import PushWorld

    scenes = {}
    for background in ("fixed", "random"):
        with PushWorld(WorldConfig(objects=3, background=background), seed=7) as world:
            scenes[background] = (world.object_poses(), [o.rgba for o in world.objects], world.table_texture)
    assert np.allclose(scenes["fixed"][0], scenes["random"][0]) and scenes["fixed"][1] == scenes["random"][1]
    assert scenes["fixed"][2] is None and scenes["random"][2] is not None


def test_worlds_share_a_render_context_only_when_their_assets_are_the_same():
    """Block scenes on one table upload the same meshes and textures, so a world reuses a render
    context; a random table's texture is its own, and so is its context, and its images."""
    from kinet_manip.sim.render import render_assets, same_assets

    config = WorldConfig(objects=3, cameras=("top",), image_size=64)
    with (
        PushWorld(config, seed=1) as a,
        PushWorld(config, seed=2) as b,
        PushWorld(WorldConfig(objects=3, cameras=("top",), image_size=64, background="random"), seed=1) as textured,
    ):
        assert same_assets(render_assets(a.model), render_assets(b.model))
        assert not same_assets(render_assets(a.model), render_assets(textured.model))
        assert a._renderer._context is b._renderer._context
        assert textured._renderer._context is not a._renderer._context
        table = a.segmentation("top", show_robot=False) == 0
        assert np.abs(a.render("top")[table].astype(int) - textured.render("top")[table].astype(int)).mean() > 10


def test_idle_render_contexts_beyond_the_spare_are_freed_while_another_is_in_use():
    from kinet_manip.sim import render

    textured = [WorldConfig(objects=3, cameras=("top",), image_size=64, background="random")] * 4
    with PushWorld(WorldConfig(objects=3, cameras=("top",), image_size=64), seed=1) as held:
        textures = set()
        for seed, config in enumerate(textured):
            with PushWorld(config, seed=seed) as world:
                textures.add(world.table_texture)
                world.render("top")
            assert [c.users for c in render._SHARED.contexts].count(0) <= render.SPARE_CONTEXTS
        assert len(textures) > 1  # so that an idle context behind the held one was freed
        assert held._renderer._context in [c.context for c in render._SHARED.contexts]
        held.render("top")


@pytest.mark.parametrize("robot", ARM_PARAMS)
def test_scenes_leave_out_what_nothing_draws_and_keep_the_arm_s_inertia(robot):
    """No visual mesh of the arm, no mesh, material or texture that no geom uses; the arm's bodies
    weigh exactly what robosuite's full model of them weighs."""
    import xml.etree.ElementTree as ET

    from robosuite.models.world import MujocoWorldBase

    from kinet_manip.sim.robot import load_robot
    from kinet_manip.sim.scene import _placed_robot

    with PushWorld(WorldConfig(objects=3, image_size=64, robot=robot, background="random"), seed=2) as world:
        m = world.model
        meshes = set(m.geom_dataid[m.geom_type == mujoco.mjtGeom.mjGEOM_MESH].tolist())
        assert meshes == set(range(m.nmesh))
        materials = set(m.geom_matid.tolist()) - {-1}
        assert materials == set(range(m.nmat))
        assert {int(t) for mat in materials for t in m.mat_texid[mat] if t >= 0} == set(range(m.ntex))
        full_world = MujocoWorldBase()
        full_world.merge(_placed_robot(load_robot(robot))[0])
        full = mujoco.MjModel.from_xml_string(ET.tostring(full_world.root, encoding="unicode"))
        assert full.nmesh > m.nmesh
        assert len(world.robot_geoms) == np.count_nonzero(full.geom_group != VISUAL_GROUP)  # its collision geoms only
        bodies = [full.body(i).name for i in range(1, full.nbody)]
        for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat"):
            np.testing.assert_array_equal(
                [getattr(full, field)[full.body(b).id] for b in bodies],
                [getattr(m, field)[m.body(b).id] for b in bodies],
                err_msg=field,
            )


def test_mesa_renders_on_the_calling_thread_unless_the_user_chose():
    import os
    import subprocess
    import sys

    code = "import os, kinet_manip; print(os.environ['LP_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    assert (
        subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.strip()
        == "0"
    )
    env["LP_NUM_THREADS"] = "3"
    assert (
        subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.strip()
        == "3"
    )
