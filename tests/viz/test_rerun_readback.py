"""Reading an .rrd back: one value per index value (the latest logged at it), static values apart, and a
KinetError for what the recording does not hold."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from kinet_manip.errors import KinetError
from kinet_manip.viz.rerun_readback import Readback

rr = pytest.importorskip("rerun", reason="needs the viz extra (rerun-sdk)")


def test_the_latest_row_at_each_index_value_is_read_back_in_index_order(tmp_path):
    out = tmp_path / "small.rrd"
    rec = rr.RecordingStream("kinet_test", recording_id=uuid.uuid4())
    rec.save(out)
    rec.log("w/box", rr.Boxes3D(half_sizes=[[1, 2, 3]]), static=True)
    rec.log("w/box", rr.Boxes3D(half_sizes=[[4, 5, 6]]), static=True)  # static data is overwritten
    for k in (2, 0, 1):  # logged out of order, and twice at 1
        rec.set_time("push", sequence=k)
        rec.set_time("sim_time", duration=np.timedelta64(10 * k, "ms"))
        rec.log("w/push", rr.Arrows2D(vectors=np.full((k, 2), float(k))))
    rec.log("w/push", rr.Arrows2D(vectors=[[7.0, 8.0]]))
    rec.send_columns(
        "w/obj",
        indexes=[rr.TimeColumn("push", sequence=[0, 1])],
        columns=rr.Points3D.columns(positions=[[0, 0, 1], [0, 0, 2]]),
    )
    rec.flush()
    rec.disconnect()

    back = Readback(out)
    assert back.application_id == "kinet_test" and back.entities() == {"/w/box", "/w/push", "/w/obj"}
    assert back.entities("Arrows2D:vectors") == {"/w/push"}
    assert back.column("push", "/w/push", "Arrows2D:vectors") == [[], [[7.0, 8.0]], [[2.0, 2.0], [2.0, 2.0]]]
    assert back.column("sim_time", "/w/push", "Arrows2D:vectors") == back.column("push", "/w/push", "Arrows2D:vectors")
    assert back.column("push", "/w/obj", "Points3D:positions") == [[[0.0, 0.0, 1.0]], [[0.0, 0.0, 2.0]]]
    assert back.column("sim_time", "/w/obj", "Points3D:positions") == []  # sent on push alone
    assert back.is_static("/w/box", "Boxes3D:half_sizes") and not back.is_static("/w/push", "Arrows2D:vectors")
    assert back.static("/w/box", "Boxes3D:half_sizes") == [[4.0, 5.0, 6.0]]
    with pytest.raises(KinetError, match="is static"):
        back.column("push", "/w/box", "Boxes3D:half_sizes")
    with pytest.raises(KinetError, match="is not static"):
        back.static("/w/push", "Arrows2D:vectors")
    with pytest.raises(KinetError, match="not in the recording"):
        back.column("push", "/w/push", "Arrows2D:origins")
    with pytest.raises(KinetError, match="no timeline 'step'"):
        back.column("step", "/w/push", "Arrows2D:vectors")
    with pytest.raises(KinetError, match="no blueprint"):
        Readback(out, blueprint=True)
