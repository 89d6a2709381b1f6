"""Camera models: intrinsics, extrinsics and pixel <-> table-plane mapping.

Matrices come from robosuite.utils.camera_utils (OpenCV optical frame, images top row first).
Pixel coordinates are (u, v) = (column, row) as floats; pixel centres sit at integer values,
as in camera_utils' projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)
from robosuite.utils import camera_utils

from kinet_manip.errors import CameraError
from kinet_manip.sim.workspace import TABLE_REGION, TABLE_TOP_Z


@dataclass(frozen=True)
class CameraModel:
    """A fixed pinhole camera of `width` x `height` pixels."""

    name: str
    width: int
    height: int
    intrinsic: np.ndarray  # 3x3 K
    camera_to_world: np.ndarray  # 4x4, OpenCV optical frame (x right, y down, z forward)
    world_to_pixel: np.ndarray  # 4x4 K [R|t] as camera_utils builds it

    @classmethod
    def from_sim(cls, sim, name: str, width: int, height: int) -> CameraModel:
        # camera_utils puts the principal point at (W/2, H/2): pixel i then spans [i, i + 1] and its
        # centre is i + 0.5 (measured: object masks centred 0.5 px before their projections). Shift by
        # half a pixel so that (u, v) = (column, row) of a pixel's centre, as OpenCV and images index.
        centre = np.eye(4)
        centre[:2, 2] = -0.5
        return cls(
            name=name,
            width=width,
            height=height,
            intrinsic=centre[:3, :3] @ np.asarray(camera_utils.get_camera_intrinsic_matrix(sim, name, height, width)),
            camera_to_world=np.asarray(camera_utils.get_camera_extrinsic_matrix(sim, name)),
            world_to_pixel=centre @ np.asarray(camera_utils.get_camera_transform_matrix(sim, name, height, width)),
        )

    @property
    def position(self) -> np.ndarray:
        return self.camera_to_world[:3, 3].copy()

    @property
    def quat_xyzw(self) -> np.ndarray:
        """Orientation of the optical frame in the world, as a unit quaternion (x, y, z, w)."""
        from robosuite.utils.transform_utils import mat2quat

        return np.asarray(mat2quat(self.camera_to_world[:3, :3]))

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) to float pixels (..., 2) as (u, v); same maths as camera_utils."""
        points = np.asarray(points, dtype=float)
        homo = np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1)
        pix = homo @ self.world_to_pixel.T
        return pix[..., :2] / pix[..., 2:3]

    def project_pixels(self, points: np.ndarray) -> np.ndarray:
        """World points to integer (row, col) pixel indices, via camera_utils itself."""
        return camera_utils.project_points_from_world_to_camera(
            np.asarray(points, dtype=float), self.world_to_pixel, self.height, self.width
        )

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> bool:
        uv = np.asarray(uv, dtype=float)
        return bool(
            np.all(uv[..., 0] >= -0.5 + margin)
            and np.all(uv[..., 0] <= self.width - 0.5 - margin)
            and np.all(uv[..., 1] >= -0.5 + margin)
            and np.all(uv[..., 1] <= self.height - 0.5 - margin)
        )

    def rays_to_plane(self, uv: np.ndarray, z: float = TABLE_TOP_Z) -> np.ndarray:
        """Pixels (..., 2) to where their rays meet the plane at height z (..., 3); NaN where a ray
        runs parallel to it or away from it. No range checks: pixel_to_table is the checked form."""
        uv = np.asarray(uv, dtype=float)
        homo = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
        rays_cam = homo @ np.linalg.inv(self.intrinsic).T
        rot, origin = self.camera_to_world[:3, :3], self.camera_to_world[:3, 3]
        rays = rays_cam @ rot.T
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (z - origin[2]) / rays[..., 2]
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
        return origin + rays * depth[..., None]

    def pixel_to_table(self, uv: np.ndarray, z: float = TABLE_TOP_Z) -> np.ndarray:
        """Pixels (..., 2) to the points (..., 3) where their rays meet the plane at height z.

        Raises CameraError for a pixel outside the image or whose ray misses the table top.
        """
        uv = np.asarray(uv, dtype=float)
        if not np.all(np.isfinite(uv)) or not self.in_image(uv):
            raise CameraError(
                f"pixel {uv.tolist()} is outside camera {self.name!r} "
                f"(u in [-0.5, {self.width - 0.5}], v in [-0.5, {self.height - 0.5}])"
            )
        points = self.rays_to_plane(uv, z)
        if not np.all(np.isfinite(points)):
            raise CameraError(f"pixel {uv.tolist()} of camera {self.name!r} does not look at the table plane")
        if not TABLE_REGION.contains(points[..., :2]):
            raise CameraError(f"pixel {uv.tolist()} of camera {self.name!r} maps off the table")
        return points

    def calibration(self) -> dict:
        """Intrinsics in the layout of foxglove.CameraCalibration (plumb-bob, zero distortion)."""
        k = self.intrinsic
        projection = np.zeros((3, 4))
        projection[:3, :3] = k
        return {
            "width": self.width,
            "height": self.height,
            "distortion_model": "plumb_bob",
            "D": [0.0] * 5,
            "K": k.flatten().tolist(),
            "R": np.eye(3).flatten().tolist(),
            "P": projection.flatten().tolist(),
        }
