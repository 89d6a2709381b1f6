"""The Rerun export: a real two-push episode becomes an .rrd that `rerun rrd verify` accepts and that
holds the images, arrows, object and end-effector transforms on both timelines."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from kinet_manip.data.camera import PinholeCamera
from kinet_manip.data.reader import open_episode
from kinet_manip.errors import KinetError
from kinet_manip.viz import rerun_episode  # imports rerun only when called
from kinet_manip.viz.rerun_episode import blueprint, spawn_viewer, write_recording
from kinet_manip.viz.rerun_readback import Readback

rr = pytest.importorskip("rerun", reason="needs the viz extra (rerun-sdk)")
RERUN = Path(sys.executable).parent / "rerun"


@pytest.fixture(scope="module")
def episode_path(tmp_path_factory) -> Path:
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.sim.config import WorldConfig

    st = write_episode(
        CollectConfig(WorldConfig(cameras=("top", "angled")), pushes=2), 0, tmp_path_factory.mktemp("episode")
    )
    return Path(st.path)


@pytest.fixture
def strict():
    rr.set_strict_mode(True)  # a value rerun cannot convert raises instead of being dropped with a warning
    yield
    rr.set_strict_mode(False)


def _verify(path: Path) -> None:
    proc = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)], check=False, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_recording_verifies_and_holds_the_episode(episode_path, tmp_path, strict):
    ep = open_episode(episode_path)
    n_frames = len(ep.image_times)
    out = write_recording([episode_path], tmp_path / "viz" / "episode.rrd")
    assert out == tmp_path / "viz" / "episode.rrd" and out.stat().st_size > 0
    assert [p.name for p in out.parent.iterdir()] == ["episode.rrd"]  # no temporary file left behind
    _verify(out)
    layout = Readback(out, blueprint=True)  # the layout travels with the data: a view of the world and of each camera
    assert layout.application_id == "kinet_manip"
    origins = {
        layout.column("blueprint", e, "ViewBlueprint:space_origin")[-1][0]
        for e in layout.entities("ViewBlueprint:space_origin")
    }
    assert origins == {
        "episode_0/world",
        "episode_0/robot",
        "episode_0/info",
        *(f"episode_0/world/camera/{c}" for c in ep.cameras),
    }

    rec = Readback(out)
    assert rec.application_id == "kinet_manip"
    world = "/episode_0/world"
    context = rec.static(world, "AnnotationContext:context")[0]  # one class per segmentation value
    assert [c["class_id"] for c in context] == [0, *range(1, ep.num_objects + 1), rerun_episode.ROBOT_LABEL]
    assert [c["class_description"]["info"]["label"] for c in context] == [
        "table",
        *(o["name"] for o in ep.metadata["objects"]),
        "robot",
    ]
    for cam in ep.cameras:
        for index in ("push", "sim_time"):
            assert len(rec.column(index, f"{world}/camera/{cam}/image", "Image:buffer")) == n_frames
            assert len(rec.column(index, f"{world}/camera/{cam}/segmentation", "SegmentationImage:buffer")) == n_frames
        k = np.asarray(rec.static(f"{world}/camera/{cam}", "Pinhole:image_from_camera")[0]).reshape(3, 3)
        expected = ep.calibration[cam]["K"].copy()
        expected[:2, 2] += 0.5  # rerun's pixel centres sit at i + 0.5, ours at i
        np.testing.assert_allclose(k.T, expected, rtol=1e-6)  # rerun stores the matrix column-major
        assert k.T[0, 2] == ep.calibration[cam]["width"] / 2
        pose = ep.static_frames[f"camera_{cam}_optical"]
        np.testing.assert_allclose(
            rec.static(f"{world}/camera/{cam}", "Transform3D:translation")[0], pose[:3], atol=1e-6
        )

    # Object transforms at every /objects message on sim_time, and at each boundary on push, with the right poses.
    for i in range(ep.num_objects):
        entity = f"{world}/objects/object_{i}"
        translations = np.array([row[0] for row in rec.column("sim_time", entity, "Transform3D:translation")])
        np.testing.assert_allclose(translations, ep.object_poses[:, i, :3], atol=1e-6)
        quats = np.array([row[0] for row in rec.column("push", entity, "Transform3D:quaternion")])
        np.testing.assert_allclose(quats, ep.boundary_poses[:, i, 3:7], atol=1e-6)
        assert rec.is_static(entity, "Boxes3D:half_sizes")  # the box is logged once, in the object's frame
        box = rec.static(entity, "Boxes3D:half_sizes")
        np.testing.assert_allclose(box[0], np.array(ep.metadata["objects"][i]["size"]) / 2, rtol=1e-5)

    ee = np.array([row[0] for row in rec.column("sim_time", f"{world}/ee", "Transform3D:translation")])
    np.testing.assert_allclose(ee, ep.ee_pos, atol=1e-6)
    np.testing.assert_allclose(
        rec.static(f"{world}/ee", "TransformAxes3D:axis_length"), [rerun_episode.EE_AXIS_LENGTH]
    )  # axes at every pose
    assert len(rec.column("sim_time", f"{world}/ee_target", "Points3D:positions")) == len(ep.ee_times)

    # The arrows of the push made from boundary k, on the push camera; none on the last image.
    vectors = rec.column("push", f"{world}/camera/{ep.pushes.cameras[0]}/image/push", "Arrows2D:vectors")
    assert len(vectors) == n_frames and vectors[-1] == []
    origins = rec.column("push", f"{world}/camera/{ep.pushes.cameras[0]}/image/push", "Arrows2D:origins")
    executed = np.flatnonzero(ep.pushes.executed)
    for k, j in enumerate(executed):
        np.testing.assert_allclose(vectors[k][-1], ep.pushes.end_px[j] - ep.pushes.start_px[j], atol=1e-4)
        np.testing.assert_allclose(origins[k][-1], ep.pushes.start_px[j] + 0.5, atol=1e-4)  # rerun's pixel centres
    # ... and on the other camera, where the push's world line projects.
    other = next(c for c in ep.cameras if c != ep.pushes.cameras[0])
    model = PinholeCamera.from_episode(ep, other)
    vectors = rec.column("push", f"{world}/camera/{other}/image/push", "Arrows2D:vectors")
    origins = rec.column("push", f"{world}/camera/{other}/image/push", "Arrows2D:origins")
    assert len(vectors) == n_frames and vectors[-1] == []
    for k, j in enumerate(executed):
        start, end = model.project(ep.pushes.start_world[j]), model.project(ep.pushes.end_world[j])
        np.testing.assert_allclose(origins[k][-1], start + 0.5, atol=1e-3)
        np.testing.assert_allclose(vectors[k][-1], end - start, atol=1e-3)


def test_rejected_attempts_are_red_and_shown_with_the_push_that_followed(episode_path, tmp_path, strict):
    ep = open_episode(episode_path)
    p = ep.pushes
    # A rejected attempt from boundary 1, just before the push that was executed from there.
    ep.pushes = dataclasses.replace(
        p,
        times=np.insert(p.times, 1, p.times[1]),
        executed=np.insert(p.executed, 1, False),
        reasons=[p.reasons[0], "off_table", *p.reasons[1:]],
        cameras=[p.cameras[0], *p.cameras],
        start_px=np.insert(p.start_px, 1, [1.0, 2.0], axis=0),
        end_px=np.insert(p.end_px, 1, [5.0, 9.0], axis=0),
        start_world=np.insert(p.start_world, 1, [0.0, 0.0, 0.8], axis=0),
        end_world=np.insert(p.end_world, 1, [0.1, 0.0, 0.8], axis=0),
    )
    out = tmp_path / "rejected.rrd"
    stream = rr.RecordingStream("kinet_test", recording_id=uuid.uuid4())
    stream.save(out)
    rerun_episode.log_episode(ep, stream, entity_root="ep")
    stream.flush()
    stream.disconnect()
    rec = Readback(out)
    entity = f"/ep/world/camera/{p.cameras[0]}/image/push"
    labels = rec.column("push", entity, "Arrows2D:labels")
    assert labels[:2] == [["executed"], ["off_table", "executed"]]
    colours = rec.column("push", entity, "Arrows2D:colors")[1]
    assert [c >> 8 for c in colours] == [(220 << 16) | (40 << 8) | 40, (40 << 16) | (200 << 8) | 60]  # red, then green
    np.testing.assert_allclose(rec.column("push", entity, "Arrows2D:vectors")[1][0], [4.0, 7.0])
    assert len(rec.column("push", "/ep/world/push", "Arrows3D:vectors")[1]) == 2


def test_several_episodes_get_their_own_roots_and_tabs(episode_path, tmp_path, strict):
    out = write_recording([episode_path, episode_path], tmp_path / "two.rrd", application_id="kinet_test")
    _verify(out)
    rec = Readback(out)
    assert rec.application_id == "kinet_test"
    assert {"/episode_0/world/objects/object_0", "/episode_1/world/objects/object_0"} <= rec.entities()
    ep = open_episode(episode_path, images=False)
    assert blueprint([ep, ep], ["episode_0", "episode_1"]) is not None
    with pytest.raises(KinetError, match="2 episodes but 1"):
        blueprint([ep, ep], ["episode_0"])


def test_a_failed_export_leaves_no_file(episode_path, tmp_path):
    bad = tmp_path / "not_an_episode.mcap"
    bad.write_bytes(b"nope")
    out = tmp_path / "out" / "x.rrd"
    with pytest.raises(KinetError, match="not_an_episode"):
        write_recording([episode_path, bad], out)
    assert not out.exists() and list(out.parent.iterdir()) == []
    with pytest.raises(KinetError, match="no episode"):
        write_recording([], out)


def test_missing_rerun_and_no_viewer_are_one_line_kinet_errors(episode_path, monkeypatch, tmp_path):
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "rerun", None)  # what an install without the viz extra looks like
        with pytest.raises(KinetError, match=r"pip install 'kinet_manip\[viz\]'"):
            write_recording([episode_path], tmp_path / "x.rrd")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        with pytest.raises(KinetError, match="no display"):
            spawn_viewer([episode_path])
    # A display but no viewer binary anywhere: rerun's multi-line RuntimeError becomes one line.
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setattr(rerun_episode.sys, "executable", str(tmp_path / "python"))
    with pytest.raises(KinetError, match="cannot spawn the Rerun viewer") as exc:
        spawn_viewer([episode_path])
    assert "\n" not in str(exc.value)
