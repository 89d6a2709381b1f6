"""The one progress display of the package's long loops (collection, training): a tqdm bar on a
terminal, plain lines otherwise.

A log file or a pipe gets whole lines it can keep (no carriage returns, no escape codes), one every
`every` steps and one at the end; a person at a terminal gets one bar that redraws in place. Callers
format their own text (episodes and pushes, steps and losses) and say how far they are:

    display = ProgressDisplay(total=100, every=10)   # stream: sys.stderr by default
    display.update(7, "7/100 episodes, 31 pushes")   # the bar on a terminal; a line at 10, 20, ... otherwise
    display.note("val loss 0.12")                    # always a line of its own (above the bar on a terminal)
    display.close()

Only tqdm is imported, so any module may use this one.
"""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm

__all__ = ["ProgressDisplay", "is_terminal"]


def is_terminal(stream: TextIO) -> bool:
    """Whether `stream` is an interactive terminal (a file, a pipe or a StringIO is not)."""
    return bool(getattr(stream, "isatty", lambda: False)())


class _Bar(tqdm):
    """tqdm without its monitor thread: nothing left running in processes that fork workers."""

    monitor_interval = 0


class ProgressDisplay:
    """Progress through `total` steps on `stream`; `enabled=False` shows nothing (e.g. ranks other than 0)."""

    def __init__(
        self, total: int, stream: TextIO | None = None, *, every: int = 1, enabled: bool = True, bar_width: int = 24
    ) -> None:
        self.total = total
        self.stream = stream or sys.stderr
        self.every = max(1, every)
        self.enabled = enabled
        self.tty = enabled and is_terminal(self.stream)
        self.bar_width = bar_width
        self._bar: tqdm | None = None

    def draw(self, position: int, text: str) -> None:
        """On a terminal, the bar at `position` with `text` beside it; on other streams nothing (they get
        lines from `update`)."""
        if not self.tty:
            return
        if self._bar is None:  # made on first use: a display that never draws writes nothing
            self._bar = _Bar(
                total=self.total,
                initial=position,
                desc=text,
                file=self.stream,
                ascii="-#",
                leave=True,
                bar_format=f"[{{bar:{self.bar_width}}}] {{desc}}",
                dynamic_ncols=True,
                mininterval=0,
            )
            return
        self._bar.n = position
        self._bar.set_description_str(text, refresh=True)

    def update(self, position: int, text: str, line: str | None = None) -> None:
        """At step `position`: on a terminal the bar with `text`; otherwise `line` (default: `text`) as a
        line of its own when `position` is a multiple of `every` or the last step."""
        if self.tty:
            self.draw(position, text)
        elif self.enabled and (position % self.every == 0 or position >= self.total):
            print(text if line is None else line, file=self.stream, flush=True)

    def note(self, text: str) -> None:
        """`text` as a line of its own on any stream (on a terminal above the bar, which stays)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
            self.stream.flush()
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar's line on a terminal (plain streams are complete already)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
