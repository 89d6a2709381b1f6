"""Loss curves: a PNG from metrics.jsonl, tolerant of nulls, strings and a cut last line."""

from __future__ import annotations

import json
import math

import pytest
from PIL import Image

from kinet_manip import KinetError
from kinet_manip.learn.curves import plot_curves, read_metrics


def _write_metrics(path, torn_last_line: bool = False):
    lines = []
    for step in range(1, 31):
        lines.append(
            {
                "split": "train",
                "step": step,
                "epoch": step // 10,
                "loss": 10.0 * math.exp(-step / 3),
                "rec": 1.0 / step,
                "fwd": None,
                "note": "warmup" if step < 3 else "ok",
                "lr": 1e-3,
            }
        )
        if step % 5 == 0:
            lines.append(
                {
                    "split": "val",
                    "step": step,
                    "loss": 12.0 * math.exp(-step / 3),
                    "kp_forward_px": 30.0 / step,
                    "coverage": 0.5 + step / 100,
                    "fwd": None,
                }
            )
    text = "\n".join(json.dumps(r) for r in lines) + "\n"
    if torn_last_line:
        text += '{"split": "train", "step": 31, "lo'
    path.write_text(text)
    return path


def test_plot_curves_writes_a_png(tmp_path):
    metrics = _write_metrics(tmp_path / "metrics.jsonl", torn_last_line=True)
    out = plot_curves(metrics, tmp_path / "plots" / "curves.png")
    assert out == tmp_path / "plots" / "curves.png" and out.is_file()
    assert [p.name for p in out.parent.iterdir()] == ["curves.png"]  # no temp file left
    with Image.open(out) as im:
        im.load()
        assert im.format == "PNG"
        w, h = im.size
    assert 600 <= w <= 3000 and 300 <= h <= 3000

    series = read_metrics(metrics)
    assert set(series) == {"loss", "rec", "lr", "kp_forward_px", "coverage"}  # no null, string or bookkeeping field
    assert set(series["loss"]) == {"train", "val"} and len(series["loss"]["train"]) == 30
    assert sorted(series["loss"]["val"]) == [5, 10, 15, 20, 25, 30]


def test_a_resumed_run_overrides_repeated_steps(tmp_path):
    path = tmp_path / "m.jsonl"
    rows = [{"split": "train", "step": s, "loss": 1.0} for s in range(5)] + [{"split": "train", "step": 3, "loss": 2.0}]
    path.write_text("\n".join(json.dumps(r) for r in rows))
    assert read_metrics(path)["loss"]["train"][3] == 2.0
    assert plot_curves(path, tmp_path / "c.png").is_file()


@pytest.mark.parametrize(
    "text",
    ["", "\n\n", '{"split": "train", "step": 1, "note": "x", "fwd": null}\n', '{"split": "train", "loss": 1.0}\n'],
)
def test_no_numeric_rows_is_an_error_naming_the_file(tmp_path, text):
    path = tmp_path / "metrics.jsonl"
    path.write_text(text)
    with pytest.raises(KinetError, match="metrics.jsonl: no numeric"):
        plot_curves(path, tmp_path / "c.png")
    assert not (tmp_path / "c.png").exists()


def test_missing_or_malformed_files(tmp_path):
    with pytest.raises(KinetError, match="nope.jsonl"):
        plot_curves(tmp_path / "nope.jsonl", tmp_path / "c.png")
    path = tmp_path / "m.jsonl"
    path.write_text(
        '{"split": "train", "step": 1, "loss": 1.0}\nnot json\n{"split": "train", "step": 2, "loss": 1.0}\n'
    )
    with pytest.raises(KinetError, match=r"m\.jsonl:2: not a metrics row"):
        plot_curves(path, tmp_path / "c.png")
