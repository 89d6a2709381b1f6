"""Matplotlib figures drawn off-screen (Agg canvas, object API: no pyplot, the caller's backend untouched)
and saved atomically, so that a viewer never sees half a PNG."""

from __future__ import annotations

import io
from pathlib import Path

from kinet_manip.runfolder import atomic_write


def new_figure(width: float, height: float, layout: str | None = "constrained"):
    """A Figure of width x height inches at 100 dpi, on its own Agg canvas. layout None leaves the
    spacing to the caller: constrained layout measures every label, about 1 s for a grid of 24 axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, out_png: Path) -> Path:
    """Write `fig` to `out_png` atomically (runfolder.atomic_write); returns `out_png`."""
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return atomic_write(out_png, buffer.getvalue())
