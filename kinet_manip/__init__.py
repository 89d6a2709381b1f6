"""kinet_manip: learning to push objects from pixels.

A robosuite Sawyer driven by mink IK pushes blocks and YCB objects; KINet learns keypoints and
a forward model from the images; GraphMPC plans pushes with it.
"""

from __future__ import annotations

import os

# MuJoCo picks its GL backend at import time; headless EGL is the one that works here
# (OSMesa is not installed). A user's own choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# Mesa's software rasteriser (llvmpipe) splits each frame over worker threads; on 64 px frames the
# hand-offs cost more than they save: 1.6 -> 1.0 ms a colour frame, 1.06 -> 0.79 ms a mask, on the calling thread
# (bench/render_frame.py). Ignored by GPU drivers.
os.environ.setdefault("LP_NUM_THREADS", "0")

from kinet_manip.errors import (
    ArenaError,
    CameraError,
    CheckpointError,
    ConfigError,
    CorruptEpisode,
    DatasetError,
    DownloadError,
    EpisodeError,
    KinetError,
    NewerFormat,
    NotAnEpisode,
    NotMCAP,
    PushRejected,
    TruncatedEpisode,
    YCBError,
)

__version__ = "0.1.0"

__all__ = [
    "ArenaError",
    "CameraError",
    "CheckpointError",
    "ConfigError",
    "CorruptEpisode",
    "DatasetError",
    "DownloadError",
    "EpisodeError",
    "KinetError",
    "NewerFormat",
    "NotAnEpisode",
    "NotMCAP",
    "PushRejected",
    "TruncatedEpisode",
    "YCBError",
    "__version__",
]
