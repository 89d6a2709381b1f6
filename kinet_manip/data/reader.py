"""Reads episode files back: integrity first (magic, footer, every CRC), then the contract, then numpy.

    ep = open_episode("logs/collect/.../episode_000000.mcap")
    ep.images["top"]          # (T + 1, H, W, 3) uint8, one frame per push boundary
    ep.executed_pushes()      # (T, 4) start and end pixels of the pushes between those frames
    ep.boundary_poses         # (T + 1, N, 7) object positions and xyzw quaternions at the frames

Every failure is a subclass of EpisodeError that names the file. Imports neither torch nor robosuite.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from PIL import Image

from kinet_manip.data import schema as S
from kinet_manip.errors import (
    CorruptEpisode,
    NewerFormat,
    NotAnEpisode,
    NotMCAP,
    TruncatedEpisode,
)

_FOOTER_RECORD = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc


class RawMessage(NamedTuple):
    """One message as stored: topic, schema name, message encoding, log time (ns) and payload."""

    topic: str
    schema: str
    encoding: str
    log_time: int
    data: bytes


@dataclass
class RawEpisode:
    path: Path
    metadata: dict[str, str]
    messages: list[RawMessage]

    def by_topic(self) -> dict[str, list[RawMessage]]:
        out: dict[str, list[RawMessage]] = {}
        for m in self.messages:
            out.setdefault(m.topic, []).append(m)
        return out


# --- integrity -------------------------------------------------------------------------------------
def _check_container(path: Path, data: bytes) -> None:
    """Magic at both ends, a footer where it belongs, and the summary CRC (the mcap readers skip it)."""
    magic = S.MCAP_MAGIC
    if not data:
        raise TruncatedEpisode(path, "the file is empty")
    if not data.startswith(magic):
        if magic.startswith(data):
            raise TruncatedEpisode(path, f"ends after {len(data)} bytes, inside the MCAP magic")
        raise NotMCAP(path, f"not an MCAP file (starts with {data[:8]!r}, expected {magic!r})")
    at = len(data) - len(magic) - _FOOTER_RECORD
    footer = at >= len(magic) and data[at] == Opcode.FOOTER and struct.unpack_from("<Q", data, at + 1)[0] == 20
    closed = len(data) >= 2 * len(magic) + _FOOTER_RECORD and data.endswith(magic)
    if not (footer or closed):
        raise TruncatedEpisode(
            path, f"ends after {len(data)} bytes without an MCAP footer (cut short while writing or copying)"
        )
    if not (footer and closed):
        raise CorruptEpisode(path, "the MCAP footer or closing magic is damaged")
    summary_start, _, crc = struct.unpack_from("<QQI", data, at + 9)
    if crc:
        actual = zlib.crc32(data[summary_start or at : at + 9 + 16])
        if actual != crc:
            raise CorruptEpisode(path, f"summary CRC mismatch (stored {crc:#010x}, computed {actual:#010x})")


def read_raw(path: str | Path) -> RawEpisode:
    """Every message and the `episode` metadata, after checking every CRC of the file.

    Raises TruncatedEpisode, CorruptEpisode, NotMCAP, NotAnEpisode or NewerFormat, naming the file.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise NotMCAP(path, "is a folder, not an episode file") from None
    _check_container(path, data)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}  # id -> (topic, schema name, message encoding)
    metadata: dict[str, str] | None = None
    messages: list[RawMessage] = []
    append = messages.append
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if type(record) is Message:  # most records: test it first
                append(RawMessage(*channels[record.channel_id], record.log_time, record.data))
            elif isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ""), record.message_encoding)
            elif isinstance(record, Metadata) and record.name == S.METADATA_NAME:
                metadata = dict(record.metadata)
    except CRCValidationError as exc:
        raise CorruptEpisode(path, f"CRC mismatch: {exc}") from None
    except (McapError, KeyError, ValueError, struct.error, EOFError, UnicodeDecodeError) as exc:
        raise CorruptEpisode(path, f"unreadable record ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # zstd and lz4 raise their own error types on damaged chunks
        if type(exc).__module__.split(".")[0] in ("zstandard", "lz4", "_zstd"):
            raise CorruptEpisode(path, f"a compressed chunk does not decompress ({exc})") from None
        raise
    if metadata is None or metadata.get("format") != S.FORMAT:
        raise NotAnEpisode(
            path, f"an MCAP file but not a kinet_manip episode (no {S.METADATA_NAME!r} metadata of format {S.FORMAT!r})"
        )
    try:
        version = int(metadata.get("format_version", ""))
    except ValueError:
        raise NotAnEpisode(path, f"format_version {metadata.get('format_version')!r} is not an integer") from None
    if version > S.FORMAT_VERSION:
        raise NewerFormat(
            path,
            f"format version {version} is newer than this kinet_manip reads ({S.FORMAT_VERSION}); upgrade kinet_manip",
        )
    return RawEpisode(path, metadata, messages)


# --- contract ---------------------------------------------------------------------------------------
def contract_problems(raw: RawEpisode) -> list[str]:
    """What in `raw` breaks the episode contract of data/schema.py: missing topics, wrong schemas, inconsistent
    counts."""
    problems: list[str] = []
    try:
        cameras = json.loads(raw.metadata["cameras"])
    except (KeyError, ValueError):
        return ["metadata has no camera list"]
    topics = raw.by_topic()
    expected = {t.name: t for t in S.episode_topics(cameras)}
    if "planning" in raw.metadata:  # a closed-loop planning episode: its planner may never have pushed
        expected.update({t.name: t for t in S.planning_topics()})
        expected[S.PUSH_TOPIC] = replace(expected[S.PUSH_TOPIC], required=False)
    for name, topic in expected.items():
        msgs = topics.get(name, [])
        if not msgs:
            if topic.required:
                problems.append(f"topic {name} is missing")
            continue
        schemas = {m.schema for m in msgs}
        encodings = {m.encoding for m in msgs}
        if schemas != {topic.schema} or encodings != {topic.encoding}:
            problems.append(
                f"topic {name} has schema {sorted(schemas)} / {sorted(encodings)}, "
                f"expected {topic.schema} / {topic.encoding}"
            )
    for name in sorted(set(topics) - set(expected)):
        problems.append(f"topic {name} is not in the contract")
    pushes = [json.loads(m.data) for m in topics.get(S.PUSH_TOPIC, [])]
    executed = sum(1 for p in pushes if p.get("executed"))
    for camera in cameras:
        for name, want in (
            (S.image_topic(camera), executed + 1),
            (S.segmentation_topic(camera), executed + 1),
            (S.calibration_topic(camera), 1),
        ):
            have = len(topics.get(name, []))
            if have != want:
                problems.append(f"topic {name} has {have} messages, expected {want} ({executed} executed pushes)")
    if len(topics.get(S.TF_TOPIC, [])) != 1:
        problems.append(f"topic {S.TF_TOPIC} has {len(topics.get(S.TF_TOPIC, []))} messages, expected 1")
    if [p.get("index") for p in pushes] != list(range(len(pushes))):
        problems.append("push indices are not 0, 1, 2, ...")
    return problems


# --- decoding -------------------------------------------------------------------------------------
def decode(message: RawMessage):
    """A stored message as its Foxglove protobuf object or a dict (JSON topics)."""
    if message.encoding == "json":
        return json.loads(message.data)
    return S.PROTOBUF_TYPES[message.schema].FromString(message.data)


def decode_png(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))


def iter_decoded(path: str | Path, seeking: bool = True) -> Iterator[tuple[str, int, object]]:
    """(topic, log_time, decoded message) through mcap's own readers: the seeking one (log-time
    order, via the summary index) or the non-seeking one (file order). No contract checks."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True) if seeking else NonSeekingReader(f, validate_crcs=True)
        kwargs = {} if seeking else {"log_time_order": False}
        for schema, channel, message in reader.iter_messages(**kwargs):
            raw = RawMessage(
                channel.topic, schema.name if schema else "", channel.message_encoding, message.log_time, message.data
            )
            yield raw.topic, raw.log_time, decode(raw)


def _transforms_to_poses(msgs: list, n: int) -> np.ndarray:
    out = np.empty((len(msgs), n, 7))
    for k, msg in enumerate(msgs):
        for tf in msg.transforms:
            i = int(tf.child_frame_id.rsplit("_", 1)[1])
            t, r = tf.translation, tf.rotation
            out[k, i] = (t.x, t.y, t.z, r.x, r.y, r.z, r.w)
    return out


def _pose_array(msgs: list) -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([(m.pose.position.x, m.pose.position.y, m.pose.position.z) for m in msgs]).reshape(-1, 3)
    quat = np.array(
        [(m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w) for m in msgs]
    ).reshape(-1, 4)
    return pos, quat


@dataclass
class Pushes:
    """Every push attempt of an episode, executed or not, in order."""

    times: np.ndarray  # (P,) ns
    executed: np.ndarray  # (P,) bool
    reasons: list[str | None]
    cameras: list[str]
    start_px: np.ndarray  # (P, 2) u, v
    end_px: np.ndarray
    start_world: np.ndarray  # (P, 3) m
    end_world: np.ndarray

    def __len__(self) -> int:
        return len(self.times)


@dataclass
class PlanningLog:
    """What a closed-loop planning episode adds: the goal and every decision (schema.PLAN_STEP_SCHEMA)."""

    goal_image: np.ndarray  # (H, W, 3) uint8, what the planner was shown
    goal_poses: np.ndarray  # (N, 7) positions and xyzw quaternions behind it (evaluation only)
    steps: list[dict]
    step_times: np.ndarray  # (S,) ns


@dataclass
class Episode:
    """An episode as numpy arrays. Quaternions are (x, y, z, w), as in the file; times are ns."""

    path: Path
    metadata: dict
    cameras: list[str]
    calibration: dict[str, dict]
    image_times: np.ndarray  # (T + 1,)
    images: dict[str, np.ndarray]  # camera -> (T + 1, H, W, 3) uint8
    segmentation: dict[str, np.ndarray]  # camera -> (T + 1, H, W) uint8
    pushes: Pushes
    object_times: np.ndarray  # (M,)
    object_poses: np.ndarray  # (M, N, 7)
    boundary_poses: np.ndarray  # (T + 1, N, 7), the object poses logged at the image times
    ee_times: np.ndarray  # (K,)
    ee_pos: np.ndarray  # (K, 3)
    ee_quat: np.ndarray  # (K, 4)
    ee_target: np.ndarray  # (K, 3)
    joint_times: np.ndarray  # (K,)
    joint_names: list[str]
    joint_position: np.ndarray  # (K, 7)
    joint_velocity: np.ndarray
    joint_target: np.ndarray
    static_frames: dict[str, np.ndarray] = field(default_factory=dict)  # child frame -> (7,) from world
    planning: PlanningLog | None = None  # closed-loop planning episodes only

    @property
    def num_objects(self) -> int:
        return self.object_poses.shape[1]

    @property
    def duration(self) -> float:
        """Simulated seconds from the first to the last message."""
        ends = [t[-1] for t in (self.image_times, self.object_times, self.ee_times) if len(t)]
        return float(max(ends)) / 1e9 if ends else 0.0

    def executed_pushes(self, camera: str | None = None) -> np.ndarray:
        """(T, 4) start (u, v) and end (u, v) pixels of the executed pushes, in frame order."""
        mask = self.pushes.executed
        if camera is not None and any(c != camera for c, m in zip(self.pushes.cameras, mask) if m):
            raise NotAnEpisode(self.path, f"pushes were logged in another camera than {camera!r}")
        return np.concatenate([self.pushes.start_px[mask], self.pushes.end_px[mask]], axis=1)


def open_episode(path: str | Path, images: bool = True) -> Episode:
    """Read, check and decode one episode (images=False skips PNG decoding for a quick summary)."""
    raw = read_raw(path)
    problems = contract_problems(raw)
    if problems:
        raise NotAnEpisode(raw.path, "breaks the episode contract: " + "; ".join(problems))
    meta = {k: (v if k in ("format",) else _json_or_str(v)) for k, v in raw.metadata.items()}
    cameras = list(meta["cameras"])
    topics = raw.by_topic()

    def msgs(topic: str) -> list:
        return [decode(m) for m in topics.get(topic, [])]

    def times(topic: str) -> np.ndarray:
        return np.array([m.log_time for m in topics.get(topic, [])], dtype=np.int64)

    calibration, imgs, segs = {}, {}, {}
    for cam in cameras:
        c = msgs(S.calibration_topic(cam))[0]
        calibration[cam] = {
            "width": c.width,
            "height": c.height,
            "K": np.array(c.K).reshape(3, 3),
            "P": np.array(c.P).reshape(3, 4),
            "distortion_model": c.distortion_model,
        }
        if images:
            imgs[cam] = np.stack([decode_png(m.data) for m in msgs(S.image_topic(cam))])
        segs[cam] = np.stack(
            [np.frombuffer(m.data, np.uint8).reshape(m.height, m.width) for m in msgs(S.segmentation_topic(cam))]
        )
    push_records = msgs(S.PUSH_TOPIC)
    pushes = Pushes(
        times=times(S.PUSH_TOPIC),
        executed=np.array([p["executed"] for p in push_records], dtype=bool),
        reasons=[p["reason"] for p in push_records],
        cameras=[p["camera"] for p in push_records],
        start_px=np.array([p["start_px"] for p in push_records], dtype=float).reshape(-1, 2),
        end_px=np.array([p["end_px"] for p in push_records], dtype=float).reshape(-1, 2),
        start_world=np.array([p["start_world"] for p in push_records], dtype=float).reshape(-1, 3),
        end_world=np.array([p["end_world"] for p in push_records], dtype=float).reshape(-1, 3),
    )
    n_obj = len(meta["objects"])
    object_times = times(S.OBJECTS_TOPIC)
    object_poses = _transforms_to_poses(msgs(S.OBJECTS_TOPIC), n_obj)
    image_times = times(S.image_topic(cameras[0]))
    at = np.searchsorted(object_times, image_times)
    if np.any(at >= len(object_times)) or np.any(object_times[np.minimum(at, len(object_times) - 1)] != image_times):
        raise NotAnEpisode(raw.path, "breaks the episode contract: /objects lacks a message at some image time")
    ee_pos, ee_quat = _pose_array(msgs(S.EE_POSE_TOPIC))
    ee_target, _ = _pose_array(msgs(S.EE_TARGET_TOPIC))
    joints = msgs(S.JOINT_STATES_TOPIC)
    names = joints[0]["name"] if joints else []  # a planning episode that never pushed has none
    static = {}
    for tf in msgs(S.TF_TOPIC)[0].transforms:
        t, r = tf.translation, tf.rotation
        static[tf.child_frame_id] = np.array([t.x, t.y, t.z, r.x, r.y, r.z, r.w])
    planning = None
    goal = topics.get(S.GOAL_IMAGE_TOPIC)
    if goal:
        goal_tf = msgs(S.GOAL_OBJECTS_TOPIC)
        goal_poses = _transforms_to_poses(goal_tf, n_obj)[0] if goal_tf else np.full((n_obj, 7), np.nan)
        planning = PlanningLog(
            decode_png(decode(goal[0]).data), goal_poses, msgs(S.PLAN_STEP_TOPIC), times(S.PLAN_STEP_TOPIC)
        )
    return Episode(
        path=raw.path,
        metadata=meta,
        cameras=cameras,
        calibration=calibration,
        image_times=image_times,
        images=imgs,
        segmentation=segs,
        pushes=pushes,
        object_times=object_times,
        object_poses=object_poses,
        boundary_poses=object_poses[at],
        ee_times=times(S.EE_POSE_TOPIC),
        ee_pos=ee_pos,
        ee_quat=ee_quat,
        ee_target=ee_target,
        joint_times=times(S.JOINT_STATES_TOPIC),
        joint_names=names,
        joint_position=np.array([j["position"] for j in joints], dtype=float).reshape(len(joints), len(names)),
        joint_velocity=np.array([j["velocity"] for j in joints], dtype=float).reshape(len(joints), len(names)),
        joint_target=np.array([j["target"] for j in joints], dtype=float).reshape(len(joints), len(names)),
        static_frames=static,
        planning=planning,
    )


def _json_or_str(value: str):
    try:
        return json.loads(value)
    except ValueError:
        return value
