"""MCAP episodes: what the env produced comes back bit for bit, through our reader and mcap's own."""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import episode_seed, record_episode
from kinet_manip.data import schema as S
from kinet_manip.data.check import inspect
from kinet_manip.data.reader import (
    contract_problems,
    iter_decoded,
    open_episode,
    read_raw,
)
from kinet_manip.data.writer import EpisodeWriter, wxyz_to_xyzw
from kinet_manip.errors import (
    CorruptEpisode,
    EpisodeError,
    NewerFormat,
    NotAnEpisode,
    NotMCAP,
    TruncatedEpisode,
)
from kinet_manip.replay import main as replay_main
from kinet_manip.sim.config import WorldConfig

CONFIG = CollectConfig(WorldConfig(cameras=("top", "angled")), pushes=2, seed=7)


class Recording(EpisodeWriter):
    """The real writer, plus a copy of every value the episode handed it."""

    def __init__(self, out_dir: Path, index: int, metadata: dict) -> None:
        super().__init__(out_dir, index, metadata)
        self.seen: dict[str, list] = {}

    def _keep(self, topic: str, *values) -> None:
        self.seen.setdefault(topic, []).append(copy.deepcopy(values))

    def image(self, t_ns, camera, rgb, segmentation):
        self._keep(f"image/{camera}", t_ns, rgb, segmentation)
        super().image(t_ns, camera, rgb, segmentation)

    def objects(self, t_ns, poses):
        self._keep("objects", t_ns, poses)
        super().objects(t_ns, poses)

    def control(
        self,
        t_ns,
        ee_pos,
        ee_quat_wxyz,
        ee_target,
        joint_names,
        joint_position,
        joint_velocity,
        joint_target,
        object_poses,
    ):
        for k, t in enumerate(t_ns):  # as one step at a time: the file holds them in this order
            self._keep("ee", t, ee_pos[k], ee_quat_wxyz[k], ee_target[k])
            self._keep("joints", t, joint_position[k], joint_velocity[k], joint_target[k])
            if k < len(object_poses):
                self._keep("objects", t, object_poses[k])
        super().control(
            t_ns,
            ee_pos,
            ee_quat_wxyz,
            ee_target,
            joint_names,
            joint_position,
            joint_velocity,
            joint_target,
            object_poses,
        )

    def push(self, t_ns, record):
        self._keep("push", t_ns, record)
        super().push(t_ns, record)


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    """Two short episodes written through the real pipeline, with what the env produced."""
    out = tmp_path_factory.mktemp("episodes")
    produced = []
    for index in range(2):
        sinks = []

        def open_sink(metadata, index=index, sinks=sinks):
            sinks.append(Recording(out, index, metadata))
            return sinks[-1]

        stats = record_episode(CONFIG, index, open_sink)
        produced.append((out / S.episode_name(index), sinks[0].seen, stats))
    return out, produced


def test_round_trip_is_bit_exact(episodes):
    _, produced = episodes
    for path, seen, stats in produced:
        ep = open_episode(path)
        assert ep.metadata["seed"] == episode_seed(CONFIG.seed, stats.index) == stats.seed
        assert stats.executed == CONFIG.pushes and len(ep.pushes) == stats.attempts
        for cam in CONFIG.world.cameras:
            frames = seen[f"image/{cam}"]
            assert len(frames) == stats.executed + 1
            np.testing.assert_array_equal(ep.images[cam], np.stack([f[1] for f in frames]))
            np.testing.assert_array_equal(ep.segmentation[cam], np.stack([f[2] for f in frames]))
            assert ep.image_times.tolist() == [f[0] for f in frames]
            assert ep.images[cam].dtype == np.uint8 and ep.images[cam].std() > 5  # a real picture, not blank
            assert set(np.unique(ep.segmentation[cam])) <= set(range(ep.num_objects + 1))
        objects = seen["objects"]
        assert ep.object_times.tolist() == [o[0] for o in objects]
        poses = np.stack([o[1] for o in objects])
        np.testing.assert_array_equal(ep.object_poses[..., :3], poses[..., :3])
        np.testing.assert_array_equal(ep.object_poses[..., 3:], wxyz_to_xyzw(poses[..., 3:]))
        ee = seen["ee"]
        np.testing.assert_array_equal(ep.ee_pos, np.stack([e[1] for e in ee]))
        np.testing.assert_array_equal(ep.ee_quat, wxyz_to_xyzw(np.stack([e[2] for e in ee])))
        np.testing.assert_array_equal(ep.ee_target, np.stack([e[3] for e in ee]))
        joints = seen["joints"]
        np.testing.assert_array_equal(ep.joint_position, np.stack([j[1] for j in joints]))
        np.testing.assert_array_equal(ep.joint_velocity, np.stack([j[2] for j in joints]))
        np.testing.assert_array_equal(ep.joint_target, np.stack([j[3] for j in joints]))
        assert len(ep.joint_names) == 7 and ep.ee_times.tolist() == ep.joint_times.tolist()
        pushes = [p[1] for p in seen["push"]]
        np.testing.assert_array_equal(ep.pushes.start_px, [p["start_px"] for p in pushes])
        assert ep.pushes.reasons == [p["reason"] for p in pushes]
        # Boundary poses are the poses at the image times; pushes sit between consecutive frames.
        np.testing.assert_array_equal(
            ep.boundary_poses, ep.object_poses[np.searchsorted(ep.object_times, ep.image_times)]
        )
        assert ep.executed_pushes("top").shape == (stats.executed, 4)
        assert np.all(np.diff(ep.image_times) > 0) and ep.duration == pytest.approx(stats.sim_seconds, abs=1e-6)


def test_pushes_project_onto_their_pixels_and_move_objects(episodes):
    _, produced = episodes
    ep = open_episode(produced[0][0])
    k = ep.calibration["top"]["K"]
    assert k[0, 2] == pytest.approx(31.5) and k[1, 2] == pytest.approx(31.5) and ep.calibration["top"]["width"] == 64
    cam = ep.static_frames[S.camera_frame("top")]
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(cam[3:]).as_matrix()
    for world_pt, px in ((ep.pushes.start_world, ep.pushes.start_px), (ep.pushes.end_world, ep.pushes.end_px)):
        in_cam = (world_pt - cam[:3]) @ rot
        uv = (in_cam @ k.T)[:, :2] / in_cam[:, 2:3]
        np.testing.assert_allclose(uv, px, atol=1e-6)
    moved = np.linalg.norm(np.diff(ep.boundary_poses[:, :, :2], axis=0), axis=2).max(axis=1)
    assert np.all(moved > 0.01)  # every executed push moved some object by more than 1 cm


def test_every_topic_of_the_contract_is_there(episodes):
    _, produced = episodes
    raw = read_raw(produced[0][0])
    assert contract_problems(raw) == []
    topics = {m.topic for m in raw.messages}
    assert topics == {t.name for t in S.episode_topics(CONFIG.world.cameras)}
    meta = raw.metadata
    assert meta["format"] == S.FORMAT and int(meta["format_version"]) == S.FORMAT_VERSION
    assert {"seed", "arena", "objects", "background", "cameras", "versions"} <= set(meta)
    assert {"name", "kind", "size", "colour", "mass"} <= set(json.loads(meta["objects"])[0])


def test_protobuf_messages_parse_with_their_embedded_foxglove_schemas(episodes):
    _, produced = episodes
    path = produced[0][0]
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        factory, count = DecoderFactory(), 0
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "protobuf":
                decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
                assert schema.name.startswith("foxglove.")
                ours = S.PROTOBUF_TYPES[schema.name].FromString(message.data)
                assert decoded.SerializeToString() == ours.SerializeToString()
                count += 1
            else:
                assert schema.encoding == "jsonschema" and schema.name in S.JSON_SCHEMAS
                assert set(json.loads(schema.data)["required"]) <= set(json.loads(message.data))
    assert count > 100


def test_seeking_and_non_seeking_readers_agree(episodes):
    _, produced = episodes
    path = produced[1][0]

    def by_topic(seeking):
        out = {}
        for topic, t, msg in iter_decoded(path, seeking=seeking):
            out.setdefault(topic, []).append((t, msg if isinstance(msg, dict) else msg.SerializeToString()))
        return out

    seeking, streaming = by_topic(True), by_topic(False)
    assert seeking == streaming and sum(len(v) for v in seeking.values()) == len(read_raw(path).messages)


def test_truncated_files_raise_truncated(episodes, tmp_path):
    data = produced_bytes(episodes)
    for cut in (0, 5, 8, 100, len(data) // 3, len(data) // 2, len(data) - 40, len(data) - 1):
        path = tmp_path / f"cut_{cut}.mcap"
        path.write_bytes(data[:cut])
        with pytest.raises(TruncatedEpisode) as err:
            read_raw(path)
        assert str(path) in str(err.value)


def test_a_flipped_byte_anywhere_is_caught(episodes, tmp_path):
    data = produced_bytes(episodes)
    positions = sorted(
        set(np.linspace(8, len(data) - 1, 150).astype(int).tolist()) | set(range(len(data) - 45, len(data)))
    )
    kinds = set()
    for pos in positions:
        bad = bytearray(data)
        bad[pos] ^= 0x04
        path = tmp_path / "flipped.mcap"
        path.write_bytes(bytes(bad))
        with pytest.raises(EpisodeError) as err:
            read_raw(path)
        assert str(path) in str(err.value)
        kinds.add(type(err.value))
    assert kinds == {CorruptEpisode}


def test_foreign_files_are_named(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not MCAP at all")
    with pytest.raises(NotMCAP, match="notes.mcap"):
        read_raw(text)
    foreign = tmp_path / "foreign.mcap"
    write_mcap(foreign, {"some": "metadata"})
    with pytest.raises(NotAnEpisode, match="foreign.mcap"):
        read_raw(foreign)
    newer = tmp_path / "newer.mcap"
    write_mcap(newer, {"format": S.FORMAT, "format_version": str(S.FORMAT_VERSION + 1)})
    with pytest.raises(NewerFormat, match=f"newer.mcap.*format version {S.FORMAT_VERSION + 1}"):
        read_raw(newer)


def test_replay_check_names_each_bad_file(episodes, tmp_path, capsys):
    _, produced = episodes
    assert replay_main([str(produced[0][0]), "--check"]) == 0
    assert "check: all files pass" in capsys.readouterr().out
    bad = tmp_path / "bad"
    bad.mkdir()
    data = produced_bytes(episodes)
    (bad / "episode_000000.mcap").write_bytes(data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 1
    (bad / "episode_000001.mcap").write_bytes(bytes(flipped))
    code = replay_main([str(bad), "--check"])
    err = capsys.readouterr().err
    assert code == 1
    assert "episode_000000.mcap: TruncatedEpisode" in err and "episode_000001.mcap: CorruptEpisode" in err
    assert f"{bad / S.DATASET_INDEX}: missing" in err
    report = inspect(bad)
    assert not report.ok and len(report.problems) == 3


def test_replay_summary_counts(episodes, capsys):
    out, produced = episodes
    assert replay_main([str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    total = sum(p[2].executed for p in produced)
    assert f"2 episodes, {total} pushes (0 rejected)" in line and "cameras angled,top" in line


def produced_bytes(episodes) -> bytes:
    return episodes[1][0][0].read_bytes()


def write_mcap(path: Path, metadata: dict) -> None:
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start()
    schema = writer.register_schema("demo", "jsonschema", b"{}")
    channel = writer.register_channel("/demo", "json", schema)
    writer.add_message(channel, log_time=0, data=b"{}", publish_time=0)
    writer.add_metadata(S.METADATA_NAME, metadata)
    writer.finish()
    path.write_bytes(buf.getvalue())


def test_a_writer_interrupted_while_opening_leaves_no_partial_file(tmp_path):
    """Ctrl-C (or any error) inside the constructor comes before __enter__, so __exit__ cannot clean up."""
    with pytest.raises(TypeError):
        EpisodeWriter(tmp_path, 0, {"not json": object()})
    assert list(tmp_path.iterdir()) == []


def test_replay_of_ten_episodes_lists_each_once(episodes, tmp_path, capsys):
    ten = tmp_path / "ten"
    ten.mkdir()
    for i in range(10):
        (ten / S.episode_name(i)).write_bytes(produced_bytes(episodes))
    replay_main([str(ten)])
    out = capsys.readouterr().out
    assert out.startswith(f"{ten}: 10 episodes")
    for i in range(10):
        assert out.count(S.episode_name(i)) == 1, (i, out)


def test_control_rate_messages_carry_the_bytes_protobuf_writes(tmp_path):
    """The writer's /objects and /robot/ee_* messages (encoded by foxglove-sdk) are the bytes that
    Foxglove's protobuf classes serialise for the same values, zeros (which proto3 leaves out) and
    changing transform counts included."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap.reader import make_reader

    rng = np.random.default_rng(0)
    steps = [
        (1_500_000_123, rng.normal(size=(3, 7))),
        (2_000_000_000, np.zeros((3, 7))),
        (3_000_000_007, rng.normal(size=(2, 7))),
    ]
    steps[1][1][:, 3] = 1.0  # identity quaternions at the origin: every other field zero
    with EpisodeWriter(tmp_path, 0, {}) as writer:
        for t_ns, poses in steps:
            zeros = np.zeros((1, 7))
            writer.control(
                [t_ns],
                poses[None, 0, :3],
                poses[None, 0, 3:],
                poses[None, -1, :3],
                [f"j{i}" for i in range(7)],
                zeros,
                zeros,
                zeros,
                poses[None],
            )

    def stamp(t_ns):
        return Timestamp(seconds=t_ns // 10**9, nanos=t_ns % 10**9)

    def pose(t_ns, xyz, q):
        return PoseInFrame(
            timestamp=stamp(t_ns),
            frame_id=S.WORLD_FRAME,
            pose=Pose(
                position=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])
            ),
        )

    expected = {S.OBJECTS_TOPIC: [], S.EE_POSE_TOPIC: [], S.EE_TARGET_TOPIC: []}
    for t_ns, poses in steps:
        q = wxyz_to_xyzw(poses[:, 3:])
        expected[S.OBJECTS_TOPIC].append(
            FrameTransforms(
                transforms=[
                    FrameTransform(
                        timestamp=stamp(t_ns),
                        parent_frame_id=S.WORLD_FRAME,
                        child_frame_id=S.object_frame(i),
                        translation=Vector3(x=p[0], y=p[1], z=p[2]),
                        rotation=Quaternion(x=r[0], y=r[1], z=r[2], w=r[3]),
                    )
                    for i, (p, r) in enumerate(zip(poses[:, :3], q))
                ]
            ).SerializeToString()
        )
        expected[S.EE_POSE_TOPIC].append(pose(t_ns, poses[0, :3], q[0]).SerializeToString())
        expected[S.EE_TARGET_TOPIC].append(pose(t_ns, poses[-1, :3], q[0]).SerializeToString())
    with open(tmp_path / S.episode_name(0), "rb") as f:
        written = {topic: [] for topic in expected}
        for _, channel, message in make_reader(f).iter_messages(topics=list(expected)):
            written[channel.topic].append(message.data)
    assert written == expected


def test_joint_states_read_back_exactly_and_non_finite_values_as_nan(tmp_path):
    """JSON has no NaN: a non-finite joint value is written as null and read back as NaN; every finite
    value comes back to the last bit, whatever its size."""
    rng = np.random.default_rng(3)
    position = rng.normal(size=7) * 10.0 ** rng.integers(-12, 12, size=7)
    velocity = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 5e-324, 1.7976931348623157e308])
    target = rng.normal(size=(7, 2))[:, 0]  # a strided column
    names = [f"j{i}" for i in range(7)]
    with EpisodeWriter(tmp_path, 0, {}) as writer:
        one = np.zeros((1, 3))
        writer.control(
            [1_000],
            one,
            np.array([[1.0, 0, 0, 0]]),
            one,
            names,
            position[None],
            velocity[None],
            target[None],
            np.zeros((0, 1, 7)),
        )
    messages = [m for m in read_raw(tmp_path / S.episode_name(0)).messages if m.topic == S.JOINT_STATES_TOPIC]
    record = json.loads(messages[0].data)
    assert record["name"] == names and record["velocity"][:3] == [None, None, None]
    np.testing.assert_array_equal(np.array(record["position"], dtype=float), position)
    np.testing.assert_array_equal(np.array(record["velocity"], dtype=float), [np.nan, np.nan, np.nan, *velocity[3:]])
    assert np.signbit(np.array(record["velocity"], dtype=float)[4])
    np.testing.assert_array_equal(np.array(record["target"], dtype=float), target)


def _control_step(writer: EpisodeWriter, t_ns: int, ee_pos: np.ndarray) -> None:
    zeros = np.zeros((1, 7))
    writer.control(
        [t_ns],
        ee_pos,
        np.array([[1.0, 0, 0, 0]]),
        ee_pos,
        [f"j{i}" for i in range(7)],
        zeros,
        zeros,
        zeros,
        np.zeros((0, 1, 7)),
    )


def _ee_positions(path: Path) -> list[list[float]]:
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    raws = [m for m in read_raw(path).messages if m.topic == S.EE_POSE_TOPIC]
    return [[p.x, p.y, p.z] for p in (PoseInFrame.FromString(m.data).pose.position for m in raws)]


def test_the_writer_keeps_what_it_was_given_not_what_the_caller_did_to_it_later(tmp_path):
    """Messages are queued and written at finish: an array the caller reuses after a call (a buffer
    it fills again) must not change what that call logged."""
    buf = np.array([[0.1, 0.2, 0.3]])
    with EpisodeWriter(tmp_path, 0, {}) as writer:
        _control_step(writer, 1_000, buf)
        buf[:] = 9.0
        _control_step(writer, 2_000, buf)
    assert _ee_positions(tmp_path / S.episode_name(0)) == [[0.1, 0.2, 0.3], [9.0, 9.0, 9.0]]


def test_the_writer_writes_its_queue_once_it_passes_flush_bytes(tmp_path, monkeypatch):
    """Memory stays bounded in long episodes of large images: past FLUSH_BYTES of queued arrays the
    queue goes to the .partial file, and the finished file holds every message once, in order."""
    from kinet_manip.data import writer as writer_module

    monkeypatch.setattr(writer_module, "FLUSH_BYTES", 4096)
    rgb = np.random.default_rng(0).integers(0, 255, size=(32, 32, 3), dtype=np.uint8)  # 3 KB a frame
    with EpisodeWriter(tmp_path, 0, {}) as writer:
        writer.image(0, "top", rgb, np.zeros((32, 32), np.uint8))
        assert len(writer._queue) == 1
        writer.image(1, "top", rgb, np.zeros((32, 32), np.uint8))  # past 4 KB: written now
        assert writer._queue == []
        for k in range(5):
            _control_step(writer, 10 + k, np.full((1, 3), float(k)))
        assert len(writer._queue) == 5
    messages = read_raw(tmp_path / S.episode_name(0)).messages
    assert [m.log_time for m in messages if m.topic == S.image_topic("top")] == [0, 1]
    assert _ee_positions(tmp_path / S.episode_name(0)) == [[float(k)] * 3 for k in range(5)]


def test_a_bad_push_record_is_refused_at_the_call_not_at_finish(tmp_path):
    with EpisodeWriter(tmp_path, 0, {}) as writer:
        with pytest.raises(ValueError, match="lacks"):
            writer.push(0, {"index": 0})
        assert writer._queue == []


def test_a_write_that_fails_at_finish_leaves_no_partial_file(tmp_path):
    """Writing happens at finish now, so an error (or Ctrl-C) there must clean up as one mid-episode does."""
    with pytest.raises(KeyboardInterrupt):
        with EpisodeWriter(tmp_path, 0, {}) as writer:
            _control_step(writer, 1_000, np.zeros((1, 3)))

            def interrupted() -> None:
                raise KeyboardInterrupt

            writer._queue.append(interrupted)
    assert list(tmp_path.iterdir()) == []


def test_a_fuzzed_episode_reads_or_raises_a_typed_error_and_never_hangs(episodes, tmp_path):
    """A few hundred damaged copies (cut short, bits flipped, runs of bytes zeroed or randomised): every
    one is read in full by open_episode or refused with an EpisodeError, within a second."""
    import signal

    data = produced_bytes(episodes)
    pushes = len(open_episode(episodes[1][0][0]).pushes)
    rng = np.random.default_rng(7)

    def damaged(k: int) -> bytes:
        b = bytearray(data)
        kind = k % 4
        if kind == 0:
            return bytes(b[: int(rng.integers(0, len(b)))])
        start = int(rng.integers(0, len(b)))
        width = int(rng.integers(1, 256))
        if kind == 1:
            for pos in rng.integers(0, len(b), size=int(rng.integers(1, 8))):
                b[pos] ^= 1 << int(rng.integers(0, 8))
        elif kind == 2:
            b[start : start + width] = bytes(len(b[start : start + width]))
        else:
            b[start : start + width] = rng.integers(
                0, 256, size=len(b[start : start + width]), dtype=np.uint8
            ).tobytes()
        return bytes(b)

    def hang(signum, frame):
        raise TimeoutError("the reader hangs")

    previous = signal.signal(signal.SIGALRM, hang)
    outcomes: dict[str, int] = {}
    try:
        for k in range(300):
            path = tmp_path / "fuzzed.mcap"
            path.write_bytes(damaged(k))
            signal.setitimer(signal.ITIMER_REAL, 1.0)
            try:
                assert len(open_episode(path).pushes) == pushes  # a copy that reads, reads whole
                outcome = "read"
            except EpisodeError as exc:
                assert str(path) in str(exc)
                outcome = type(exc).__name__
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            outcomes[outcome] = outcomes.get(outcome, 0) + 1
    finally:
        signal.signal(signal.SIGALRM, previous)
    assert sum(outcomes.values()) == 300 and outcomes.get("TruncatedEpisode", 0) > 50, outcomes
    assert outcomes.get("CorruptEpisode", 0) > 100, outcomes
