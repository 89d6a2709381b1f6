"""The table every episode is recorded over, part of the file contract: world coordinates in metres,
the table top the plane z = TABLE_TOP_Z, and rectangles on it. A reader of an episode (data.camera's
pixel-to-table mapping) needs it; the simulator builds its table from it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
TABLE_TOP_Z = 0.8
TABLE_HALF_X = TABLE_FULL_SIZE[0] / 2
TABLE_HALF_Y = TABLE_FULL_SIZE[1] / 2


@dataclass(frozen=True)
class Region:
    """An axis-aligned rectangle on the table plane."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2])

    @property
    def half_extent(self) -> np.ndarray:
        return np.array([(self.x_max - self.x_min) / 2, (self.y_max - self.y_min) / 2])

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Per point of `xy` (..., 2): whether it lies inside, `margin` away from the edges (NaN: outside)."""
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        return (
            (x >= self.x_min + margin)
            & (x <= self.x_max - margin)
            & (y >= self.y_min + margin)
            & (y <= self.y_max - margin)
        )

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> bool:
        """Whether every point of `xy` (2,) or (..., 2) lies inside, `margin` away from the edges."""
        return bool(np.all(self.inside(xy, margin)))

    def describe(self) -> str:
        return f"x in [{self.x_min:.3g}, {self.x_max:.3g}], y in [{self.y_min:.3g}, {self.y_max:.3g}]"

    def clip(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return np.array(
            [
                np.clip(xy[0], self.x_min + margin, self.x_max - margin),
                np.clip(xy[1], self.y_min + margin, self.y_max - margin),
            ]
        )

    def shrink(self, margin: float) -> Region:
        return Region(self.x_min + margin, self.x_max - margin, self.y_min + margin, self.y_max - margin)

    def corners(self) -> np.ndarray:
        return np.array(
            [
                [self.x_min, self.y_min],
                [self.x_min, self.y_max],
                [self.x_max, self.y_max],
                [self.x_max, self.y_min],
            ]
        )


TABLE_REGION = Region(x_min=-TABLE_HALF_X, x_max=TABLE_HALF_X, y_min=-TABLE_HALF_Y, y_max=TABLE_HALF_Y)
