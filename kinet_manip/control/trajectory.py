"""Piecewise minimum-jerk end-effector paths through waypoints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def min_jerk(s: np.ndarray) -> np.ndarray:
    """The minimum-jerk blend 10s^3 - 15s^4 + 6s^5 on s in [0, 1] (zero speed at both ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


@dataclass(frozen=True)
class Segment:
    name: str
    start: np.ndarray
    end: np.ndarray
    duration: float


class Trajectory:
    """Straight-line segments traversed one after another with a minimum-jerk time law."""

    def __init__(self, segments: list[Segment]) -> None:
        self.segments = segments
        self.starts = np.cumsum([0.0] + [s.duration for s in segments])

    @property
    def duration(self) -> float:
        return float(self.starts[-1])

    def window(self, name: str) -> tuple[float, float]:
        """Start and end time of the named segment."""
        for seg, t0 in zip(self.segments, self.starts):
            if seg.name == name:
                return float(t0), float(t0 + seg.duration)
        raise KeyError(name)

    def segment_at(self, t: float) -> str:
        k = int(np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.segments) - 1))
        return self.segments[k].name

    def position(self, t: float) -> np.ndarray:
        if t >= self.duration:
            return self.segments[-1].end.copy()
        k = int(max(0, np.searchsorted(self.starts, t, side="right") - 1))
        seg = self.segments[k]
        s = (t - self.starts[k]) / seg.duration
        return seg.start + (seg.end - seg.start) * min_jerk(s)
