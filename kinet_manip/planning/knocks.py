"""Knocks the image shows coming: the objects a push's pushed object will run into.

The model foresees a third to a half of how far an object moves when the pushed one runs into it (docs/notes,
"where the knock is lost"), so a score of its predictions barely charges a push that knocks an object off
its goal or out of reach. The image shows where the objects are (FreeSpace.regions), and that is enough for
a rough geometric knock: the finger's path meets a first region; that region travels on with the finger for
the rest of the push; another region its translated pixels touch is carried along the line from the
pushed region's centre to its own, by the travel left after the touch times the cosine between that line
and the push. Keypoints on a knocked region move at least that far. One hop, no turning, no friction: a
floor on the knock the model leaves out, read from the image alone.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from kinet_manip.planning.free_space import Regions, _at, finger_path

FINGER_PX = 1.5  # the finger's path this close to a region's pixel touches it (the closed gripper's half width)
TOUCH_PX = 2.0  # the pushed region's translated pixels this close to another region's touch it: each region
# loses about half a pixel at its edge to the colour threshold, so two objects in touch show 1-2 px apart
PATH_POINTS = 17  # points along the finger's path that are looked up (1 px apart on the longest push)
SWEEP_POINTS = 9  # steps of the pushed region's travel at which its edge is looked up
EDGE_POINTS = 48  # at most this many of a region's edge pixels are translated
ON_REGION_PX = 1.5  # a keypoint this close to a region's pixel moves with it (keypoints sit on edges too)


class Knocks:
    """The regions of one image, ready to say which of them each candidate push knocks, and how far."""

    def __init__(self, regions: Regions) -> None:
        self.regions = regions
        labels = regions.labels
        count = len(regions.areas)
        self._to = np.stack([ndimage.distance_transform_edt(labels != r + 1) for r in range(count)]) if count else None
        self._edges = []
        for r in range(count):
            mask = labels == r + 1
            v, u = np.nonzero(mask & ~ndimage.binary_erosion(mask))
            edge = np.stack([u, v], axis=1).astype(float)
            step = max(1, int(np.ceil(len(edge) / EDGE_POINTS)))
            self._edges.append(edge[::step])
        # each region's reach from its centre: a region further from a pushed one's way than both reaches
        # together cannot be touched, and is not looked up
        self._radius = np.array(
            [np.linalg.norm(e - c, axis=1).max() + 1.0 for e, c in zip(self._edges, regions.centres)]
        )
        if count:
            distance, (iv, iu) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
            self._nearest = np.where(distance <= ON_REGION_PX, labels[iv, iu], 0)
        else:
            self._nearest = np.zeros(labels.shape, dtype=int)

    def region_of(self, points_px: np.ndarray) -> np.ndarray:
        """(P,) the region index (0-based) each point (P, 2) px sits on, -1 for bare table."""
        return _at(self._nearest, np.asarray(points_px, dtype=float).reshape(-1, 2)) - 1

    def displacements(self, pushes: np.ndarray) -> np.ndarray:
        """(M, R, 2) px: how far each push (M, 4) px knocks each region (zero for the pushed one and those
        it misses)."""
        pushes = np.asarray(pushes, dtype=float).reshape(-1, 4)
        count = len(self.regions.areas)
        out = np.zeros((len(pushes), count, 2))
        if count < 2:
            return out
        t = np.linspace(0.0, 1.0, PATH_POINTS)
        line = pushes[:, 2:] - pushes[:, :2]
        path = finger_path(pushes, PATH_POINTS)  # (M, T, 2)
        near = np.stack([_at(self._to[r], path) for r in range(count)], axis=1) <= FINGER_PX  # (M, R, T)
        first = np.where(near.any(axis=2), near.argmax(axis=2), PATH_POINTS)  # (M, R) first point touching
        pushed = first.argmin(axis=1)
        met = first[np.arange(len(pushes)), pushed] < PATH_POINTS
        for p in range(count):
            rows = np.flatnonzero(met & (pushed == p))
            if len(rows):
                travel = (1.0 - t[first[rows, p]])[:, None] * line[rows]  # (m, 2) the pushed region's way on
                out[rows] = self._carry(p, travel)
        return out

    def _carry(self, p: int, travel: np.ndarray) -> np.ndarray:
        """(m, R, 2) px: how far region p, moved by `travel` (m, 2) px, carries each other region."""
        count = len(self.regions.areas)
        out = np.zeros((len(travel), count, 2))
        sweep = np.linspace(0.0, 1.0, SWEEP_POINTS)
        centre = self.regions.centres[p]
        for q in range(count):
            if q == p:
                continue
            offset = self.regions.centres[q] - centre
            along = np.clip((travel @ offset) / np.maximum((travel**2).sum(axis=1), 1e-9), 0.0, 1.0)
            gap = np.linalg.norm(offset[None] - along[:, None] * travel, axis=1)
            close = np.flatnonzero(gap <= self._radius[p] + self._radius[q] + TOUCH_PX)
            if not len(close):
                continue
            moved = self._edges[p][None, None] + sweep[None, :, None, None] * travel[close, None, None]  # (c, S, E, 2)
            touch = (_at(self._to[q], moved) <= TOUCH_PX).any(axis=2)  # (c, S)
            hit = touch.any(axis=1)
            close, touch = close[hit], touch[hit]
            alpha = sweep[touch.argmax(axis=1)]  # share of the travel done at the touch
            towards = offset[None] - alpha[:, None] * travel[close]  # from p's centre at the touch to q's
            towards /= np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-9)
            amount = np.maximum(((1.0 - alpha)[:, None] * travel[close] * towards).sum(axis=1), 0.0)
            out[close, q] = amount[:, None] * towards
        return out

    def keypoint_knocks(self, pushes: np.ndarray, keypoints_px: np.ndarray) -> np.ndarray:
        """(M, K, 2) px: each push's knock displacement of each keypoint (K, 2) px (its region's; zero for a
        keypoint on bare table, on the pushed region or on one the push misses)."""
        region = self.region_of(keypoints_px)
        knocks = self.displacements(pushes)
        out = np.zeros((len(knocks), len(region), 2))
        on = region >= 0
        out[:, on] = knocks[:, region[on]]
        return out
