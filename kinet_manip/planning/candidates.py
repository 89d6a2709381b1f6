"""Candidate pushes in image space, drawn the same way for every planner.

A candidate starts a little behind an anchor point (a detected keypoint) and runs through it in a
random direction, as GraphMPC samples them (the paper: start near a keypoint, random
direction and length); a quarter of them pass through a random image point instead. Lengths and
gaps default to the collection policy's, in pixels of a 64 px top view (4-15 cm pushes are 3.5-16 px
there, measured on logs/blocks3k), and scale with the image size.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.errors import ConfigError
from kinet_manip.sim.workspace import PUSH_REGION, START_REGION

MAX_ROUNDS = 8  # draws of 2n before the sampler fills up with copies of the ones that passed


@dataclass(frozen=True)
class PushSampler:
    """Pushes (u0, v0, u1, v1) in pixels of an image_size x image_size view."""

    image_size: int = 64
    min_length: float = 4.0  # px at 64 px
    max_length: float = 16.0
    min_gap: float = 4.0  # px behind the anchor where the pusher starts: keypoints sit on edges and corners,
    max_gap: float = 9.0  # and the closed gripper (2 cm, about 2 px) must clear the block it pushes
    explore: float = 0.25  # share of candidates through a uniformly drawn image point instead of a keypoint,
    # so that an object the detector missed can still be pushed (and the oracle and random planners, which
    # share this sampler, are not limited by the model's keypoints)

    def __post_init__(self) -> None:
        if not 0 < self.min_length <= self.max_length:
            raise ConfigError(
                f"min_length and max_length must satisfy 0 < min <= max, got {self.min_length}, {self.max_length}"
            )
        if not 0.0 <= self.explore <= 1.0:
            raise ConfigError(f"explore must be a share in [0, 1], got {self.explore}")
        if not 0 <= self.min_gap <= self.max_gap:
            raise ConfigError(f"min_gap and max_gap must satisfy 0 <= min <= max, got {self.min_gap}, {self.max_gap}")

    @property
    def scale(self) -> float:
        return self.image_size / 64.0

    def sample(
        self,
        rng: np.random.Generator,
        anchors: np.ndarray,
        n: int,
        valid: Callable[[np.ndarray], np.ndarray] | None = None,
        explore_points: np.ndarray | None = None,
    ) -> np.ndarray:
        """(n, 4) pushes through anchors (A, 2) pixels, each anchor equally likely; ends inside the image,
        starts within `max_gap` of it (behind an object at the image's edge).
        explore_points: (P, 2) pixels the exploring share passes through, e.g. where the image shows
        something other than the table (FreeSpace.object_pixels); None or empty: anywhere in the image.
        valid: (M, 4) -> (M,) bool, e.g. both ends inside the arm's push region and a free start; candidates
        it refuses are drawn again (MAX_ROUNDS rounds), so that every planner spends its budget on feasible
        pushes. If fewer than n pass, the passing ones repeat; if none does, the draws go unchecked."""
        if n < 1:
            raise ConfigError(f"candidates must be a positive integer, got {n}")
        if valid is None:
            return self._draw(rng, anchors, n, explore_points)
        kept = np.zeros((0, 4))
        for _ in range(MAX_ROUNDS):
            draw = self._draw(rng, anchors, 2 * n, explore_points)
            kept = np.concatenate([kept, draw[np.asarray(valid(draw), dtype=bool)]])[:n]
            if len(kept) == n:
                return kept
        if len(kept) == 0:
            return self._draw(rng, anchors, n, explore_points)
        return kept[np.arange(n) % len(kept)]

    def _draw(
        self, rng: np.random.Generator, anchors: np.ndarray, n: int, explore_points: np.ndarray | None = None
    ) -> np.ndarray:
        anchors = np.asarray(anchors, dtype=float).reshape(-1, 2)
        if len(anchors) == 0:
            anchors = rng.uniform(0, self.image_size - 1, size=(1, 2))
        pick = anchors[rng.integers(len(anchors), size=n)]
        wander = rng.random(n) < self.explore
        k = int(wander.sum())
        if explore_points is not None and len(explore_points):
            points = np.asarray(explore_points, dtype=float).reshape(-1, 2)
            pick[wander] = points[rng.integers(len(points), size=k)] + rng.uniform(-0.5, 0.5, size=(k, 2))
        else:
            pick[wander] = rng.uniform(0, self.image_size - 1, size=(k, 2))
        heading = rng.uniform(-np.pi, np.pi, size=n)
        direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        gap = rng.uniform(self.min_gap, self.max_gap, size=(n, 1)) * self.scale
        length = rng.uniform(self.min_length, self.max_length, size=(n, 1)) * self.scale
        start = pick - gap * direction
        end = start + length * direction
        return self.clip(np.concatenate([start, end], axis=1))

    def in_region(self, camera, region, start_region=None) -> Callable[[np.ndarray], np.ndarray]:
        """A `valid` check: a push's end, mapped through `camera` (data.camera.PinholeCamera) onto the table
        plane (z = TABLE_TOP_Z), lies inside `region` (data.table.Region) and its start inside
        `start_region` (default: `region`); a ray that misses the plane fails."""
        starts = region if start_region is None else start_region

        def valid(pushes: np.ndarray) -> np.ndarray:
            points = camera.pixel_to_plane(np.asarray(pushes, dtype=float).reshape(-1, 2, 2), TABLE_TOP_Z)
            return starts.inside(points[:, 0, :2]) & region.inside(points[:, 1, :2])

        return valid

    def in_workspace(self, camera) -> Callable[[np.ndarray], np.ndarray]:
        """The planners' region check, the image-space twin of `Pusher.check`'s: a push starts inside
        sim/workspace.START_REGION and ends inside PUSH_REGION."""
        return self.in_region(camera, PUSH_REGION, START_REGION)

    def clip(self, pushes: np.ndarray) -> np.ndarray:
        """Pushes whose ends are moved inside the image (pixel centres 0 .. image_size - 1) and starts
        within `max_gap` px of it: a push starts behind what it moves, which may lie at the image's edge."""
        pushes = np.asarray(pushes, dtype=float)
        beyond = self.max_gap * self.scale
        starts = np.clip(pushes[..., :2], -beyond, self.image_size - 1.0 + beyond)
        return np.concatenate([starts, np.clip(pushes[..., 2:], 0.0, self.image_size - 1.0)], axis=-1)
