"""Collection progress: what a run has done (episodes, pushes, rate, ETA), shown through the package's one
progress display (kinet_manip.progress: a bar on a terminal, one plain line per episode otherwise)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from kinet_manip.collection.episode import EpisodeStats
from kinet_manip.progress import ProgressDisplay


def _clock(seconds: float) -> str:
    seconds = int(max(0.0, seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


class Progress:
    """Counts finished episodes and pushes; the rate and ETA come from this run's episodes only."""

    def __init__(
        self, total: int, already_done: int, pushes_per_episode: int, stream: TextIO | None = None, bar_width: int = 24
    ) -> None:
        self.total = total
        self.done = already_done
        self.pushes_per_episode = pushes_per_episode
        self.display = ProgressDisplay(total, stream or sys.stderr, bar_width=bar_width)
        self.start = time.perf_counter()
        self.pushes = 0
        self.rejected = 0
        self.finished_here = 0

    @property
    def pushes_per_second(self) -> float:
        elapsed = time.perf_counter() - self.start
        return self.pushes / elapsed if elapsed > 0 else 0.0

    def eta(self) -> float | None:
        if not self.finished_here:
            return None
        elapsed = time.perf_counter() - self.start
        return elapsed / self.finished_here * (self.total - self.done)

    def line(self) -> str:
        eta = self.eta()
        return (
            f"{self.done}/{self.total} episodes, {self.pushes} pushes ({self.rejected} rejected), "
            f"{self.pushes_per_second:.2f} pushes/s, ETA {'?' if eta is None else _clock(eta)}"
        )

    def start_message(self) -> None:
        """The bar before the first episode finishes (a terminal only)."""
        self.display.draw(self.done, self.line())

    def update(self, stats: EpisodeStats) -> None:
        self.done += 1
        self.finished_here += 1
        self.pushes += stats.executed
        self.rejected += stats.attempts - stats.executed
        line = self.line()
        self.display.update(
            self.done, line, f"episode {stats.index:06d}: {stats.executed} pushes, {stats.objects} objects; {line}"
        )

    def close(self) -> None:
        self.display.close()
