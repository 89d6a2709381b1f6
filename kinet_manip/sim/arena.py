"""The table arena: robosuite's TableArena with our background material and two cameras.

Cameras: `top` looks straight down at the push region; `angled` looks at it from the front,
55 degrees above the table. Both see the whole push region (tests check the corners project
inside the image) and neither sees the arm at home.

Lighting: one shadowless directional light and no headlight. MuJoCo's default headlight shines
from each camera (diffuse 0.4, specular 0.5) and, added to robosuite's light (diffuse 0.7), lit
the faces the top camera sees at about 1.5x their colour, clipping most block pixels there while
the angled view's side faces stayed dark. Here faces pointing up or towards the angled camera
get ambient + diffuse x cos 45 = 1.0 times their colour in both views, faces turned away at
least the ambient 0.65; no specular term adds white.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)

# isort: split

import robosuite
from robosuite.models.arenas import TableArena

from kinet_manip.data.table import TABLE_FULL_SIZE, TABLE_TOP_Z
from kinet_manip.errors import ArenaError
from kinet_manip.sim.config import BACKGROUNDS
from kinet_manip.sim.workspace import PUSH_REGION

TEXTURE_DIR = Path(robosuite.__file__).parent / "models" / "assets" / "textures"
# Table textures for random backgrounds (robosuite ships them); "fixed" is a plain white table.
RANDOM_TABLE_TEXTURES = (
    "light-wood",
    "dark-wood",
    "ceramic",
    "gray-felt",
    "wood-tiles",
    "cream-plaster",
    "gray-woodgrain",
    "steel-scratched",
    "blue-wood",
    "white-bricks",
)
WOOD_TABLE_TEXTURE = "light-wood"

LIGHT_AMBIENT = 0.65
LIGHT_DIFFUSE = 0.5
LIGHT_ELEVATION_DEG = 45.0  # from the angled camera's side (+x): tops and front faces lit alike


@dataclass(frozen=True)
class CameraPlacement:
    """A fixed camera: where it is, where it looks, and its vertical field of view."""

    name: str
    pos: np.ndarray
    target: np.ndarray
    fovy: float

    def quat(self) -> np.ndarray:
        """MuJoCo camera quaternion (wxyz): the camera looks along its -z axis, y is image-up."""
        forward = self.target - self.pos
        forward = forward / np.linalg.norm(forward)
        world_up = np.array([1.0, 0.0, 0.0]) if abs(forward[2]) > 0.99 else np.array([0.0, 0.0, 1.0])
        right = np.cross(forward, world_up)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        mat = np.stack([right, up, -forward], axis=1)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, mat.flatten())
        return quat


def camera_placements() -> dict[str, CameraPlacement]:
    centre = np.r_[PUSH_REGION.centre, TABLE_TOP_Z]
    elevation = np.deg2rad(55.0)
    distance = 1.0
    angled_pos = centre + distance * np.array([np.cos(elevation), 0.0, np.sin(elevation)])
    return {
        # Straight down from 1 m; image up is +x (away from the robot), image right is -y.
        "top": CameraPlacement("top", centre + np.array([0.0, 0.0, 1.0]), centre, fovy=27.0),
        "angled": CameraPlacement("angled", angled_pos, centre, fovy=25.0),
    }


def table_texture(background: str, rng: np.random.Generator, arena: str) -> str | None:
    """The table texture for this episode: None is the plain white table."""
    if background not in BACKGROUNDS:
        raise ArenaError(f"background must be one of {', '.join(BACKGROUNDS)}, got {background!r}")
    if background == "random":
        return RANDOM_TABLE_TEXTURES[int(rng.integers(len(RANDOM_TABLE_TEXTURES)))]
    return WOOD_TABLE_TEXTURE if arena == "ycb" else None


def light_direction() -> np.ndarray:
    elevation = np.deg2rad(LIGHT_ELEVATION_DEG)
    return -np.array([np.cos(elevation), 0.0, np.sin(elevation)])


def light_task(root: ET.Element) -> None:
    """Switch off the headlight in a task model's <visual> (the arena cannot: robosuite merges only
    the arena's bodies and assets into the task)."""
    visual = root.find("visual")
    if visual is None:
        visual = ET.SubElement(root, "visual")
    headlight = visual.find("headlight")
    if headlight is None:
        headlight = ET.SubElement(visual, "headlight")
    headlight.attrib.update(ambient="0 0 0", diffuse="0 0 0", specular="0 0 0", active="0")


def _set_light(arena: TableArena) -> None:
    light = arena.worldbody.find("light")
    if light is None:
        light = ET.SubElement(arena.worldbody, "light")
    light.attrib.update(
        name="kinet_light",
        directional="true",
        castshadow="false",
        pos="1.0 0.0 1.5",
        dir=" ".join(f"{v:.6g}" for v in light_direction()),
        ambient=" ".join([f"{LIGHT_AMBIENT:g}"] * 3),
        diffuse=" ".join([f"{LIGHT_DIFFUSE:g}"] * 3),
        specular="0 0 0",
    )


def build_arena(texture: str | None) -> TableArena:
    """robosuite's table arena, its table re-skinned and our two cameras added."""
    arena = TableArena(
        table_full_size=TABLE_FULL_SIZE,
        table_friction=(1.0, 0.005, 0.0001),
        table_offset=(0.0, 0.0, TABLE_TOP_Z),
    )
    arena.set_origin([0, 0, 0])
    material = ET.SubElement(arena.asset, "material", name="kinet_table_mat", specular="0.1", shininess="0.1")
    if texture is None:
        material.set("rgba", "0.95 0.95 0.95 1")
    else:
        path = TEXTURE_DIR / f"{texture}.png"
        if not path.is_file():
            raise ArenaError(f"table texture {texture!r} not found at {str(path)!r}")
        ET.SubElement(arena.asset, "texture", name="kinet_table_tex", type="2d", file=str(path))
        material.set("texture", "kinet_table_tex")
        material.set("texrepeat", "2 2")
        material.set("texuniform", "true")
    _set_light(arena)
    visual = arena.worldbody.find(".//geom[@name='table_visual']")
    visual.set("material", "kinet_table_mat")
    for placement in camera_placements().values():
        arena.set_camera(
            camera_name=placement.name,
            pos=placement.pos,
            quat=placement.quat(),
            camera_attribs={"fovy": f"{placement.fovy}"},
        )
    return arena
