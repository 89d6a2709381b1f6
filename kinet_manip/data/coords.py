"""Pixel <-> normalised image coordinates, shared by the dataset and the model. Imports no torch.

Pixel centres u = 0 .. W - 1 (and v = 0 .. H - 1) map linearly onto -1 .. 1:

    x = 2 u / (W - 1) - 1        y = 2 v / (H - 1) - 1

the grid of `torch.linspace(-1, 1, W)` that a spatial softmax takes its expected keypoints on, so a
keypoint's (x, y) and a push's normalised (x, y) live in the same frame. The last axis holds (u, v)
pairs: (..., 2) or flattened pairs such as a push (..., 4) = (u0, v0, u1, v1).
"""

from __future__ import annotations

import numpy as np


def _scale(width: int, height: int, size: int) -> np.ndarray:
    if width < 2 or height < 2:
        raise ValueError(f"width and height must be at least 2 pixels, got {width}x{height}")
    if size % 2:
        raise ValueError(f"the last axis must hold (u, v) pairs, got length {size}")
    return np.tile([(width - 1) / 2.0, (height - 1) / 2.0], size // 2)


def pixels_to_normalised(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 2k) pixel (u, v) pairs to normalised (x, y) in [-1, 1] (pixel centres 0 and W - 1 -> -1 and +1)."""
    uv = np.asarray(uv, dtype=float)
    return uv / _scale(width, height, uv.shape[-1]) - 1.0


def normalised_to_pixels(xy: np.ndarray, width: int, height: int) -> np.ndarray:
    """The inverse of `pixels_to_normalised`: (..., 2k) normalised (x, y) to float pixel (u, v)."""
    xy = np.asarray(xy, dtype=float)
    return (xy + 1.0) * _scale(width, height, xy.shape[-1])
