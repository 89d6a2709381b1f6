"""Offscreen rendering with MuJoCo's own calls: colour images and segmentation masks.

One GL context per process, and one MuJoCo render context (meshes and textures on the GPU, or in
software GL here) per set of assets: uploading the arm's meshes (370,000 vertices for the Sawyer)
took 0.6 s, most of building a world, and every world of a block collection on one table has the
same meshes and textures, so a new world reuses the context of the last one with the same assets
(`assets_key`). robosuite's own offscreen renderer is never created: with a second renderer in the
process, images came back wrong without an error.

The arm and its mount are moved to a geom group that colour renders leave out: out of view at home,
they would still cost about 60 ms a frame to draw.
"""

from __future__ import annotations

import atexit
import hashlib
from dataclasses import dataclass, field

import mujoco
import numpy as np

VISUAL_GROUP = 1
HIDDEN_ROBOT_GROUP = 4
ROBOT_LABEL = 255  # segmentation value of robot pixels; 0 is background, i + 1 is object_i
MAX_GEOM = 10000
FONT_SCALE = mujoco.mjtFontScale.mjFONTSCALE_50
SPARE_CONTEXTS = 1  # render contexts kept for reuse after their worlds closed

# What a render context holds of a model: its offscreen buffer and every uploaded asset.
_ASSET_FIELDS = ("mesh_vert", "mesh_normal", "mesh_texcoord", "mesh_face", "mesh_facenormal", "mesh_facetexcoord",
                 "mesh_vertadr", "mesh_vertnum", "mesh_faceadr", "mesh_facenum", "mesh_normaladr", "mesh_normalnum",
                 "mesh_texcoordadr", "mesh_texcoordnum", "tex_data", "tex_type", "tex_width", "tex_height",
                 "tex_nchannel", "tex_adr", "tex_colorspace", "hfield_data", "hfield_size", "hfield_nrow", "hfield_ncol",
                 "skin_vert", "skin_face")


def assets_key(model: mujoco.MjModel) -> str:
    """A digest of what a render context uploads from `model`: two models with the same key can share one."""
    digest = hashlib.blake2b(digest_size=16)
    for name in _ASSET_FIELDS:
        value = getattr(model, name, None)
        if value is not None:
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(value).tobytes())
    g = model.vis.global_
    digest.update(np.array([g.offwidth, g.offheight, model.vis.quality.offsamples, model.vis.quality.shadowsize,
                            FONT_SCALE.value], dtype=np.int64).tobytes())
    return digest.hexdigest()


@dataclass
class _Shared:
    """This process's GL context and its render contexts by assets key, with how many worlds use each."""

    gl: object | None = None
    contexts: dict[str, mujoco.MjrContext] = field(default_factory=dict)
    users: dict[str, int] = field(default_factory=dict)

    def acquire(self, model: mujoco.MjModel) -> tuple[str, mujoco.MjrContext]:
        if self.gl is None:
            self.gl = mujoco.GLContext(model.vis.global_.offwidth, model.vis.global_.offheight)
            self.gl.make_current()
            atexit.register(self.free)
        key = assets_key(model)
        if key not in self.contexts:
            self.contexts[key] = mujoco.MjrContext(model, FONT_SCALE.value)
        self.contexts[key] = self.contexts.pop(key)  # most recently used last
        self.users[key] = self.users.get(key, 0) + 1
        return key, self.contexts[key]

    def release(self, key: str) -> None:
        self.users[key] -= 1
        idle = [k for k in self.contexts if not self.users.get(k)]
        for k in idle[: max(0, len(idle) - SPARE_CONTEXTS)]:  # oldest first
            self.contexts.pop(k).free()
            self.users.pop(k, None)

    def free(self) -> None:
        """Free every render context, then the GL context (EGL complains at exit otherwise, pitfall 11)."""
        for context in self.contexts.values():
            context.free()
        self.contexts.clear()
        self.users.clear()
        if self.gl is not None:
            self.gl.free()
            self.gl = None


_SHARED = _Shared()


class SceneRenderer:
    """Renders named cameras at one size; colour without the arm, segmentation with or without."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, robot_geoms: np.ndarray, object_of_geom: np.ndarray) -> None:
        robot_visual = robot_geoms[model.geom_group[robot_geoms] == VISUAL_GROUP]
        model.geom_group[robot_visual] = HIDDEN_ROBOT_GROUP
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self._model = model
        self._key, self._context = _SHARED.acquire(model)
        self._scene = mujoco.MjvScene(model, maxgeom=MAX_GEOM)
        for flag in (mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_SHADOW):
            self._scene.flags[flag] = False
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._without_robot = self._option(robot=False)
        self._with_robot = self._option(robot=True)
        labels = np.zeros(model.ngeom + 1, dtype=np.uint8)  # last slot: "no geom" (-1)
        labels[:-1] = object_of_geom + 1
        labels[robot_geoms] = ROBOT_LABEL
        self._geom_labels = labels

    @staticmethod
    def _option(robot: bool) -> mujoco.MjvOption:
        option = mujoco.MjvOption()
        option.geomgroup[:] = 0
        option.geomgroup[VISUAL_GROUP] = 1
        option.geomgroup[HIDDEN_ROBOT_GROUP] = int(robot)
        return option

    def _draw(self, data: mujoco.MjData, camera: str, show_robot: bool, segment: bool) -> np.ndarray:
        """Draw `camera` into the offscreen buffer and read it back, top row first."""
        self._camera.fixedcamid = self._model.camera(camera).id
        option = self._with_robot if show_robot else self._without_robot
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
            _SHARED.release(self._key)
            self._context = None
