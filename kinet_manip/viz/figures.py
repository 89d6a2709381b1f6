"""Matplotlib figures drawn off-screen (Agg canvas, object API: no pyplot, the caller's backend untouched)
and saved atomically, so that a viewer never sees half a PNG."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def new_figure(width: float, height: float):
    """A constrained-layout Figure of width x height inches at 100 dpi, on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, out_png: Path) -> Path:
    """Write `fig` to `out_png` through a temporary name and os.replace; returns `out_png`."""
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_png.with_name(f".{out_png.name}.tmp-{os.getpid()}")
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, out_png)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return out_png
