"""What every rerun recording of this package shares: the lazy rerun import, the two timelines, the
pixel convention and the keypoint colours (used by rerun_episode, rerun_model and rerun_plan)."""

from __future__ import annotations

import numpy as np

from kinet_manip.errors import KinetError

SIM_TIME = "sim_time"
PUSH = "push"
RERUN_PIXEL_OFFSET = 0.5  # pixel centres: i in our pixels, i + 0.5 in rerun's 2D space
PALETTE = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
    (0, 128, 128),
    (220, 190, 255),
]


def rerun_module():
    """The rerun module, or a KinetError that says how to install it."""
    try:
        import rerun
        import rerun.blueprint
    except ImportError:
        raise KinetError("rerun-sdk is not installed: pip install 'kinet_manip[viz]'") from None
    return rerun


def set_time(rec, t_ns: int, boundary: int) -> None:
    """Both timelines: simulated time and the push boundary."""
    rec.set_time(SIM_TIME, duration=np.timedelta64(int(t_ns), "ns"))
    rec.set_time(PUSH, sequence=int(boundary))


def keypoint_colours(k: int) -> np.ndarray:
    """(k, 3) uint8: one colour per keypoint index, the same in every view."""
    return np.array([PALETTE[i % len(PALETTE)] for i in range(k)], dtype=np.uint8)
