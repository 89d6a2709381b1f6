"""The arm as a part you can swap: one `robots/<name>.toml` per arm, read into a RobotSpec.

Everything arm-specific lives in the robot file: robosuite's robot and gripper, the grip site the IK
drives, contact excludes, the actuator gain and target lead, the IK costs, the home position of
the grip site, push heights and speeds. The push primitive, the arena and the task read a RobotSpec
and know no robot by name. Standard library only (tomllib), so configs can validate a robot name.

    spec = load_robot("panda")                 # robots/panda.toml
    spec = load_robot("path/to/my_arm.toml")   # any file with the same fields (docs/robots.md)
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from kinet_manip.errors import ConfigError
from kinet_manip.settings import number

ROBOTS_DIR = Path(__file__).resolve().parents[2] / "robots"


class RobotFileError(ConfigError):
    """A robot name that has no file, or a robot file with a missing, unknown or mistyped field."""


@dataclass(frozen=True)
class RobotSpec:
    """One arm, as its robot file gives it.

    name: the file's stem (sawyer, panda, ur5e); what episodes record as their arm
    robosuite: robosuite's robot class name (Sawyer, Panda, UR5e, ...)
    gripper: robosuite's gripper name, or "default" for the robot's own
    grip_site: the MuJoCo site the IK drives and the tracking is measured at
    contact_excludes: pairs of robot body names whose contact MuJoCo should ignore
    kp: joint-position gain of the arm's MuJoCo position actuators (times each joint's inertia, sim/scene.py)
    lead: joint targets are sent lead / sqrt(kp) seconds ahead, cancelling the actuators' lag
    position_cost, orientation_cost, posture_cost: mink task costs (grip-site position, gripper
        pointing down, the home posture)
    home: grip-site position at home: x, y in the world, z above the table top; outside both views
    push_height: grip site above the table top while pushing (m)
    clearance: kept above the tallest object while moving between pushes (m)
    push_speed: mean speed along the push line (m/s)
    vertical_speed: mean speed down to and up from push height (m/s)
    transfer_time: seconds from home to above the push, and back
    """

    name: str
    robosuite: str
    gripper: str
    grip_site: str
    contact_excludes: tuple[tuple[str, str], ...]
    kp: float
    lead: float
    position_cost: float
    orientation_cost: float
    posture_cost: float
    home: tuple[float, float, float]
    push_height: float
    clearance: float
    push_speed: float
    vertical_speed: float
    transfer_time: float

    def __post_init__(self) -> None:
        for name, low, high in (
            ("kp", 50.0, 5000.0),
            ("lead", 0.0, 10.0),
            ("position_cost", 0.0, None),
            ("orientation_cost", 0.0, None),
            ("posture_cost", 0.0, None),
            ("push_height", 0.0, 0.2),
            ("clearance", 0.0, 0.5),
            ("push_speed", 0.01, 1.0),
            ("vertical_speed", 0.01, 1.0),
            ("transfer_time", 0.1, 10.0),
        ):
            number(f"{self.name}.toml: {name}", getattr(self, name), low, high, error=RobotFileError)


# The file's layout: [table] -> {field: (type, what is allowed)}; top-level fields under "".
LAYOUT: dict[str, dict[str, tuple[type, str]]] = {
    "": {
        "robosuite": (str, 'a robosuite robot name such as "Sawyer"'),
        "gripper": (str, 'a robosuite gripper name or "default"'),
        "grip_site": (str, 'a MuJoCo site name such as "gripper0_right_grip_site"'),
        "contact_excludes": (list, "a list of [body, body] pairs"),
    },
    "control": {"kp": (float, "a number"), "lead": (float, "a number")},
    "ik": {
        "position_cost": (float, "a number"),
        "orientation_cost": (float, "a number"),
        "posture_cost": (float, "a number"),
    },
    "motion": {
        "home": (list, "[x, y, z] in metres"),
        "push_height": (float, "a number"),
        "clearance": (float, "a number"),
        "push_speed": (float, "a number"),
        "vertical_speed": (float, "a number"),
        "transfer_time": (float, "a number"),
    },
}


def robot_names() -> tuple[str, ...]:
    """The arms that have a file in robots/."""
    return tuple(sorted(p.stem for p in ROBOTS_DIR.glob("*.toml")))


def robot_file(robot: str) -> Path:
    """robots/<robot>.toml, or `robot` itself when it names a .toml file; RobotFileError otherwise."""
    path = Path(robot)
    if path.suffix == ".toml":
        if not path.is_file():
            raise RobotFileError(f"robot file {robot} does not exist")
        return path
    path = ROBOTS_DIR / f"{robot}.toml"
    if not path.is_file():
        raise RobotFileError(
            f"robot must be one of {', '.join(robot_names())} (files in {ROBOTS_DIR}) or a .toml file, got {robot!r}"
        )
    return path


def load_robot(robot: str) -> RobotSpec:
    """The RobotSpec of `robot` (a name in robots/ or a .toml path); RobotFileError naming the field
    and what is allowed for a missing, unknown or mistyped one."""
    path = robot_file(robot)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(f"{path.name}: not valid TOML ({exc})") from None
    values: dict[str, Any] = {"name": path.stem}
    for table, entries in LAYOUT.items():
        section = raw if not table else raw.get(table)
        where = f"{path.name}: " + (f"[{table}] " if table else "")
        if not isinstance(section, dict):
            raise RobotFileError(f"{path.name}: table [{table}] is missing (fields {', '.join(entries)})")
        unknown = sorted(set(section) - set(entries) - (set(LAYOUT) - {""} if not table else set()))
        if unknown:
            raise RobotFileError(f"{where}{unknown[0]} is not a robot setting; allowed: {', '.join(entries)}")
        for name, (kind, allowed) in entries.items():
            if name not in section:
                raise RobotFileError(f"{where}{name} is missing; it must be {allowed}")
            value = section[name]
            ok = (
                isinstance(value, (int, float)) and not isinstance(value, bool)
                if kind is float
                else isinstance(value, kind)
            )
            if not ok:
                raise RobotFileError(f"{where}{name} must be {allowed}, got {value!r}")
            values[name] = float(value) if kind is float else value
    values["home"] = _triple(path, values["home"])
    values["contact_excludes"] = _pairs(path, values["contact_excludes"])
    return RobotSpec(**{f.name: values[f.name] for f in fields(RobotSpec)})


def _triple(path: Path, value: list) -> tuple[float, float, float]:
    if len(value) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise RobotFileError(f"{path.name}: [motion] home must be [x, y, z] in metres, got {value!r}")
    return tuple(float(v) for v in value)  # type: ignore[return-value]


def _pairs(path: Path, value: list) -> tuple[tuple[str, str], ...]:
    if not all(isinstance(p, list) and len(p) == 2 and all(isinstance(b, str) for b in p) for p in value):
        raise RobotFileError(f"{path.name}: contact_excludes must be a list of [body, body] pairs, got {value!r}")
    return tuple((a, b) for a, b in value)
