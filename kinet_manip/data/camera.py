"""The one pinhole camera model: world points <-> pixels, pixels -> a horizontal plane. numpy + scipy only.

Simulation, data and metrics share it: sim.cameras.camera_from_sim builds it from robosuite, and
from_episode / from_raw from a logged episode, so that data/ and learn/metrics never need robosuite.

    cam = PinholeCamera.from_episode(open_episode(path), "top")
    uv = cam.project(points)                   # (..., 3) world metres -> (..., 2) pixels (u, v)
    xyz = cam.pixel_to_plane(uv, z=0.82)       # (..., 2) pixels -> (..., 3) on the plane at height z; NaN if missed
    xyz = cam.pixel_to_table(uv)               # the same, checked: CameraError off the image or off the table

Pixels follow the episode's convention: (u, v) = (column, row) of a pixel centre, centres at integer
values (cx = (W - 1) / 2 for a centred camera). The camera frame is the OpenCV optical frame
(x right, y down, z forward) that /tf logs as `camera_<name>_optical`; there is no distortion.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from kinet_manip.data import schema as S
from kinet_manip.data.reader import Episode, RawEpisode, decode
from kinet_manip.data.table import TABLE_REGION, TABLE_TOP_Z, Region  # numpy only: no robosuite
from kinet_manip.errors import CameraError, NotAnEpisode

__all__ = ["PinholeCamera", "pose_to_matrix"]


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(7,) [x, y, z, qx, qy, qz, qw] to the 4x4 homogeneous transform it describes."""
    pose = np.asarray(pose, dtype=float)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(pose[3:7]).as_matrix()
    out[:3, 3] = pose[:3]
    return out


@dataclass(frozen=True, eq=False)  # eq on numpy fields would be ambiguous: compare K and cam_to_world yourself
class PinholeCamera:
    """K (3x3, pixel-centre convention), cam_to_world (4x4, optical frame in the world), image size in
    pixels, and the camera's name (for messages)."""

    K: np.ndarray
    cam_to_world: np.ndarray
    width: int
    height: int
    name: str = ""

    # --- construction ------------------------------------------------------------------------------
    @classmethod
    def from_episode(cls, ep: Episode, camera: str) -> PinholeCamera:
        """The camera `camera` of a decoded episode (its calibration and its optical frame in /tf)."""
        if camera not in ep.calibration:
            raise CameraError(f"unknown camera {camera!r}: {ep.path} has cameras {list(ep.calibration)}")
        pose = ep.static_frames.get(S.camera_frame(camera))
        if pose is None:
            raise NotAnEpisode(ep.path, f"/tf has no frame {S.camera_frame(camera)!r}")
        calib = ep.calibration[camera]
        K = np.asarray(calib["K"], dtype=float).reshape(3, 3)
        return cls(K, pose_to_matrix(pose), int(calib["width"]), int(calib["height"]), camera)

    @classmethod
    def from_raw(cls, raw: RawEpisode, camera: str) -> PinholeCamera:
        """The camera `camera` of an undecoded episode, from its calibration message and /tf."""
        cameras = list(json.loads(raw.metadata.get("cameras", "[]")))
        topics = raw.by_topic()
        calib_msgs = topics.get(S.calibration_topic(camera), [])
        if camera not in cameras or not calib_msgs:
            raise CameraError(f"unknown camera {camera!r}: {raw.path} has cameras {cameras}")
        tf_msgs = topics.get(S.TF_TOPIC, [])
        frames = {f.child_frame_id: f for f in decode(tf_msgs[0]).transforms} if tf_msgs else {}
        frame = frames.get(S.camera_frame(camera))
        if frame is None:
            raise NotAnEpisode(raw.path, f"/tf has no frame {S.camera_frame(camera)!r}")
        t, r = frame.translation, frame.rotation
        calib = decode(calib_msgs[0])
        K = np.array(calib.K, dtype=float).reshape(3, 3)
        pose = pose_to_matrix(np.array([t.x, t.y, t.z, r.x, r.y, r.z, r.w]))
        return cls(K, pose, int(calib.width), int(calib.height), camera)

    # --- pose ----------------------------------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        """(3,) optical centre in the world."""
        return self.cam_to_world[:3, 3].copy()

    @property
    def quat_xyzw(self) -> np.ndarray:
        """(4,) orientation of the optical frame in the world, a unit quaternion (x, y, z, w) with w >= 0."""
        q = Rotation.from_matrix(self.cam_to_world[:3, :3]).as_quat()
        return -q if q[3] < 0 else q

    # --- geometry ------------------------------------------------------------------------------------
    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) to float pixels (..., 2) (u, v). Points behind the camera project too (mirrored)."""
        points = np.asarray(points, dtype=float)
        rot, origin = self.cam_to_world[:3, :3], self.cam_to_world[:3, 3]
        cam = (points - origin) @ rot  # R^T (p - o), row-wise
        pix = cam @ np.asarray(self.K, dtype=float).T
        return pix[..., :2] / pix[..., 2:3]

    def on_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(...,) bool: whether each pixel (..., 2) lies on the image, `margin` pixels inside its outer edge."""
        uv = np.asarray(uv, dtype=float)
        u, v = uv[..., 0], uv[..., 1]
        return (
            (u >= -0.5 + margin)
            & (u <= self.width - 0.5 - margin)
            & (v >= -0.5 + margin)
            & (v <= self.height - 0.5 - margin)
        )

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> bool:
        """Whether every pixel (..., 2) lies on the image, `margin` pixels inside its outer edge."""
        return bool(np.all(self.on_image(uv, margin)))

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Directions (..., 3) in the world of the rays through pixels (..., 2) (unnormalised, z_cam = 1)."""
        uv = np.asarray(uv, dtype=float)
        homo = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
        return homo @ np.linalg.inv(np.asarray(self.K, dtype=float)).T @ self.cam_to_world[:3, :3].T

    def pixel_to_plane(self, uv: np.ndarray, z: float | np.ndarray) -> np.ndarray:
        """Pixels (..., 2) to the points (..., 3) where their rays meet the horizontal plane at height z.

        z is a float or an array broadcastable to uv.shape[:-1]. This never raises (pixel_to_table is
        the checked form): pixels outside the image are extrapolated, and a ray parallel to the plane
        or meeting it behind the camera gives NaN.
        """
        rays = self.rays(uv)
        origin = self.cam_to_world[:3, 3]
        z = np.broadcast_to(np.asarray(z, dtype=float), rays.shape[:-1])
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (z - origin[2]) / rays[..., 2]
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
        points = origin + rays * depth[..., None]
        return np.concatenate([points[..., :2], np.where(np.isnan(depth), np.nan, z)[..., None]], axis=-1)

    def pixel_to_table(
        self, uv: np.ndarray, z: float = TABLE_TOP_Z, region: Region = TABLE_REGION, in_view: bool = True
    ) -> np.ndarray:
        """pixel_to_plane for pixels that must land on the table: (..., 2) -> (..., 3) at height z.

        Raises CameraError for a pixel outside the image (unless in_view is False: a point beyond what the
        camera sees, on the same image plane), or whose ray misses the plane or lands outside `region`
        (the table top).
        """
        uv = np.asarray(uv, dtype=float)
        if not np.all(np.isfinite(uv)) or (in_view and not self.in_image(uv)):
            raise CameraError(
                f"pixel {uv.tolist()} is outside camera {self.name!r} "
                f"(u in [-0.5, {self.width - 0.5}], v in [-0.5, {self.height - 0.5}])"
            )
        points = self.pixel_to_plane(uv, z)
        if not np.all(np.isfinite(points)):
            raise CameraError(f"pixel {uv.tolist()} of camera {self.name!r} does not look at the table plane")
        if not region.contains(points[..., :2]):
            raise CameraError(f"pixel {uv.tolist()} of camera {self.name!r} maps off the table")
        return points

    # --- logging -------------------------------------------------------------------------------------
    def calibration(self) -> dict:
        """Intrinsics in the layout of foxglove.CameraCalibration (plumb-bob, zero distortion)."""
        k = np.asarray(self.K, dtype=float)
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
