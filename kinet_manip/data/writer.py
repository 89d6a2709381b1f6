"""Writes one episode as MCAP, crash-safely: a hidden .partial file, renamed only when complete.

The writer speaks the contract of `data/schema.py` in numpy terms (images as arrays, poses as
position + quaternion) and does the Foxglove conversions; quaternions arrive in MuJoCo's (w, x, y, z)
order and are written (x, y, z, w). Files are written with Foxglove's own SDK (foxglove-sdk: its
message types, protobuf encoding and MCAP writer run in Rust): four messages go out per control
step, 216 a push, and mcap's Python writer was most of their cost (docs/benchmarks.md). A push's
control-rate topics come in one call, so that its arrays become plain floats once.

Messages are queued and written in batches (at `finish`, or once the queued arrays pass
FLUSH_BYTES): the same calls in the same order, so the same bytes, at about half the cost of writing
each between pushes, where the physics in between has left the writer's code and data out of the
caches. The file is published only at `finish` either way, so a crash loses nothing more.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import io
import json
import logging
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import foxglove
import numpy as np
import orjson
from foxglove import Channel, Context, Schema
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    PoseInFrameChannel,
    RawImageChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CameraCalibration,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    Pose,
    PoseInFrame,
    Quaternion,
    RawImage,
    Timestamp,
    Vector3,
)
from PIL import Image

from kinet_manip.data import schema as S
from kinet_manip.runfolder import as_disk_full, atomic_path

FLUSH_BYTES = 8 << 20  # queued array bytes before a batch is written: about 150 pushes at 64 px, 15 at 256
# zstd chunks with CRCs (the SDK's defaults), compressed on the writing thread: a worker is one core.
WRITE_OPTIONS = dict(compression=MCAPCompression.Zstd, profile="", compression_threads=0)
_TYPED_CHANNELS = {
    cls.__name__.removesuffix("Channel"): cls
    for cls in (
        CameraCalibrationChannel,
        CompressedImageChannel,
        FrameTransformsChannel,
        PoseInFrameChannel,
        RawImageChannel,
    )
}


class _SinkFailures(logging.Handler):
    """The SDK does not raise when its MCAP sink fails to write a message: it logs "error logging
    message: ..." and goes on, failing (and logging) every later one. This handler counts those records,
    so that a writer stops at the first, and keeps them off the terminal."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.count = 0
        self.last = ""

    def emit(self, record: logging.LogRecord) -> None:
        self.count += 1
        self.last = record.getMessage()


_SINK_FAILURES = _SinkFailures()
_sink_log = logging.getLogger("foxglove.log_sink_set")
_sink_log.addHandler(_SINK_FAILURES)
_sink_log.propagate = False


def _write_error(path: Path, message: str, cause: BaseException | None = None) -> BaseException:
    """The OSError of a failed write to `path`, with the errno the SDK's message carries ("code: 28")."""
    code = re.search(r"code: (\d+)", message)
    if code is not None:
        exc = OSError(int(code.group(1)), os.strerror(int(code.group(1))), str(path))
        exc.__cause__ = cause
        return exc
    return as_disk_full(cause or OSError(errno.EIO, message, str(path)), path)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def encode_png(rgb: np.ndarray) -> bytes:
    """Lossless PNG bytes of an (H, W, 3) uint8 image (compress level 1: 64 px frames gain nothing from more)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _stamp(t_ns: int) -> Timestamp:
    seconds, nanos = divmod(int(t_ns), 1_000_000_000)
    return Timestamp(seconds, nanos)


def _xyzw_rows(poses: np.ndarray) -> list:
    """(..., 7) positions and wxyz quaternions as nested lists of plain floats, quaternions xyzw."""
    poses = np.asarray(poses, dtype=float)
    return np.concatenate([poses[..., :3], wxyz_to_xyzw(poses[..., 3:7])], axis=-1).tolist()


def _world_transforms(
    stamp: Timestamp, rows: Sequence[Sequence[float]], child: Callable[[int], str]
) -> FrameTransforms:
    """world -> child(i) for each row i of _xyzw_rows."""
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=S.WORLD_FRAME,
                child_frame_id=child(i),
                translation=Vector3(x=r[0], y=r[1], z=r[2]),
                rotation=Quaternion(x=r[3], y=r[4], z=r[5], w=r[6]),
            )
            for i, r in enumerate(rows)
        ]
    )


def _queued(write: Callable[..., None]) -> Callable[..., None]:
    """The decorated writing method runs later, in call order with the others (EpisodeWriter._later)."""

    @functools.wraps(write)
    def later(self: EpisodeWriter, *args, **kwargs) -> None:
        self._later(functools.partial(write, self), *args, **kwargs)

    return later


def _json_bytes(record: dict) -> bytes:
    return json.dumps(record, separators=(",", ":")).encode()


def _require(record: dict, schema: dict, what: str) -> None:
    missing = [k for k in schema["required"] if k not in record]
    if missing:
        raise ValueError(f"{what} lacks {missing}")


class EpisodeWriter:
    """One episode file. Use as a context manager: a clean exit finishes and publishes the file
    under its final name; an exception leaves only the .partial file (removed by `discard`)."""

    def __init__(self, out_dir: Path, index: int, metadata: dict) -> None:
        self.out_dir = Path(out_dir)
        self.index = index
        self.final_path = self.out_dir / S.episode_name(index)
        self.partial_path = self.out_dir / S.partial_name(index)
        self._context = Context()  # this file's channels only: episodes written side by side stay apart
        self._channels: dict[str, object] = {}
        self._queue: list[Callable[[], None]] = []
        self._queued_bytes = 0
        self._writer = None
        try:  # a Ctrl-C here comes before __enter__, so __exit__ would never remove the file
            record = self._metadata_record(metadata)
            self._writer = foxglove.open_mcap(
                self.partial_path,
                allow_overwrite=True,
                context=self._context,
                writer_options=MCAPWriteOptions(**WRITE_OPTIONS),
            )
            self._writer.write_metadata(S.METADATA_NAME, record)
        except RuntimeError as exc:  # the SDK's I/O error, without its errno
            self.discard()
            raise _write_error(self.partial_path, str(exc), exc) from exc
        except BaseException:
            self.discard()
            raise

    @staticmethod
    def _metadata_record(metadata: dict) -> dict[str, str]:
        record = {"format": S.FORMAT, "format_version": str(S.FORMAT_VERSION)}
        for key, value in metadata.items():
            record[key] = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        return record

    # --- the queue -----------------------------------------------------------------------------
    def _later(self, write: Callable[..., None], *args, **kwargs) -> None:
        """Queue write(*args, **kwargs); arrays are copied, since a caller may reuse its buffers."""
        args = tuple(np.array(a) if isinstance(a, np.ndarray) else a for a in args)
        kwargs = {k: np.array(a) if isinstance(a, np.ndarray) else a for k, a in kwargs.items()}
        self._queue.append(functools.partial(write, *args, **kwargs))
        self._queued_bytes += sum(a.nbytes for a in (*args, *kwargs.values()) if isinstance(a, np.ndarray))
        if self._queued_bytes > FLUSH_BYTES:
            self.flush()

    def flush(self) -> None:
        """Write every queued message now (to the .partial file; `finish` publishes it). The first message
        the sink fails to write (a full disk) raises OSError naming the file."""
        queue, self._queue, self._queued_bytes = self._queue, [], 0
        failures = _SINK_FAILURES.count
        for write in queue:
            write()
            if _SINK_FAILURES.count != failures:
                raise _write_error(self.partial_path, _SINK_FAILURES.last)

    # --- channels ------------------------------------------------------------------------------
    def _log(self, topic: str, t_ns: int, message) -> None:
        """A Foxglove message on its typed channel (opened on first use)."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = _TYPED_CHANNELS[type(message).__name__](topic, context=self._context)
        channel.log(message, log_time=t_ns)

    def _json(self, topic: str, schema_name: str, t_ns: int, data: bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            schema = Schema(
                name=schema_name,
                encoding="jsonschema",
                data=json.dumps(S.JSON_SCHEMAS[schema_name], sort_keys=True).encode(),
            )
            channel = self._channels[topic] = Channel(
                topic, message_encoding="json", schema=schema, context=self._context
            )
        channel.log(data, log_time=t_ns)

    # --- topics --------------------------------------------------------------------------------
    @_queued
    def calibration(self, t_ns: int, camera: str, calib: dict) -> None:
        msg = CameraCalibration(
            timestamp=_stamp(t_ns),
            frame_id=S.camera_frame(camera),
            width=calib["width"],
            height=calib["height"],
            distortion_model=calib["distortion_model"],
            D=[float(v) for v in calib["D"]],
            K=[float(v) for v in calib["K"]],
            R=[float(v) for v in calib["R"]],
            P=[float(v) for v in calib["P"]],
        )
        self._log(S.calibration_topic(camera), t_ns, msg)

    @_queued
    def image(self, t_ns: int, camera: str, rgb: np.ndarray, segmentation: np.ndarray) -> None:
        """The RGB frame (png) and its segmentation (mono8) at one push boundary."""
        frame, stamp = S.camera_frame(camera), _stamp(t_ns)
        self._log(
            S.image_topic(camera),
            t_ns,
            CompressedImage(timestamp=stamp, frame_id=frame, data=encode_png(rgb), format="png"),
        )
        seg = np.ascontiguousarray(segmentation, dtype=np.uint8)
        self._log(
            S.segmentation_topic(camera),
            t_ns,
            RawImage(
                timestamp=stamp,
                frame_id=frame,
                width=seg.shape[1],
                height=seg.shape[0],
                encoding="mono8",
                step=seg.shape[1],
                data=seg.tobytes(),
            ),
        )

    @_queued
    def static_frames(
        self, t_ns: int, cameras: dict[str, tuple[np.ndarray, np.ndarray]], robot_base: tuple[np.ndarray, np.ndarray]
    ) -> None:
        """/tf: world -> each camera's optical frame (position, xyzw) and world -> robot base (position, wxyz)."""
        names = [S.camera_frame(name) for name in cameras] + [S.ROBOT_BASE_FRAME]
        rows = [np.r_[np.asarray(pos, float), np.asarray(q, float)].tolist() for pos, q in cameras.values()]
        rows.append(np.r_[np.asarray(robot_base[0], float), wxyz_to_xyzw(robot_base[1])].tolist())
        self._log(S.TF_TOPIC, t_ns, _world_transforms(_stamp(t_ns), rows, names.__getitem__))

    @_queued
    def objects(self, t_ns: int, poses: np.ndarray) -> None:
        """/objects: (N, 7) positions and wxyz quaternions."""
        self._log(S.OBJECTS_TOPIC, t_ns, _world_transforms(_stamp(t_ns), _xyzw_rows(poses), S.object_frame))

    @_queued
    def control(
        self,
        t_ns: Sequence[int],
        ee_pos: np.ndarray,
        ee_quat_wxyz: np.ndarray,
        ee_target: np.ndarray,
        joint_names: Sequence[str],
        joint_position: np.ndarray,
        joint_velocity: np.ndarray,
        joint_target: np.ndarray,
        object_poses: np.ndarray,
    ) -> None:
        """One push's control-rate topics, step k (row k of each array) at t_ns[k]: /robot/ee_pose (grip
        site), /robot/ee_target (where the IK aimed it; orientation as the pose's), /robot/joint_states
        and, for the steps that `object_poses` (M, N, 7) has rows for, /objects; in that order per step.

        Joint states are JSON printed by orjson: `json.dumps` spent most of the message's time printing
        its 21 floats. The same numbers come back (shortest round-trip form); a non-finite value is
        written as null, since JSON has no NaN."""
        pos, target = np.asarray(ee_pos, dtype=float).tolist(), np.asarray(ee_target, dtype=float).tolist()
        quat = wxyz_to_xyzw(ee_quat_wxyz).tolist()
        q, qd, q_target = (np.asarray(a, dtype=float).tolist() for a in (joint_position, joint_velocity, joint_target))
        objects = _xyzw_rows(object_poses)
        frames = [S.object_frame(i) for i in range(len(objects[0]) if objects else 0)].__getitem__
        names = list(joint_names)
        for k, t in enumerate(t_ns):
            stamp, (qx, qy, qz, qw) = _stamp(t), quat[k]
            orientation = Quaternion(x=qx, y=qy, z=qz, w=qw)
            for topic, (x, y, z) in ((S.EE_POSE_TOPIC, pos[k]), (S.EE_TARGET_TOPIC, target[k])):
                pose = Pose(position=Vector3(x=x, y=y, z=z), orientation=orientation)
                self._log(topic, t, PoseInFrame(timestamp=stamp, frame_id=S.WORLD_FRAME, pose=pose))
            state = {"name": names, "position": q[k], "velocity": qd[k], "target": q_target[k]}
            self._json(S.JOINT_STATES_TOPIC, S.JOINT_STATES_SCHEMA_NAME, t, orjson.dumps(state))
            if k < len(objects):
                self._log(S.OBJECTS_TOPIC, t, _world_transforms(stamp, objects[k], frames))

    def push(self, t_ns: int, record: dict) -> None:
        """/push: one attempt, in the layout of schema.PUSH_SCHEMA (checked, and printed, now)."""
        _require(record, S.PUSH_SCHEMA, "push record")
        self._later(self._json, S.PUSH_TOPIC, S.PUSH_SCHEMA_NAME, t_ns, _json_bytes(record))

    @_queued
    def goal(self, t_ns: int, camera: str, rgb: np.ndarray, poses: np.ndarray) -> None:
        """A planning episode's goal: the image the planner sees, and the object poses (N, 7, wxyz) behind it."""
        stamp = _stamp(t_ns)
        self._log(
            S.GOAL_IMAGE_TOPIC,
            t_ns,
            CompressedImage(timestamp=stamp, frame_id=S.camera_frame(camera), data=encode_png(rgb), format="png"),
        )
        self._log(S.GOAL_OBJECTS_TOPIC, t_ns, _world_transforms(stamp, _xyzw_rows(poses), S.goal_object_frame))

    def plan_step(self, t_ns: int, record: dict) -> None:
        """/planning/step: one decision, in the layout of schema.PLAN_STEP_SCHEMA (checked, and printed, now)."""
        _require(record, S.PLAN_STEP_SCHEMA, "plan step record")
        self._later(self._json, S.PLAN_STEP_TOPIC, S.PLAN_STEP_SCHEMA_NAME, t_ns, _json_bytes(record))

    # --- lifecycle -----------------------------------------------------------------------------
    def finish(self) -> Path:
        """Write what is queued and the summary, and publish the .partial file under the final name
        (runfolder.atomic_path); returns the path. A failure (or Ctrl-C) before the rename removes it."""
        try:
            with atomic_path(self.final_path, self.partial_path):
                self.flush()
                writer, self._writer = self._writer, None
                failures = _SINK_FAILURES.count
                try:
                    writer.close()
                except RuntimeError as exc:  # the SDK's I/O error (FoxgloveError), without its errno
                    message = _SINK_FAILURES.last if _SINK_FAILURES.count != failures else str(exc)
                    raise _write_error(self.partial_path, message, exc) from exc
        except BaseException:
            self.discard()
            raise
        return self.final_path

    def discard(self) -> None:
        self._queue, self._queued_bytes = [], 0
        if self._writer is not None:
            with contextlib.suppress(RuntimeError):  # a sink that failed to write fails to close too
                self._writer.close()
            self._writer = None
        self.partial_path.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.discard()
