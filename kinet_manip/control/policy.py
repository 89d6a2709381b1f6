"""The random-push policy used for data collection.

Choose an object, start behind it (outside its footprint), push through (near) its centre with
some direction noise, 4-15 cm long, shortened so the pushed object stays inside the push region;
a start that would land on another object is drawn again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinet_manip.control.pusher import Push
from kinet_manip.data.table import Region
from kinet_manip.sim.objects import ObjectSpec
from kinet_manip.sim.workspace import PUSH_REGION

PUSHER_RADIUS = 0.02  # m: half the closed gripper's width, plus a little


@dataclass(frozen=True)
class RandomPushPolicy:
    """Random pushes through objects; every parameter is a length in metres or an angle in degrees."""

    min_length: float = 0.04
    max_length: float = 0.15
    direction_noise_deg: float = 10.0
    start_gap: float = 0.015  # between the object's footprint and the pusher at the start
    region: Region = PUSH_REGION
    max_tries: int = 50

    def _room(self, point: np.ndarray, direction: np.ndarray) -> float:
        """How far one can go from `point` along `direction` before leaving the region."""
        r = self.region
        limits = []
        for p, d, lo, hi in ((point[0], direction[0], r.x_min, r.x_max), (point[1], direction[1], r.y_min, r.y_max)):
            if d > 1e-12:
                limits.append((hi - p) / d)
            elif d < -1e-12:
                limits.append((lo - p) / d)
        return float(min(limits)) if limits else np.inf

    def sample(self, rng: np.random.Generator, objects: list[ObjectSpec], poses: np.ndarray) -> Push:
        """A push for the scene whose objects are `objects` at `poses` (N, 7)."""
        centres = poses[:, :2]
        radii = np.array([spec.footprint_radius for spec in objects])
        for _ in range(self.max_tries):
            i = int(rng.integers(len(objects)))
            heading = rng.uniform(-np.pi, np.pi)
            direction = np.array([np.cos(heading), np.sin(heading)])
            start = centres[i] - direction * (radii[i] + PUSHER_RADIUS + self.start_gap)
            if not self.region.contains(start):
                continue
            others = np.delete(np.arange(len(objects)), i)
            if np.any(np.linalg.norm(centres[others] - start, axis=1) < radii[others] + PUSHER_RADIUS):
                continue
            heading += np.deg2rad(rng.normal(0.0, self.direction_noise_deg))
            direction = np.array([np.cos(heading), np.sin(heading)])
            # Stop early enough that the pushed object ends inside the region (and the views).
            reach = self._room(start, direction) - radii[i] - PUSHER_RADIUS
            length = min(rng.uniform(self.min_length, self.max_length), reach)
            if length < self.min_length / 2:
                continue
            return Push(start=start, end=start + direction * length)
        # Every object is hemmed in: push from a random free point of the region instead.
        start = rng.uniform([self.region.x_min, self.region.y_min], [self.region.x_max, self.region.y_max])
        heading = rng.uniform(-np.pi, np.pi)
        end = self.region.clip(start + np.array([np.cos(heading), np.sin(heading)]) * self.min_length)
        return Push(start=start, end=end)
