"""The MCAP episode contract, defined once: topics, schemas, names, units.

Every writer, reader, checker and viewer takes its names from here. Imports neither torch nor
robosuite.
"""

from __future__ import annotations

from dataclasses import dataclass

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

FORMAT = "kinet_manip.episode"
FORMAT_VERSION = 1
METADATA_NAME = "episode"
EPISODE_GLOB = "episode_*.mcap"
PARTIAL_GLOB = ".episode_*.mcap.partial"  # partial_name of any index
DATASET_INDEX = "dataset.json"
MCAP_MAGIC = b"\x89MCAP0\r\n"

WORLD_FRAME = "world"
ROBOT_BASE_FRAME = "robot_base"


def episode_name(index: int) -> str:
    return f"episode_{index:06d}.mcap"


def partial_name(index: int) -> str:
    """Where an episode is written until it is finished, flushed, fsynced and renamed."""
    return f".{episode_name(index)}.partial"


def camera_frame(camera: str) -> str:
    return f"camera_{camera}_optical"


def object_frame(index: int) -> str:
    return f"object_{index}"


def image_topic(camera: str) -> str:
    return f"/camera/{camera}/image"


def calibration_topic(camera: str) -> str:
    return f"/camera/{camera}/calibration"


def segmentation_topic(camera: str) -> str:
    return f"/camera/{camera}/segmentation"


# The segmentation's labels (mono8): 0 is the background, i + 1 is object i, ROBOT_LABEL is the arm.
ROBOT_LABEL = 255


PUSH_TOPIC = "/push"
TF_TOPIC = "/tf"
OBJECTS_TOPIC = "/objects"
EE_POSE_TOPIC = "/robot/ee_pose"
EE_TARGET_TOPIC = "/robot/ee_target"
JOINT_STATES_TOPIC = "/robot/joint_states"
GOAL_IMAGE_TOPIC = "/planning/goal_image"
GOAL_OBJECTS_TOPIC = "/planning/goal_objects"
PLAN_STEP_TOPIC = "/planning/step"


def goal_object_frame(index: int) -> str:
    return f"goal_object_{index}"


_POINT2 = {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}
_POINT3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_NUMBERS = {"type": "array", "items": {"type": "number"}}

PUSH_SCHEMA_NAME = "kinet_manip.Push"
TOUCHED = "touched_object"  # the reason of an executed push cut short: the gripper met an object on its way down
PUSH_SCHEMA = {
    "title": PUSH_SCHEMA_NAME,
    "description": "One push attempt. Pixels are (u, v) of `camera`, world points (x, y, z) in metres; "
    "an executed push goes from image boundary k to k + 1, where k counts executed pushes before it.",
    "type": "object",
    "properties": {
        "index": {"type": "integer", "description": "attempt number within the episode, from 0"},
        "camera": {"type": "string"},
        "start_px": _POINT2,
        "end_px": _POINT2,
        "start_world": _POINT3,
        "end_world": _POINT3,
        "executed": {"type": "boolean"},
        "reason": {
            "type": ["string", "null"],
            "description": "why the push was rejected; for an executed one, null if it ran "
            "to its end, or touched_object if the gripper met an object on its way down and the arm lifted "
            "and went home",
        },
    },
    "required": ["index", "camera", "start_px", "end_px", "start_world", "end_world", "executed", "reason"],
}

JOINT_STATES_SCHEMA_NAME = "kinet_manip.JointStates"
JOINT_STATES_SCHEMA = {
    "title": JOINT_STATES_SCHEMA_NAME,
    "description": "Arm joint positions (rad), velocities (rad/s) and the controller's absolute targets (rad).",
    "type": "object",
    "properties": {
        "name": {"type": "array", "items": {"type": "string"}},
        "position": _NUMBERS,
        "velocity": _NUMBERS,
        "target": _NUMBERS,
    },
    "required": ["name", "position", "velocity", "target"],
}

_PUSHES = {"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}}
_PIXELS = {"type": "array", "items": _POINT2}

UNSCORED = -1e9  # a PlanStep score for a candidate that got none (the oracle could not try it): JSON has no -inf
PLAN_STEP_SCHEMA_NAME = "kinet_manip.PlanStep"
PLAN_STEP_SCHEMA = {
    "title": PLAN_STEP_SCHEMA_NAME,
    "description": "One closed-loop planning decision, logged when it is made (before its push). Pixels are "
    "(u, v) of `camera`; scores are the planner's (higher is better); distances (m) are evaluation only.",
    "type": "object",
    "properties": {
        "step": {"type": "integer", "description": "decision number within the episode, from 0"},
        "planner": {"type": "string"},
        "camera": {"type": "string"},
        "candidates": _PUSHES,
        "scores": {**_NUMBERS, "description": "one per candidate; UNSCORED (-1e9) for one that got no score"},
        "chosen": {
            "type": ["integer", "null"],
            "description": "index into candidates of the executed push; null if none could be executed",
        },
        "tried": {
            "type": "integer",
            "description": "candidates tried (best first) until one passed the push primitive's checks",
        },
        "keypoints": _PIXELS,
        "goal_keypoints": _PIXELS,
        "predicted_keypoints": _PIXELS,
        "plan_seconds": {"type": "number"},
        "distances_before": _NUMBERS,
        "history": _NUMBERS,
    },
    "required": [
        "step",
        "planner",
        "camera",
        "candidates",
        "scores",
        "chosen",
        "tried",
        "keypoints",
        "goal_keypoints",
        "predicted_keypoints",
        "plan_seconds",
        "distances_before",
        "history",
    ],
}

JSON_SCHEMAS = {
    PUSH_SCHEMA_NAME: PUSH_SCHEMA,
    JOINT_STATES_SCHEMA_NAME: JOINT_STATES_SCHEMA,
    PLAN_STEP_SCHEMA_NAME: PLAN_STEP_SCHEMA,
}
PROTOBUF_TYPES = {
    t.DESCRIPTOR.full_name: t for t in (CompressedImage, CameraCalibration, RawImage, FrameTransforms, PoseInFrame)
}


@dataclass(frozen=True)
class Topic:
    """A topic of the contract: its schema, its encoding and whether every episode must have it."""

    name: str
    schema: str
    encoding: str  # "protobuf" or "json"
    required: bool = True


def camera_topics(camera: str) -> list[Topic]:
    return [
        Topic(image_topic(camera), "foxglove.CompressedImage", "protobuf"),
        Topic(calibration_topic(camera), "foxglove.CameraCalibration", "protobuf"),
        Topic(segmentation_topic(camera), "foxglove.RawImage", "protobuf"),
    ]


def episode_topics(cameras: list[str] | tuple[str, ...]) -> list[Topic]:
    """Every topic an episode with these cameras holds. Robot topics exist only once a push ran."""
    topics = [t for camera in cameras for t in camera_topics(camera)]
    return topics + [
        Topic(PUSH_TOPIC, PUSH_SCHEMA_NAME, "json"),
        Topic(TF_TOPIC, "foxglove.FrameTransforms", "protobuf"),
        Topic(OBJECTS_TOPIC, "foxglove.FrameTransforms", "protobuf"),
        Topic(EE_POSE_TOPIC, "foxglove.PoseInFrame", "protobuf", required=False),
        Topic(EE_TARGET_TOPIC, "foxglove.PoseInFrame", "protobuf", required=False),
        Topic(JOINT_STATES_TOPIC, JOINT_STATES_SCHEMA_NAME, "json", required=False),
    ]


def planning_topics() -> list[Topic]:
    """What a closed-loop planning episode (python -m kinet_manip.plan) adds to episode_topics."""
    return [
        Topic(GOAL_IMAGE_TOPIC, "foxglove.CompressedImage", "protobuf"),
        Topic(GOAL_OBJECTS_TOPIC, "foxglove.FrameTransforms", "protobuf"),
        Topic(PLAN_STEP_TOPIC, PLAN_STEP_SCHEMA_NAME, "json"),
    ]


def seconds_to_ns(t: float) -> int:
    """Simulation seconds since the episode start to an MCAP log time."""
    return int(round(t * 1e9))
