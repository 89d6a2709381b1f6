"""Objects the image shows at their goal, which a planner leaves alone.

A keypoint score asks for every keypoint's goal place, so for an object's orientation as much as for its
place: an object brought to its goal but turned is pushed on and often away again (docs/notes, "settled
objects"). The task asks for places. So each region of occupied pixels of the current image (an object,
FreeSpace.regions) is paired by colour with a region of the goal image; a pair that looks alike, is about
as large, and has its centre within `tolerance` px is settled. A planner then draws only pushes whose
finger path keeps `clearance` px away from settled regions, and when every object is settled it pushes
nothing. Only the images and the bare table are read; touching objects merge into one region that pairs
with no goal region, and are not settled.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

from kinet_manip.planning.free_space import Regions, _at, finger_path

TOLERANCE_PX = 1.0  # centres this close (px at 64 px, 7 mm on the table in the top view) are at the goal
CLEARANCE_PX = 2.0  # a push's path keeps this far from a settled region: about the closed gripper's half width
SAME_COLOUR = 0.15  # RGB distance (channels in [0, 1]) below which a region and a goal region look alike
SAME_AREA = 0.7  # ... and the least ratio of the smaller area to the larger
PATH_POINTS = 9  # points along a push's path that are looked up


@dataclass
class Settled:
    """mask: (H, W) bool, the pixels of the settled regions; every: whether each region of the image and of
    the goal belongs to a settled pair (nothing is left to do)."""

    mask: np.ndarray
    every: bool

    @cached_property
    def _distance(self) -> np.ndarray:
        """(H, W) px from each pixel to the nearest settled one."""
        return ndimage.distance_transform_edt(~self.mask)

    def keeps_clear(self, pushes: np.ndarray, clearance: float) -> np.ndarray:
        """(M,) bool: whether the finger's path from start to end of each push (M, 4) px stays more than
        `clearance` px from every settled pixel."""
        pushes = np.asarray(pushes, dtype=float).reshape(-1, 4)
        if not self.mask.any():
            return np.ones(len(pushes), dtype=bool)
        return (_at(self._distance, finger_path(pushes, PATH_POINTS)) > clearance).all(axis=1)


def settled(now: Regions, goal: Regions, tolerance: float = TOLERANCE_PX) -> Settled:
    """Which regions of the current image `now` sit at their goal region in `goal` (module docstring)."""
    if not len(now.areas) or not len(goal.areas):
        return Settled(np.zeros(now.labels.shape, dtype=bool), False)
    colour = np.linalg.norm(now.colours[:, None] - goal.colours[None], axis=-1)
    rows, columns = linear_sum_assignment(colour)
    small = np.minimum(now.areas[rows], goal.areas[columns])
    large = np.maximum(now.areas[rows], goal.areas[columns])
    near = np.linalg.norm(now.centres[rows] - goal.centres[columns], axis=-1) <= tolerance
    at_goal = rows[(colour[rows, columns] <= SAME_COLOUR) & (small >= SAME_AREA * large) & near]
    every = len(at_goal) == len(now.areas) == len(goal.areas)
    return Settled(np.isin(now.labels, at_goal + 1), every)
