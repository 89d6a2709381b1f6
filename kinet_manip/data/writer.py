"""Writes one episode as MCAP, crash-safely: a hidden .partial file, renamed only when complete.

The writer speaks the contract of `data/schema.py` in numpy terms (images as arrays, poses as
position + quaternion) and does the Foxglove conversions; quaternions arrive in MuJoCo's (w, x, y, z)
order and are written (x, y, z, w).
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from PIL import Image

from kinet_manip.data import schema as S
from kinet_manip.runfolder import fsync_dir


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def encode_png(rgb: np.ndarray) -> bytes:
    """Lossless PNG bytes of an (H, W, 3) uint8 image (compress level 1: 64 px frames gain nothing from more)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def _set_stamp(stamp: Timestamp, t_ns: int) -> None:
    stamp.seconds, stamp.nanos = divmod(t_ns, 1_000_000_000)


def _present(*messages) -> None:
    """Mark sub-messages as set even while all their fields are zero, as passing them to a constructor
    does, so that a message filled in place serialises to the bytes of one built anew."""
    for m in messages:
        m.SetInParent()


def _transform(stamp: Timestamp, parent: str, child: str, pos: Sequence[float], quat_xyzw: Sequence[float]) -> FrameTransform:
    x, y, z = (float(v) for v in pos)
    qx, qy, qz, qw = (float(v) for v in quat_xyzw)
    return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=x, y=y, z=z), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))


class EpisodeWriter:
    """One episode file. Use as a context manager: a clean exit finishes and publishes the file
    under its final name; an exception leaves only the .partial file (removed by `discard`)."""

    def __init__(self, out_dir: Path, index: int, metadata: dict) -> None:
        self.out_dir = Path(out_dir)
        self.index = index
        self.final_path = self.out_dir / S.episode_name(index)
        self.partial_path = self.out_dir / S.partial_name(index)
        self._channels: dict[str, int] = {}
        self._json_schemas: dict[str, int] = {}
        self._proto_schemas: dict[str, int] = {}
        self.bytes_by_topic: dict[str, int] = {}
        # Control-rate messages, filled in place each step: building their nested messages anew took
        # two thirds of their logging time, for the same bytes.
        self._pose = PoseInFrame(frame_id=S.WORLD_FRAME)
        _present(self._pose.timestamp, self._pose.pose.position, self._pose.pose.orientation)
        self._objects = FrameTransforms()
        self._file = None
        try:  # a Ctrl-C here comes before __enter__, so __exit__ would never remove the file
            self._file = open(self.partial_path, "wb")
            self._writer = Writer(self._file, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
            self._writer.start(profile="", library=f"kinet_manip episode v{S.FORMAT_VERSION}")
            self._writer.add_metadata(S.METADATA_NAME, self._metadata_record(metadata))
        except BaseException:
            self.discard()
            raise

    @staticmethod
    def _metadata_record(metadata: dict) -> dict[str, str]:
        record = {"format": S.FORMAT, "format_version": str(S.FORMAT_VERSION)}
        for key, value in metadata.items():
            record[key] = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        return record

    # --- channels ------------------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str, encoding: str) -> int:
        channel = self._channels.get(topic)
        if channel is not None:
            return channel
        if encoding == "json":
            schema_id = self._json_schemas.get(schema_name)
            if schema_id is None:
                data = json.dumps(S.JSON_SCHEMAS[schema_name], sort_keys=True).encode()
                schema_id = self._writer.register_schema(schema_name, SchemaEncoding.JSONSchema, data)
                self._json_schemas[schema_name] = schema_id
            message_encoding = MessageEncoding.JSON
        else:
            schema_id = self._proto_schemas.get(schema_name)
            if schema_id is None:
                schema_id = register_schema(self._writer, S.PROTOBUF_TYPES[schema_name])
                self._proto_schemas[schema_name] = schema_id
            message_encoding = MessageEncoding.Protobuf
        channel = self._writer.register_channel(topic=topic, message_encoding=message_encoding, schema_id=schema_id)
        self._channels[topic] = channel
        return channel

    def _write(self, topic: str, schema_name: str, encoding: str, t_ns: int, payload: bytes) -> None:
        channel = self._channel(topic, schema_name, encoding)
        self._writer.add_message(channel_id=channel, log_time=t_ns, publish_time=t_ns, data=payload)
        self.bytes_by_topic[topic] = self.bytes_by_topic.get(topic, 0) + len(payload)

    def _proto(self, topic: str, t_ns: int, message) -> None:
        self._write(topic, type(message).DESCRIPTOR.full_name, "protobuf", t_ns, message.SerializeToString())

    def _json(self, topic: str, schema_name: str, t_ns: int, payload: dict) -> None:
        self._write(topic, schema_name, "json", t_ns, json.dumps(payload, separators=(",", ":")).encode())

    # --- topics --------------------------------------------------------------------------------
    def calibration(self, t_ns: int, camera: str, calib: dict) -> None:
        msg = CameraCalibration(
            timestamp=_stamp(t_ns),
            frame_id=S.camera_frame(camera),
            width=calib["width"],
            height=calib["height"],
            distortion_model=calib["distortion_model"],
            D=calib["D"],
            K=calib["K"],
            R=calib["R"],
            P=calib["P"],
        )
        self._proto(S.calibration_topic(camera), t_ns, msg)

    def image(self, t_ns: int, camera: str, rgb: np.ndarray, segmentation: np.ndarray) -> None:
        """The RGB frame (png) and its segmentation (mono8) at one push boundary."""
        frame = S.camera_frame(camera)
        self._proto(S.image_topic(camera), t_ns, CompressedImage(timestamp=_stamp(t_ns), frame_id=frame, data=encode_png(rgb), format="png"))
        seg = np.ascontiguousarray(segmentation, dtype=np.uint8)
        raw = RawImage(
            timestamp=_stamp(t_ns), frame_id=frame, width=seg.shape[1], height=seg.shape[0], encoding="mono8", step=seg.shape[1], data=seg.tobytes()
        )
        self._proto(S.segmentation_topic(camera), t_ns, raw)

    def static_frames(self, t_ns: int, cameras: dict[str, tuple[np.ndarray, np.ndarray]], robot_base: tuple[np.ndarray, np.ndarray]) -> None:
        """/tf: world -> each camera's optical frame (position, xyzw) and world -> robot base (position, wxyz)."""
        stamp = _stamp(t_ns)
        transforms = [_transform(stamp, S.WORLD_FRAME, S.camera_frame(name), pos, q) for name, (pos, q) in cameras.items()]
        transforms.append(_transform(stamp, S.WORLD_FRAME, S.ROBOT_BASE_FRAME, robot_base[0], wxyz_to_xyzw(robot_base[1])))
        self._proto(S.TF_TOPIC, t_ns, FrameTransforms(transforms=transforms))

    def objects(self, t_ns: int, poses: np.ndarray) -> None:
        """/objects: (N, 7) positions and wxyz quaternions."""
        rows = np.concatenate([poses[:, :3], wxyz_to_xyzw(poses[:, 3:7])], axis=1).tolist()  # plain floats, once
        msg = self._objects
        while len(msg.transforms) < len(rows):
            tr = msg.transforms.add(parent_frame_id=S.WORLD_FRAME, child_frame_id=S.object_frame(len(msg.transforms)))
            _present(tr.timestamp, tr.translation, tr.rotation)
        del msg.transforms[len(rows):]
        for tr, (x, y, z, qx, qy, qz, qw) in zip(msg.transforms, rows):
            _set_stamp(tr.timestamp, t_ns)
            p, q = tr.translation, tr.rotation
            p.x, p.y, p.z = x, y, z
            q.x, q.y, q.z, q.w = qx, qy, qz, qw
        self._proto(S.OBJECTS_TOPIC, t_ns, msg)

    def ee(self, t_ns: int, pos: np.ndarray, quat_wxyz: np.ndarray, target: np.ndarray) -> None:
        """/robot/ee_pose (grip site) and /robot/ee_target (where the IK aimed it; orientation as the pose's)."""
        msg = self._pose
        _set_stamp(msg.timestamp, t_ns)
        q = msg.pose.orientation
        q.x, q.y, q.z, q.w = wxyz_to_xyzw(quat_wxyz).tolist()
        p = msg.pose.position
        for topic, xyz in ((S.EE_POSE_TOPIC, pos), (S.EE_TARGET_TOPIC, target)):
            p.x, p.y, p.z = np.asarray(xyz, dtype=float).tolist()
            self._proto(topic, t_ns, msg)

    def joints(self, t_ns: int, names: Sequence[str], position: np.ndarray, velocity: np.ndarray, target: np.ndarray) -> None:
        payload = {
            "name": list(names),
            "position": np.asarray(position, dtype=float).tolist(),
            "velocity": np.asarray(velocity, dtype=float).tolist(),
            "target": np.asarray(target, dtype=float).tolist(),
        }
        self._json(S.JOINT_STATES_TOPIC, S.JOINT_STATES_SCHEMA_NAME, t_ns, payload)

    def push(self, t_ns: int, record: dict) -> None:
        """/push: one attempt, in the layout of schema.PUSH_SCHEMA."""
        missing = [k for k in S.PUSH_SCHEMA["required"] if k not in record]
        if missing:
            raise ValueError(f"push record lacks {missing}")
        self._json(S.PUSH_TOPIC, S.PUSH_SCHEMA_NAME, t_ns, record)

    def goal(self, t_ns: int, camera: str, rgb: np.ndarray, poses: np.ndarray) -> None:
        """A planning episode's goal: the image the planner sees, and the object poses (N, 7, wxyz) behind it."""
        frame = S.camera_frame(camera)
        self._proto(S.GOAL_IMAGE_TOPIC, t_ns, CompressedImage(timestamp=_stamp(t_ns), frame_id=frame, data=encode_png(rgb), format="png"))
        quats = wxyz_to_xyzw(poses[:, 3:7])
        stamp = _stamp(t_ns)
        transforms = [_transform(stamp, S.WORLD_FRAME, S.goal_object_frame(i), p[:3], q) for i, (p, q) in enumerate(zip(poses, quats))]
        self._proto(S.GOAL_OBJECTS_TOPIC, t_ns, FrameTransforms(transforms=transforms))

    def plan_step(self, t_ns: int, record: dict) -> None:
        """/planning/step: one decision, in the layout of schema.PLAN_STEP_SCHEMA."""
        missing = [k for k in S.PLAN_STEP_SCHEMA["required"] if k not in record]
        if missing:
            raise ValueError(f"plan step record lacks {missing}")
        self._json(S.PLAN_STEP_TOPIC, S.PLAN_STEP_SCHEMA_NAME, t_ns, record)

    # --- lifecycle -----------------------------------------------------------------------------
    def finish(self) -> Path:
        """Write the summary, fsync, rename to the final name, fsync the folder; returns the path."""
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.partial_path, self.final_path)
        fsync_dir(self.out_dir)
        return self.final_path

    def discard(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.close()
        self.partial_path.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.discard()

