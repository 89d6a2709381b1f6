"""Objects as the camera shows them: connected regions of pixels that are not the bare table.

The planner knows its table's image (planning/free_space.py), so what differs from it is an object.
Each 8-connected region of occupied pixels is one object: its centroid (sub-pixel, the mean of its
pixels), its mean colour (what it looks like) and its size. Keypoints are grouped into the object they
lie on, and a current object is paired with the goal object that looks most like it. Objects that touch
show as one region; nothing here reads the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

MIN_PIXELS = 3  # smaller regions are render noise at an object's edge, not objects
ATTACH_PX = 1.5  # a keypoint this close to a region (px) belongs to it: keypoints sit on edges too
# The pairing's cost per pixel of centroid distance, beside a colour distance in [0, sqrt(3)] (RGB in
# [0, 1]): colour decides which object is which, position breaks ties between look-alikes.
POSITION_WEIGHT = 0.002


@dataclass(frozen=True)
class ImageObjects:
    """The objects of one image: labels (H, W) int, 0 for table, i + 1 for object i; centroids (N, 2)
    pixels (u, v); colours (N, 3) mean RGB in [0, 1]; sizes (N,) pixel counts."""

    labels: np.ndarray
    centroids: np.ndarray
    colours: np.ndarray
    sizes: np.ndarray

    def __len__(self) -> int:
        return len(self.sizes)

    def owners(self, keypoints_px: np.ndarray) -> np.ndarray:
        """(K,) the object each keypoint (K, 2) pixels lies on or within ATTACH_PX of, -1 for none."""
        h, w = self.labels.shape
        owners = np.full(len(keypoints_px), -1, dtype=int)
        if not len(self):
            return owners
        distance, (iv, iu) = ndimage.distance_transform_edt(self.labels == 0, return_indices=True)
        for k, (u, v) in enumerate(np.asarray(keypoints_px, dtype=float)):
            ui, vi = int(np.clip(np.rint(u), 0, w - 1)), int(np.clip(np.rint(v), 0, h - 1))
            if distance[vi, ui] <= ATTACH_PX:
                owners[k] = self.labels[iv[vi, ui], iu[vi, ui]] - 1
        return owners


def find_objects(image: np.ndarray, occupied: np.ndarray, min_pixels: int = MIN_PIXELS) -> ImageObjects:
    """The objects of `image` (H, W, 3) uint8 given its occupied mask (H, W) bool."""
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3), dtype=int))
    index = np.arange(1, n + 1)
    sizes = np.asarray(ndimage.sum_labels(np.ones_like(labels), labels, index), dtype=int) if n else np.zeros(0, int)
    keep = index[sizes >= min_pixels]
    relabel = np.zeros(n + 1, dtype=int)
    relabel[keep] = np.arange(1, len(keep) + 1)
    labels = relabel[labels]
    if not len(keep):
        return ImageObjects(labels, np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, int))
    index = np.arange(1, len(keep) + 1)
    v, u = np.indices(labels.shape)
    centroids = np.stack([ndimage.mean(u, labels, index), ndimage.mean(v, labels, index)], axis=1)
    rgb = np.asarray(image, dtype=float) / 255.0
    colours = np.stack([ndimage.mean(rgb[..., c], labels, index) for c in range(3)], axis=1)
    return ImageObjects(labels, centroids, colours, sizes[keep - 1])


def pair(current: ImageObjects, goal: ImageObjects) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns): current object rows[i] is goal object columns[i], by the assignment that
    minimises colour distance plus POSITION_WEIGHT times centroid distance (px). When the counts
    differ (objects that touch in one image), the surplus stays unpaired."""
    if not len(current) or not len(goal):
        return np.zeros(0, int), np.zeros(0, int)
    colour = np.linalg.norm(current.colours[:, None] - goal.colours[None], axis=-1)
    position = np.linalg.norm(current.centroids[:, None] - goal.centroids[None], axis=-1)
    return linear_sum_assignment(colour + POSITION_WEIGHT * position)
