"""Training metrics in rerun: every numeric field of metrics.jsonl as a scalar series on a `step` timeline,
under train/<field> and val/<field>."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinet_manip.learn.curves import read_metrics
from kinet_manip.viz.rerun_common import rerun_module
from kinet_manip.viz.rerun_episode import saved_recording


def write_metrics_recording(metrics_jsonl: Path, out: Path, application_id: str = "kinet_manip_training") -> Path:
    """Write `out` (.rrd) through a temporary file; returns it."""
    rr = rerun_module()
    series = read_metrics(metrics_jsonl)
    with saved_recording(out, application_id) as rec:
        for field, splits in series.items():
            for split, values in splits.items():
                steps = np.array(sorted(values), dtype=np.int64)
                rec.send_columns(
                    f"{split}/{field}",
                    indexes=[rr.TimeColumn("step", sequence=steps)],
                    columns=rr.Scalars.columns(scalars=np.array([values[s] for s in steps], dtype=float)),
                )
    return Path(out)
