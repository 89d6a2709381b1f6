"""Where a push may start, judged from images as a robot judges it.

The robot knows its table: an image of it bare (PushWorld.table_image, the objects parked off the table,
as a robot photographs its empty workspace). In the current image, a pixel whose colour differs from the
bare table's by more than `threshold` is occupied. The robot knows its own gripper: the footprint of the
parts that come lower than its arena's objects can stand when it pushes (Pusher.footprint). A push may
start only where that footprint, placed at the start on the table and seen through the camera, covers no
occupied pixel, so that the fingers come down on the table and not on an object; where the footprint
lies beyond the image, it is read at the image's border pixel nearest it, so an object cut off by the
border is taken to go on beyond it. Nothing here reads the objects' poses or shapes; where the image
misleads, the arm still feels its way down (control/pusher.py), and the spot where it felt something is
remembered (`remember_touch`): no push starts there again while the image around it stays as it was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull

from kinet_manip.data.camera import PinholeCamera
from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.errors import ConfigError

THRESHOLD = 24  # of 255: the largest channel difference from the bare table that still counts as table
MARGIN_M = 0.01  # kept around the footprint: the arm's tracking on the way down, and an object's top seen from an angle
ON_OBJECT_PX = 1.5  # a keypoint this close to an occupied pixel lies on an object: keypoints sit on edges too
COLOUR_RADIUS_PX = 3  # the window around a keypoint whose occupied pixels give its colour
GRID = (7, 3)  # points across the footprint's x and y that are looked up in the image
MIN_REGION_PX = 4  # an occupied region smaller than this is noise, not an object


@dataclass(frozen=True)
class Regions:
    """An image's objects as connected occupied pixels (FreeSpace.regions): labels (H, W), 0 for table and
    r + 1 for region r; per region its centre (R, 2) px (u, v; the centre of the smallest rectangle that
    holds it), area (R,) px and median colour (R, 3) in [0, 1]."""

    labels: np.ndarray
    centres: np.ndarray
    areas: np.ndarray
    colours: np.ndarray


class FreeSpace:
    """Occupied pixels of an image against the bare table's image, and a start check for pushes.

    table_image: (H, W, 3) uint8, the bare table through `camera`; footprint: (2,) half extents (x, y) in
    metres of the gripper's low parts, axis-aligned in the world as the arm holds it while pushing."""

    def __init__(
        self,
        table_image: np.ndarray,
        camera: PinholeCamera,
        footprint: np.ndarray,
        threshold: int = THRESHOLD,
        margin: float = MARGIN_M,
    ) -> None:
        table = np.asarray(table_image)
        if table.ndim != 3 or table.shape[2] != 3:
            raise ConfigError(f"the table image must be (H, W, 3), got shape {table.shape}")
        half = np.asarray(footprint, dtype=float).reshape(2) + margin
        if not np.all(np.isfinite(half)) or np.any(half <= 0):
            raise ConfigError(f"footprint must be two positive half extents (m), got {np.asarray(footprint).tolist()}")
        self.table = table.astype(np.int16)
        self.camera = camera
        self.threshold = int(threshold)
        self.half = half
        self._touched: list[
            tuple[np.ndarray, np.ndarray, np.ndarray]
        ] = []  # (xy on the table, window pixels, occupied there)
        gx, gy = np.meshgrid(np.linspace(-half[0], half[0], GRID[0]), np.linspace(-half[1], half[1], GRID[1]))
        self._offsets = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)  # (P, 3) m

    def occupied(self, image: np.ndarray) -> np.ndarray:
        """(H, W) bool: pixels whose colour is not the bare table's."""
        image = np.asarray(image)
        if image.shape != self.table.shape:
            raise ConfigError(f"image of shape {image.shape} against a table image of shape {self.table.shape}")
        return np.abs(image.astype(np.int16) - self.table).max(axis=2) > self.threshold

    def object_pixels(self, image: np.ndarray) -> np.ndarray:
        """(P, 2) the (u, v) pixels of `image` where something other than the bare table shows."""
        v, u = np.nonzero(self.occupied(image))
        return np.stack([u, v], axis=1).astype(float)

    def on_objects(self, image: np.ndarray, points_px: np.ndarray, within: float = ON_OBJECT_PX) -> np.ndarray:
        """(P,) bool: which points (P, 2) pixels (u, v) lie within `within` px of an occupied pixel of `image`."""
        occupied = self.occupied(image)
        if not occupied.any():
            return np.zeros(len(points_px), dtype=bool)
        return (
            _at(ndimage.distance_transform_edt(~occupied), np.asarray(points_px, dtype=float).reshape(-1, 2)) <= within
        )

    def colours(self, image: np.ndarray, points_px: np.ndarray, radius: int = COLOUR_RADIUS_PX) -> np.ndarray:
        """(P, 3) in [0, 1]: the median colour of the occupied pixels of `image` within a square of `radius`
        px around each point (P, 2) pixels (u, v): the colour of what a keypoint sits on, not of the table
        beside it (keypoints sit on edges). Zero for a point with no occupied pixel near it."""
        image = np.asarray(image)
        occupied = self.occupied(image)
        h, w = occupied.shape
        out = np.zeros((len(points_px), 3))
        for i, (u, v) in enumerate(np.rint(np.asarray(points_px, dtype=float).reshape(-1, 2)).astype(int)):
            window = (
                slice(max(0, v - radius), max(0, v + radius + 1)),
                slice(max(0, u - radius), max(0, u + radius + 1)),
            )
            mask = occupied[window]
            if mask.any():
                out[i] = np.median(image[window][mask], axis=0)
        return out / 255.0

    def regions(self, image: np.ndarray) -> Regions:
        """The objects as the image shows them: its 8-connected regions of occupied pixels of at least
        MIN_REGION_PX pixels, each with its centre, area and median colour. Two touching objects are one
        region; nothing here reads a pose."""
        image = np.asarray(image)
        labels, n = ndimage.label(self.occupied(image), structure=np.ones((3, 3), dtype=bool))
        index = np.arange(1, n + 1)
        areas = np.asarray(ndimage.sum_labels(np.ones(labels.shape), labels, index)).reshape(-1)
        keep = index[areas >= MIN_REGION_PX]
        relabel = np.zeros(n + 1, dtype=int)
        relabel[keep] = np.arange(1, len(keep) + 1)
        labels = relabel[labels]
        centres = np.zeros((len(keep), 2))
        colours = np.zeros((len(keep), 3))
        for r in range(len(keep)):
            v, u = np.nonzero(labels == r + 1)
            centres[r] = _rect_centre(np.stack([u, v], axis=1).astype(float))
            colours[r] = np.median(image[v, u], axis=0) / 255.0
        return Regions(labels, centres, areas[keep - 1], colours)

    def starts_free(self, occupied: np.ndarray, pushes: np.ndarray, touched: np.ndarray | None = None) -> np.ndarray:
        """(M,) bool: whether the footprint at each push's start (pushes (M, 4) pixels) covers no occupied
        pixel, and the start lies outside the footprint placed at every table point of `touched` (T, 2) m.
        A footprint point beyond the image reads the border pixel nearest it: what the border shows is
        taken to go on beyond the view, so a start behind an object cut off by the border is not free."""
        pushes = np.asarray(pushes, dtype=float).reshape(-1, 4)
        starts = self.camera.pixel_to_plane(pushes[:, :2], TABLE_TOP_Z)  # (M, 3); NaN where a ray misses
        px = self.camera.project(starts[:, None, :] + self._offsets[None])  # (M, P, 2)
        finite = np.all(np.isfinite(px), axis=(1, 2))
        px = np.nan_to_num(px)
        free = finite & ~_at(occupied, px).any(axis=1)
        if touched is not None and len(touched):
            near = np.all(np.abs(starts[:, None, :2] - np.asarray(touched)[None]) <= self.half, axis=2).any(axis=1)
            free &= ~near
        return free

    def remember_touch(self, image: np.ndarray, push: np.ndarray) -> None:
        """The arm met something on its way down at the start of `push` (4,) pixels in `image`: pushes
        that start within the footprint of that spot are refused while the occupied pixels around it
        (the footprint's pixels, one footprint out) stay as they are in `image`."""
        start = self.camera.pixel_to_plane(np.asarray(push, dtype=float)[:2], TABLE_TOP_Z)
        if not np.all(np.isfinite(start)):
            return
        window = np.rint(self.camera.project(start[None] + 2 * self._offsets)).astype(int)
        h, w = self.table.shape[:2]
        u0, v0 = np.clip(window.min(axis=0), 0, [w - 1, h - 1])
        u1, v1 = np.clip(window.max(axis=0), 0, [w - 1, h - 1])
        box = np.array([v0, v1 + 1, u0, u1 + 1])
        occupied = self.occupied(image)
        self._touched.append((start[:2], box, occupied[box[0] : box[1], box[2] : box[3]].copy()))

    def touched(self, occupied: np.ndarray) -> np.ndarray:
        """(T, 2) m: the remembered touch spots whose surroundings in `occupied` (H, W) have not changed;
        the others are forgotten (something moved there)."""
        self._touched = [
            (xy, b, seen) for xy, b, seen in self._touched if np.array_equal(occupied[b[0] : b[1], b[2] : b[3]], seen)
        ]
        return np.array([xy for xy, _, _ in self._touched]).reshape(-1, 2)

    def check(
        self, image: np.ndarray, valid: Callable[[np.ndarray], np.ndarray] | None = None
    ) -> Callable[[np.ndarray], np.ndarray]:
        """A sampler `valid` check for pushes (M, 4) pixels in `image`: the start is free, away from the
        spots the arm touched (`remember_touch`), and `valid` holds."""
        occupied = self.occupied(image)
        touched = self.touched(occupied)

        def free(pushes: np.ndarray) -> np.ndarray:
            ok = self.starts_free(occupied, pushes, touched)
            return ok if valid is None else ok & np.asarray(valid(pushes), dtype=bool)

        return free


def _rect_centre(pixels: np.ndarray) -> np.ndarray:
    """(2,) the centre of the smallest rectangle, at any angle, that holds the pixels (P, 2) (u, v): where
    an asymmetric object is, whichever way it is turned (its pixel centroid moves with the turn; notes,
    section 33). Rotating calipers over the hull of the pixels' corners."""
    corners = np.concatenate([pixels + d for d in ((-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5))])
    hull = corners[ConvexHull(corners).vertices]
    edges = np.roll(hull, -1, axis=0) - hull
    along = edges / np.linalg.norm(edges, axis=1, keepdims=True)  # (E, 2) each edge's direction
    across = np.stack([-along[:, 1], along[:, 0]], axis=1)
    a, b = along @ hull.T, across @ hull.T  # (E, V) the hull in each edge's frame
    best = np.argmin((a.max(axis=1) - a.min(axis=1)) * (b.max(axis=1) - b.min(axis=1)))
    mid_a = (a[best].max() + a[best].min()) / 2
    mid_b = (b[best].max() + b[best].min()) / 2
    return mid_a * along[best] + mid_b * across[best]


def finger_path(pushes: np.ndarray, points: int) -> np.ndarray:
    """(M, points, 2) px: evenly spaced points from start to end of each push (M, 4) px, both ends included."""
    t = np.linspace(0.0, 1.0, points)[None, :, None]
    return pushes[:, None, :2] + t * (pushes[:, None, 2:] - pushes[:, None, :2])


def _at(grid: np.ndarray, px: np.ndarray) -> np.ndarray:
    """The values of `grid` (H, W) at pixels px (..., 2) (u, v), rounded to the nearest and clamped inside."""
    h, w = grid.shape
    u = np.clip(np.rint(px[..., 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(px[..., 1]).astype(int), 0, h - 1)
    return grid[v, u]
