"""Offscreen rendering with MuJoCo's own calls: colour images and segmentation masks.

One GL context per process, and one MuJoCo render context (meshes and textures on the GPU, or in
software GL here) per set of assets: making one for a block scene (3.8 MB of textures) takes about
0.12 s, and every world of a block collection on one table has the same meshes and textures, so a
new world reuses the context of one with the same assets (`render_assets`, compared array by array).
robosuite's own offscreen renderer is never created: with a second renderer in the process, images came
back wrong without an error.

Scenes hold no visual meshes of the arm (sim/scene.py); its collision geoms are moved to a geom
group that only renders asked to show the arm draw: out of view at home, the arm would still cost
time every frame to draw.

A segmentation labels objects and the arm; everything else is 0. It draws what it labels and the
table top (which hides what sinks into it), not the scenery (floor, walls, table legs): those can
hide nothing from a camera over the table, and drawing them was three quarters of a segmentation's
render time. Sites (robosuite's markers) are drawn in no image.
"""

from __future__ import annotations

import atexit
from dataclasses import dataclass, field

import mujoco
import numpy as np

from kinet_manip.data.schema import ROBOT_LABEL

VISUAL_GROUP = 1  # robosuite's group for geoms that are drawn and never collide
SCENERY_GROUP = 3  # drawn in colour images only
HIDDEN_ROBOT_GROUP = 4
MAX_GEOM = 10000
FONT_SCALE = mujoco.mjtFontScale.mjFONTSCALE_50
SPARE_CONTEXTS = 1  # render contexts kept for reuse after their worlds closed

# What a render context holds of a model: its offscreen buffer and every uploaded asset.
_ASSET_FIELDS = (
    "mesh_vert",
    "mesh_normal",
    "mesh_texcoord",
    "mesh_face",
    "mesh_facenormal",
    "mesh_facetexcoord",
    "mesh_vertadr",
    "mesh_vertnum",
    "mesh_faceadr",
    "mesh_facenum",
    "mesh_normaladr",
    "mesh_normalnum",
    "mesh_texcoordadr",
    "mesh_texcoordnum",
    "tex_data",
    "tex_type",
    "tex_width",
    "tex_height",
    "tex_nchannel",
    "tex_adr",
    "tex_colorspace",
    "hfield_data",
    "hfield_size",
    "hfield_nrow",
    "hfield_ncol",
    "skin_vert",
    "skin_face",
)


def render_assets(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """What a render context uploads from `model` (its own arrays, not copies) and the buffer settings."""
    assets = {
        name: np.asarray(getattr(model, name)) for name in _ASSET_FIELDS if getattr(model, name, None) is not None
    }
    g = model.vis.global_
    assets["buffer"] = np.array(
        [g.offwidth, g.offheight, model.vis.quality.offsamples, model.vis.quality.shadowsize, FONT_SCALE.value],
        dtype=np.int64,
    )
    return assets


def same_assets(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Whether one render context serves both (an exact comparison, cheaper than hashing the arrays)."""
    return a.keys() == b.keys() and all(x.shape == b[k].shape and np.array_equal(x, b[k]) for k, x in a.items())


@dataclass(eq=False)  # one entry is one context: compared by identity, never by its arrays
class _Context:
    """A render context, a copy of the assets it was built from, and how many worlds use it."""

    assets: dict[str, np.ndarray]
    context: mujoco.MjrContext
    users: int = 0


@dataclass
class _Shared:
    """This process's GL context and its render contexts, least recently used first."""

    gl: object | None = None
    contexts: list[_Context] = field(default_factory=list)

    def acquire(self, model: mujoco.MjModel) -> _Context:
        if self.gl is None:
            self.gl = mujoco.GLContext(model.vis.global_.offwidth, model.vis.global_.offheight)
            self.gl.make_current()
            atexit.register(self.free)
        assets = render_assets(model)
        entry = next((c for c in self.contexts if same_assets(assets, c.assets)), None)
        if entry is None:
            entry = _Context({k: v.copy() for k, v in assets.items()}, mujoco.MjrContext(model, FONT_SCALE.value))
        else:
            self.contexts.remove(entry)
        self.contexts.append(entry)  # most recently used last
        entry.users += 1
        return entry

    def release(self, entry: _Context) -> None:
        entry.users -= 1
        idle = [c for c in self.contexts if not c.users]
        for c in idle[: max(0, len(idle) - SPARE_CONTEXTS)]:  # oldest first
            self.contexts.remove(c)
            c.context.free()

    def free(self) -> None:
        """Free every render context, then the GL context (EGL complains at exit otherwise, pitfall 11)."""
        for c in self.contexts:
            c.context.free()
        self.contexts.clear()
        if self.gl is not None:
            self.gl.free()
            self.gl = None


_SHARED = _Shared()


class SceneRenderer:
    """Renders named cameras at one size; colour without the arm, segmentation with or without."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int,
        height: int,
        robot_geoms: np.ndarray,
        object_of_geom: np.ndarray,
        scenery_geoms: np.ndarray,
    ) -> None:
        model.geom_group[robot_geoms] = HIDDEN_ROBOT_GROUP
        model.geom_group[scenery_geoms] = SCENERY_GROUP
        # The context's buffers only as large as what is drawn: no multisampling, no shadow map (renders
        # leave shadows out; MuJoCo's default map is 4096 x 4096), an offscreen buffer of the image's size.
        model.vis.quality.offsamples = 0
        model.vis.quality.shadowsize = 0
        model.vis.global_.offwidth, model.vis.global_.offheight = width, height
        self._model = model
        self._entry = _SHARED.acquire(model)
        self._context = self._entry.context
        self._scene = mujoco.MjvScene(model, maxgeom=MAX_GEOM)
        for flag in (
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_SHADOW,
        ):
            self._scene.flags[flag] = False
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._options = {
            (robot, segment): self._option(robot, scenery=not segment)
            for robot in (False, True)
            for segment in (False, True)
        }
        labels = np.zeros(model.ngeom + 1, dtype=np.uint8)  # last slot: "no geom" (-1)
        labels[:-1] = object_of_geom + 1
        labels[robot_geoms] = ROBOT_LABEL
        self._geom_labels = labels

    @staticmethod
    def _option(robot: bool, scenery: bool) -> mujoco.MjvOption:
        option = mujoco.MjvOption()
        option.geomgroup[:] = 0
        option.sitegroup[:] = 0
        option.geomgroup[VISUAL_GROUP] = 1
        option.geomgroup[SCENERY_GROUP] = int(scenery)
        option.geomgroup[HIDDEN_ROBOT_GROUP] = int(robot)
        return option

    def _draw(self, data: mujoco.MjData, camera: str, show_robot: bool, segment: bool) -> np.ndarray:
        """Draw `camera` into the offscreen buffer and read it back, top row first."""
        self._camera.fixedcamid = self._model.camera(camera).id
        option = self._options[show_robot, segment]
        mujoco.mjv_updateScene(self._model, data, option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        return np.flipud(self._rgb)

    def rgb(self, data: mujoco.MjData, camera: str, show_robot: bool = False) -> np.ndarray:
        """(H, W, 3) uint8 image, top row first."""
        return self._draw(data, camera, show_robot, segment=False).copy()

    def segmentation(self, data: mujoco.MjData, camera: str, show_robot: bool = True) -> np.ndarray:
        """(H, W) uint8 labels: 0 background, i + 1 for object_i, ROBOT_LABEL for the arm."""
        pixels = self._draw(data, camera, show_robot, segment=True).astype(np.int64)
        segid = pixels[..., 0] + pixels[..., 1] * 256 + pixels[..., 2] * 65536 - 1  # -1: nothing drawn
        scene = self._scene
        geom_of_segid = np.full(scene.ngeom + 1, -1, dtype=np.int64)  # indexed by segid + 1
        for g in scene.geoms[: scene.ngeom]:
            if g.segid != -1 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                geom_of_segid[g.segid + 1] = g.objid
        segid[(segid < -1) | (segid >= scene.ngeom)] = -1
        return self._geom_labels[geom_of_segid[segid + 1]]

    def close(self) -> None:
        """Give the render context back (kept for the next world with the same assets)."""
        if self._context is not None:
            _SHARED.release(self._entry)
            self._context = None
