"""Loss curves of a training run, drawn from its metrics.jsonl into one PNG.

    plot_curves(run / "metrics.jsonl", run / "curves.png")

Each line of the file is a JSON object with ``split`` ("train", "val", ...), ``step`` and any numeric fields
("loss", "rec", "fwd", "kp_forward_px", "coverage", ...); each numeric field gets its own subplot. Draws with
matplotlib's Agg canvas through the object API (no pyplot, no display, the caller's backend untouched).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from kinet_manip.errors import KinetError

__all__ = ["NOT_PLOTTED", "plot_curves", "read_metrics"]

# Fields that are bookkeeping, not curves.
NOT_PLOTTED = frozenset(
    {
        "split",
        "step",
        "epoch",
        "time",
        "timestamp",
        "wall_s",
        "elapsed_s",
        # sample counts of the validation metrics (learn/metrics.py), constant over a run
        "frames",
        "coverage_frames",
        "samples",
        "objects",
        "pushed_objects",
        "forward_keypoints",
        "effective_batch",
    }
)

Series = dict[str, dict[str, dict[int, float]]]  # field -> split -> step -> value


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def read_metrics(metrics_jsonl: Path) -> Series:
    """The numeric fields of a metrics file as field -> split -> {step: value}.

    Null, string, bool and non-finite values are skipped. When a (split, step) appears twice (a run resumed
    from an older checkpoint logs those steps again) the later line wins. A malformed last line is ignored
    (the writer was killed mid-line); a malformed earlier line raises KinetError naming file and line.
    """
    path = Path(metrics_jsonl)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise KinetError(f"{path}: cannot read the metrics file ({e})") from e
    numbered = [(i + 1, line) for i, line in enumerate(lines) if line.strip()]
    series: Series = {}
    for k, (lineno, line) in enumerate(numbered):
        try:
            row = json.loads(line)
            problem = None if isinstance(row, dict) else f"a JSON {type(row).__name__}, not an object"
        except ValueError as e:
            problem = str(e)
        if problem is not None:
            if k == len(numbered) - 1:
                break
            raise KinetError(f"{path}:{lineno}: not a metrics row ({problem})")
        step = row.get("step")
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not math.isfinite(step):
            continue
        split = str(row.get("split", "train"))
        for field, value in row.items():
            v = _number(value)
            if field in NOT_PLOTTED or v is None:
                continue
            series.setdefault(field, {}).setdefault(split, {})[int(step)] = v
    return series


def plot_curves(metrics_jsonl: Path, out_png: Path) -> Path:
    """Draw every numeric field of ``metrics_jsonl`` against step into ``out_png``; returns ``out_png``.

    One subplot per field: train as a line, val (and any other split) as markers joined by a line; log y when
    every value is > 0 and they span more than two decades. Written atomically (temp name, then os.replace), so
    a viewer never sees half a PNG. KinetError naming the file when it holds no numeric rows.
    """
    from matplotlib.ticker import MaxNLocator

    from kinet_manip.figures import new_figure, save_png

    metrics_jsonl, out_png = Path(metrics_jsonl), Path(out_png)
    series = read_metrics(metrics_jsonl)
    if not series:
        raise KinetError(
            f'{metrics_jsonl}: no numeric metrics rows to plot (need lines like {{"split", "step", "loss"}})'
        )

    fields = list(series)
    splits = sorted({s for f in series.values() for s in f}, key=lambda s: (s != "train", s != "val", s))
    colour = {s: f"C{i % 10}" for i, s in enumerate(splits)}  # one colour per split in every subplot
    ncols = min(3, len(fields))
    nrows = math.ceil(len(fields) / ncols)
    height = 3.2 * nrows + 0.4  # inches: a row of axes each, and a header line for the title and the legend
    fig = new_figure(4.8 * ncols, height, layout=None)  # a fixed grid: drawn in a third of the time
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.5 / height, top=1 - 0.8 / height, hspace=0.5, wspace=0.25)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, field in zip(axes, fields):
        values: list[float] = []
        for split in (s for s in splits if s in series[field]):
            points = sorted(series[field][split].items())
            steps, ys = [p[0] for p in points], [p[1] for p in points]
            values += ys
            if split == "train":
                ax.plot(steps, ys, color=colour[split], linewidth=1.0, label=split)
            else:
                ax.plot(steps, ys, color=colour[split], marker="o", markersize=3.5, linewidth=1.0, label=split)
        if values and min(values) > 0 and max(values) / min(values) > 100:
            ax.set_yscale("log")
        ax.set_title(field)
        ax.set_xlabel("step")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, alpha=0.3)
    for ax in axes[len(fields) :]:
        ax.set_visible(False)
    fig.suptitle(metrics_jsonl.parent.name or str(metrics_jsonl), x=0.02, y=1 - 0.1 / height, ha="left", va="top")
    handles = {line.get_label(): line for ax in axes for line in ax.get_lines()}
    fig.legend(
        list(handles.values()),
        list(handles),
        loc="upper right",
        bbox_to_anchor=(0.98, 1 - 0.05 / height),
        ncols=len(handles),
    )

    return save_png(fig, out_png)
