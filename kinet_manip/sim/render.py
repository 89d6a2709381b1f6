"""Offscreen rendering with a raw mujoco.Renderer: colour images and segmentation masks.

One rendering path only (robosuite's own offscreen renderer is never created: once a
mujoco.Renderer exists, its images come back wrong without an error). The arm and its mount are
moved to a geom group that colour renders leave out: out of view at home, they would still cost
about 60 ms a frame to draw.
"""

from __future__ import annotations

import mujoco
import numpy as np

VISUAL_GROUP = 1
HIDDEN_ROBOT_GROUP = 4
ROBOT_LABEL = 255  # segmentation value of robot pixels; 0 is background, i + 1 is object_i


class SceneRenderer:
    """Renders named cameras at one size; colour without the arm, segmentation with or without."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, robot_geoms: np.ndarray, object_of_geom: np.ndarray) -> None:
        robot_visual = robot_geoms[model.geom_group[robot_geoms] == VISUAL_GROUP]
        model.geom_group[robot_visual] = HIDDEN_ROBOT_GROUP
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        for flag in (mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_SHADOW):
            self._renderer.scene.flags[flag] = False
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

    def rgb(self, data: mujoco.MjData, camera: str, show_robot: bool = False) -> np.ndarray:
        """(H, W, 3) uint8 image, top row first."""
        option = self._with_robot if show_robot else self._without_robot
        self._renderer.update_scene(data, camera=camera, scene_option=option)
        return self._renderer.render().copy()

    def segmentation(self, data: mujoco.MjData, camera: str, show_robot: bool = True) -> np.ndarray:
        """(H, W) uint8 labels: 0 background, i + 1 for object_i, ROBOT_LABEL for the arm."""
        option = self._with_robot if show_robot else self._without_robot
        self._renderer.enable_segmentation_rendering()
        try:
            self._renderer.update_scene(data, camera=camera, scene_option=option)
            seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        return self._geom_labels[ids]

    def close(self) -> None:
        self._renderer.close()
