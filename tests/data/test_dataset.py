"""PushTransitions against the reader on two tiny real episodes, its skipping of bad files, DataLoaders, coords."""

from __future__ import annotations

import math
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.writer import Writer

from kinet_manip.data import schema as S
from kinet_manip.data.camera import PinholeCamera
from kinet_manip.data.coords import normalised_to_pixels, pixels_to_normalised
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.data.reader import open_episode, read_raw
from kinet_manip.errors import CameraError, DatasetError, EpisodeError


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.sim.config import WorldConfig

    out = tmp_path_factory.mktemp("episodes")
    cfg = CollectConfig(WorldConfig(cameras=("top",)), pushes=2, seed=3)
    write_episode(cfg, 0, out)
    write_episode(cfg, 1, out)
    return out


@pytest.fixture(scope="module")
def episodes(folder):
    return [open_episode(p) for p in sorted(folder.glob(S.EPISODE_GLOB))]


def _as_float(frame: np.ndarray) -> np.ndarray:
    return frame.transpose(2, 0, 1).astype(np.float32) / np.float32(255)


def _write_mcap(path: Path, metadata: dict[str, str] | None = None) -> None:
    """A valid MCAP file with one JSON message (and optionally an `episode` metadata record)."""
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("thing", "jsonschema", b"{}")
        channel = writer.register_channel("/thing", "json", schema)
        writer.add_message(channel, log_time=0, data=b'{"a": 1}', publish_time=0)
        if metadata is not None:
            writer.add_metadata(S.METADATA_NAME, metadata)
        writer.finish()


def test_items_match_the_reader(folder, episodes):
    ds = PushTransitions(folder)
    assert len(ds) == sum(len(ep.executed_pushes("top")) for ep in episodes) == 4
    assert ds.episodes == [ep.path for ep in episodes] and ds.skipped == []
    seen = set()
    for i in range(len(ds)):
        item = ds[i]
        e, t = item["episode"], item["t"]
        ep = episodes[e]
        frames = ep.images["top"]
        for key, k in (("It", t), ("It1", t + 1)):
            assert item[key].dtype == torch.float32 and item[key].shape == (3, 64, 64)
            assert torch.equal(item[key], torch.from_numpy(_as_float(frames[k])))
        u = pixels_to_normalised(ep.executed_pushes("top")[t], 64, 64).astype(np.float32)
        assert item["u"].dtype == torch.float32 and torch.equal(item["u"], torch.from_numpy(u))
        seen.add((e, t))
    assert seen == {(e, t) for e in range(2) for t in range(2)}
    assert torch.equal(ds[-1]["It1"], ds[len(ds) - 1]["It1"])
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_with_states_and_no_cache(folder, episodes):
    ds = PushTransitions(folder, with_states=True, cache=False)
    item = ds[3]
    ep = episodes[item["episode"]]
    t = item["t"]
    assert item["state_t"].shape == item["state_t1"].shape == (3, 7) and item["state_t"].dtype == torch.float32
    assert item["seg_t"].shape == item["seg_t1"].shape == (64, 64) and item["seg_t"].dtype == torch.uint8
    np.testing.assert_array_equal(item["state_t1"].numpy(), ep.boundary_poses[t + 1].astype(np.float32))
    np.testing.assert_array_equal(item["seg_t"].numpy(), ep.segmentation["top"][t])
    cached = PushTransitions(folder)[3]
    for key in ("It", "It1", "u"):
        assert torch.equal(item[key], cached[key])


def test_with_states_holds_the_first_frame_and_the_camera(folder, episodes):
    ds = PushTransitions(folder, with_states=True)
    for i in range(len(ds)):
        item = ds[i]
        ep = episodes[item["episode"]]
        assert item["state_0"].shape == (3, 7) and item["state_0"].dtype == torch.float32
        assert item["seg_0"].shape == (64, 64) and item["seg_0"].dtype == torch.uint8
        np.testing.assert_array_equal(item["state_0"].numpy(), ep.boundary_poses[0].astype(np.float32))
        np.testing.assert_array_equal(item["seg_0"].numpy(), ep.segmentation["top"][0])
    assert "state_0" not in PushTransitions(folder)[0] and "seg_0" not in PushTransitions(folder)[0]
    for e, ep in enumerate(episodes):
        cam = ds.camera(e)
        assert cam is ds.camera(e)  # kept, not rebuilt
        ref = PinholeCamera.from_episode(ep, "top")
        np.testing.assert_allclose(cam.K, ref.K)
        np.testing.assert_allclose(cam.cam_to_world, ref.cam_to_world, atol=1e-12)
        assert (cam.width, cam.height) == (64, 64)
    plain = PushTransitions(folder)
    assert plain.camera(1).width == 64 and plain.camera_name == "top"  # also without states
    with pytest.raises(IndexError):
        ds.camera(2)


def test_camera_round_trip_and_projection_of_the_pushes(episodes):
    ep = episodes[0]
    cam = PinholeCamera.from_episode(ep, "top")
    raw = PinholeCamera.from_raw(read_raw(ep.path), "top")
    np.testing.assert_array_equal(raw.K, cam.K)
    np.testing.assert_allclose(raw.cam_to_world, cam.cam_to_world, atol=1e-12)
    rng = np.random.default_rng(0)
    points = np.concatenate([rng.uniform(-0.3, 0.3, (2, 50, 2)), rng.uniform(0.7, 1.0, (2, 50, 1))], axis=-1)
    back = cam.pixel_to_plane(cam.project(points), points[..., 2])
    assert back.shape == points.shape and np.abs(back - points).max() < 1e-9
    world = np.concatenate([ep.pushes.start_world, ep.pushes.end_world])
    np.testing.assert_allclose(cam.project(world), np.concatenate([ep.pushes.start_px, ep.pushes.end_px]), atol=1e-4)
    assert np.isnan(cam.pixel_to_plane(np.array([31.5, 31.5]), cam.position[2] + 1.0)).all()  # plane behind the camera
    with pytest.raises(CameraError):
        PinholeCamera.from_episode(ep, "side")


def test_block_top_faces_project_onto_their_mask_centroids(episodes):
    from scipy.spatial.transform import Rotation

    ep = episodes[0]
    cam = PinholeCamera.from_episode(ep, "top")
    checked = 0
    for t in range(len(ep.image_times)):
        seg = ep.segmentation["top"][t]
        for i, obj in enumerate(ep.metadata["objects"]):
            assert obj["kind"] == "cuboid"  # body origin at the box centre
            rows, cols = np.nonzero(seg == i + 1)
            if len(rows) < 20:
                continue
            pose = ep.boundary_poses[t, i]
            top = pose[:3] + Rotation.from_quat(pose[3:]).apply([0.0, 0.0, obj["size"][2] / 2])
            assert np.linalg.norm(cam.project(top) - [cols.mean(), rows.mean()]) < 1.0, (t, i)
            checked += 1
    assert checked >= 6


def test_single_file_and_list_roots(folder):
    files = sorted(folder.glob(S.EPISODE_GLOB))
    assert len(PushTransitions(files[1])) == 2
    assert PushTransitions([files[1], files[0]]).episodes == [files[1], files[0]]


def test_projection_into_a_camera_reproduces_the_logged_pixels(episodes):
    ep = episodes[0]
    world = np.concatenate([ep.pushes.start_world, ep.pushes.end_world])
    px = PinholeCamera.from_raw(read_raw(ep.path), "top").project(world)
    np.testing.assert_allclose(px, np.concatenate([ep.pushes.start_px, ep.pushes.end_px]), atol=1e-4)


def test_a_camera_other_than_the_push_camera_gets_projected_pushes(tmp_path):
    """The same episode logged with its pushes in "angled" pixels, and in "top" pixels then projected."""
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.sim.config import WorldConfig

    for name, cameras in (("logged", ("angled", "top")), ("projected", ("top", "angled"))):
        (tmp_path / name).mkdir()
        write_episode(CollectConfig(WorldConfig(cameras=cameras), pushes=1, seed=3), 0, tmp_path / name)
    logged, projected = (
        PushTransitions(tmp_path / "logged", "angled"),
        PushTransitions(tmp_path / "projected", "angled"),
    )
    assert len(logged) == len(projected) == 1
    assert torch.equal(logged[0]["It1"], projected[0]["It1"])
    torch.testing.assert_close(projected[0]["u"], logged[0]["u"], atol=1e-5, rtol=0)


def test_a_bad_file_is_refused_by_name_or_skipped_with_a_warning_when_asked(folder, tmp_path):
    root = tmp_path / "mixed"
    shutil.copytree(folder, root)
    good = (root / S.episode_name(0)).read_bytes()
    bad = {k: root / S.episode_name(k) for k in range(2, 7)}
    bad[2].write_bytes(good[: len(good) // 2])
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    bad[3].write_text("not an episode, just text\n")
    bad[4].write_bytes(bytes(flipped))
    _write_mcap(bad[5])
    _write_mcap(bad[6], {"format": S.FORMAT, "format_version": str(S.FORMAT_VERSION + 1)})
    for path in bad.values():  # each really is unreadable
        with pytest.raises(EpisodeError):
            read_raw(path)
    with pytest.raises(DatasetError, match=rf"{bad[2]}: TruncatedEpisode: .*skip_bad=True"):
        PushTransitions(root)
    with pytest.warns(UserWarning) as record:
        ds = PushTransitions(root, skip_bad=True)
    messages = [str(w.message) for w in record]
    for path in bad.values():
        assert sum(str(path) in m for m in messages) == 1, (path, messages)
    assert [p for p, _ in ds.skipped] == [bad[k] for k in range(2, 7)]
    reasons = dict(ds.skipped)
    assert reasons[bad[2]].startswith("TruncatedEpisode") and reasons[bad[3]].startswith("NotMCAP")
    assert reasons[bad[4]].startswith("CorruptEpisode") and reasons[bad[5]].startswith("NotAnEpisode")
    assert reasons[bad[6]].startswith("NewerFormat")
    assert len(ds) == 4 and ds.episodes == [root / S.episode_name(0), root / S.episode_name(1)]


def test_empty_or_unusable_folders_raise(tmp_path):
    with pytest.raises(DatasetError, match=str(tmp_path)):
        PushTransitions(tmp_path)
    (tmp_path / S.episode_name(0)).write_text("junk")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DatasetError, match="1 skipped"):
            PushTransitions(tmp_path, skip_bad=True)
    with pytest.raises(DatasetError, match="no such file"):
        PushTransitions(tmp_path / "missing")


def test_unknown_camera(folder):
    with pytest.raises(CameraError, match=r"'side'.*\['top'\]"):
        PushTransitions(folder, camera="side")


def test_dataloader_batches_are_the_same_with_workers(folder):
    ds = PushTransitions(folder)
    serial = list(torch.utils.data.DataLoader(ds, batch_size=4, num_workers=0))
    assert len(serial) == 1
    batch = serial[0]
    assert (
        batch["It"].shape == (4, 3, 64, 64)
        and "I0" not in batch
        and batch["u"].shape == (4, 4)
        and batch["t"].tolist() == [0, 1, 0, 1]
    )
    parallel = list(torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2))
    serial = list(torch.utils.data.DataLoader(ds, batch_size=3, num_workers=0))
    assert len(parallel) == len(serial) == 2
    for a, b in zip(serial, parallel):
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_coords_round_trip_and_ends():
    w, h = 64, 48
    rng = np.random.default_rng(0)
    uv = rng.uniform(-5, 70, size=(10, 4))
    np.testing.assert_allclose(normalised_to_pixels(pixels_to_normalised(uv, w, h), w, h), uv, atol=1e-12)
    corners = np.array([[0, 0], [w - 1, h - 1], [(w - 1) / 2, (h - 1) / 2]])
    np.testing.assert_allclose(pixels_to_normalised(corners, w, h), [[-1, -1], [1, 1], [0, 0]], atol=1e-15)
    grid = torch.linspace(-1, 1, w).double().numpy()  # the spatial-softmax grid
    np.testing.assert_allclose(
        pixels_to_normalised(np.stack([np.arange(w), np.zeros(w)], 1), w, h)[:, 0], grid, atol=1e-6
    )
    with pytest.raises(ValueError):
        pixels_to_normalised(np.zeros(3), w, h)


def test_rollout_errors_feed_predictions_back_through_the_episode(folder):
    """Two episodes of two pushes: h = 1 is the one-step keypoint error of every transition, h = 2 the
    prediction of I_2 from I_0 through both pushes, fed back; nothing-moves compares the frames' keypoints."""
    from kinet_manip.learn.rollouts import rollout_errors
    from kinet_manip.model.config import KINetConfig
    from kinet_manip.model.kinet import KINet

    torch.manual_seed(0)
    model = KINet(
        KINetConfig(model="kinet-deterministic", keypoints=4, feature_channels=8, map_size=8, node_dim=16, hidden=32)
    ).eval()
    ds = PushTransitions(folder)
    errors = rollout_errors(model, ds, horizons=(1, 2, 5))
    one_step, still, second, still2 = [], [], [], []
    with torch.no_grad():
        for e in range(2):
            frames, u = ds.episode_frames(e)
            kp = model.to_pixels(model.detect(frames).xy)
            graph = model.encode(frames[:2])
            first = model.predict(graph, u)
            one_step += list((model.to_pixels(first.xy_next) - kp[1:]).norm(dim=-1).mean(dim=-1))
            still += list((kp[:2] - kp[1:]).norm(dim=-1).mean(dim=-1))
            again = model.predict(model.node_encoder(first.xy_next[:1], graph.visual[:1]), u[1:]).xy_next
            second.append((model.to_pixels(again) - kp[2:]).norm(dim=-1).mean())
            still2.append((kp[0] - kp[2]).norm(dim=-1).mean())
    assert errors[1]["starts"] == 4 and errors[2]["starts"] == 2 and errors[5]["starts"] == 0
    assert errors[1]["predicted_px"] == pytest.approx(float(sum(one_step)) / 4, rel=1e-5)
    assert errors[1]["nothing_moves_px"] == pytest.approx(float(sum(still)) / 4, rel=1e-5)
    assert errors[2]["predicted_px"] == pytest.approx(float(sum(second)) / 2, rel=1e-5)
    assert errors[2]["nothing_moves_px"] == pytest.approx(float(sum(still2)) / 2, rel=1e-5)
    assert math.isnan(errors[5]["predicted_px"])
