"""Lighting: objects render at their own colour in both views, neither clipped nor dark.

Object pixels come from the segmentation render (label i + 1 is object i). A pixel is clipped
when any channel is >= 254. Cross-view agreement is the norm of the difference of the two
views' mean RGB over the norm of their average.
"""

from __future__ import annotations

import numpy as np
import pytest

from kinet_manip.control.pusher import Pusher
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.world import PushWorld

CLIPPED = 254
MAX_CLIPPED_SHARE = 0.05
MAX_VIEW_DIFFERENCE = 0.15
MIN_YCB_BRIGHTNESS = 80.0  # mean over a frame's YCB object pixels, 0-255
MIN_YCB_OBJECT_BRIGHTNESS = 50.0  # each object on its own (the scanned can lids are dark)
# Colours a block can get (objects.sample_colours keeps value <= 0.95), the brightest first,
# and an ochre that used to render (255, 226, 113) from the top.
BLOCK_COLOURS = [
    (0.95, 0.95, 0.95),
    (0.95, 0.95, 0.33),
    (0.33, 0.95, 0.95),
    (0.95, 0.33, 0.95),
    (0.66, 0.49, 0.10),
    (0.15, 0.25, 0.55),
]


def _object_pixels(world: PushWorld) -> dict[str, list[np.ndarray]]:
    """Per camera, per object: its (n, 3) pixels as float."""
    out = {}
    for camera in ("top", "angled"):
        rgb, seg = world.render(camera), world.segmentation(camera, show_robot=False)
        out[camera] = [rgb[seg == i + 1].astype(float) for i in range(len(world.objects))]
        assert all(len(px) >= 20 for px in out[camera]), (camera, [len(px) for px in out[camera]])
    return out


def _clipped_share(px: np.ndarray) -> float:
    return float(np.mean(np.any(px >= CLIPPED, axis=1)))


def _view_difference(a: np.ndarray, b: np.ndarray) -> float:
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    return float(np.linalg.norm(ma - mb) / np.linalg.norm((ma + mb) / 2))


def _check_blocks(world: PushWorld, colours: list[tuple[float, float, float]] | None = None) -> list[tuple]:
    if colours is not None:  # recolour the blocks in place (they have no material)
        for i, colour in enumerate(colours):
            world.model.geom_rgba[world.object_of_geom == i] = (*colour, 1.0)
    pixels = _object_pixels(world)
    rows = []
    for i, _spec in enumerate(world.objects):
        colour = world.model.geom_rgba[np.flatnonzero(world.object_of_geom == i)[0], :3]
        top, angled = pixels["top"][i], pixels["angled"][i]
        rows.append(
            (np.round(colour, 2).tolist(), _clipped_share(top), _clipped_share(angled), _view_difference(top, angled))
        )
    for colour, clip_top, clip_angled, difference in rows:
        assert clip_top <= MAX_CLIPPED_SHARE and clip_angled <= MAX_CLIPPED_SHARE, (colour, clip_top, clip_angled)
        assert difference <= MAX_VIEW_DIFFERENCE, (colour, difference)
    return rows


def test_blocks_are_neither_clipped_nor_view_dependent_on_the_white_table(three_blocks):
    world, _ = three_blocks
    original = world.model.geom_rgba.copy()
    try:
        _check_blocks(world)
        for k in range(0, len(BLOCK_COLOURS), len(world.objects)):
            _check_blocks(world, BLOCK_COLOURS[k : k + len(world.objects)])
    finally:
        world.model.geom_rgba[:] = original


def test_rendered_block_colour_is_its_own_colour(three_blocks):
    """Faces that face up are lit at their colour: the top view's mean is within 5% of it."""
    world, _ = three_blocks
    pixels = _object_pixels(world)
    for i, spec in enumerate(world.objects):
        want = np.array(spec.rgba[:3]) * 255
        got = pixels["top"][i].mean(axis=0)
        assert np.linalg.norm(got - want) <= 0.05 * np.linalg.norm(want), (spec.rgba, got)


def test_blocks_on_a_random_table():
    with PushWorld(WorldConfig(objects=5, image_size=64, background="random"), seed=2) as world:
        Pusher(world).reset()
        assert world.table_texture is not None
        _check_blocks(world)


@pytest.mark.parametrize(
    "objects",
    [
        ("008_pudding_box", "009_gelatin_box", "010_potted_meat_can"),
        ("002_master_chef_can", "005_tomato_soup_can", "007_tuna_fish_can"),
    ],
)
@pytest.mark.slow
def test_ycb_objects_are_textured_bright_and_unclipped(ycb_root, objects):
    config = WorldConfig(arena="ycb", objects=3, image_size=64, ycb_root=ycb_root, ycb_objects=objects)
    with PushWorld(config, seed=1) as world:
        Pusher(world).reset()
        # The textures load with their rows the right way up for these meshes' coordinates.
        assert all(spec.mesh.texture is not None and spec.mesh.texture_vflip for spec in world.objects)
        assert all(world.model.tex_colorspace[world.model.ntex - len(objects) :] == 1)  # linear: drawn as stored
        pixels = _object_pixels(world)
        for camera, per_object in pixels.items():
            frame = np.concatenate(per_object)
            assert frame.mean() >= MIN_YCB_BRIGHTNESS, (camera, frame.mean())
            for spec, px in zip(world.objects, per_object):
                assert px.mean() >= MIN_YCB_OBJECT_BRIGHTNESS, (camera, spec.label, px.mean())
                assert _clipped_share(px) <= MAX_CLIPPED_SHARE, (camera, spec.label, _clipped_share(px))
                assert px.std(axis=0).mean() >= 8.0, (camera, spec.label, "no texture detail")


def test_texture_row_order_is_detected(ycb_root, tmp_path):
    """Meshes converted from MuJoCo's .msh count texture rows from the top; an OBJ written the
    standard way (v from the bottom) is read as it is."""
    from kinet_manip.sim import ycb

    folder = ycb_root / "009_gelatin_box" / "google_16k"
    assert ycb.texcoords_top_down(folder / "textured.obj", folder / "texture_map.png")
    lines = []
    for line in (folder / "textured.obj").read_text().splitlines():
        if line.startswith("vt "):
            u, v = (float(x) for x in line.split()[1:3])
            line = f"vt {u:.6f} {1.0 - v:.6f}"
        lines.append(line)
    (tmp_path / "textured.obj").write_text("\n".join(lines))
    assert not ycb.texcoords_top_down(tmp_path / "textured.obj", folder / "texture_map.png")
