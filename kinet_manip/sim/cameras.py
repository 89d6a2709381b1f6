"""A simulated camera as the package's one pinhole model (data.camera.PinholeCamera), read with robosuite's camera
utilities.

Intrinsics and extrinsics come from robosuite.utils.camera_utils (OpenCV optical frame, images top
row first); the model itself (projection, pixel <-> table plane, calibration) lives in data.camera, so
that episodes and metrics use the same maths without robosuite. Pixel coordinates are (u, v) =
(column, row) as floats; pixel centres sit at integer values.
"""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np

import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)

# isort: split

from robosuite.utils import camera_utils

from kinet_manip.data.camera import PinholeCamera

__all__ = ["camera_from_sim"]


def camera_from_sim(model: mujoco.MjModel, data: mujoco.MjData, name: str, width: int, height: int) -> PinholeCamera:
    """The fixed camera `name` of a MuJoCo scene (data after mj_forward), rendering `width` x `height` pixels."""
    # camera_utils reads a robosuite MjSim: model.camera_name2id, model.cam_fovy, data.cam_xpos, data.cam_xmat.
    sim = SimpleNamespace(
        model=SimpleNamespace(camera_name2id=lambda n: model.camera(n).id, cam_fovy=model.cam_fovy), data=data
    )
    # camera_utils puts the principal point at (W/2, H/2): pixel i then spans [i, i + 1] and its
    # centre is i + 0.5 (measured: object masks centred 0.5 px before their projections). Shift by
    # half a pixel so that (u, v) = (column, row) of a pixel's centre, as OpenCV and images index.
    centre = np.eye(3)
    centre[:2, 2] = -0.5
    return PinholeCamera(
        K=centre @ np.asarray(camera_utils.get_camera_intrinsic_matrix(sim, name, height, width), dtype=float),
        cam_to_world=np.asarray(camera_utils.get_camera_extrinsic_matrix(sim, name), dtype=float),
        width=width,
        height=height,
        name=name,
    )
