"""Robot files: every arm in robots/ loads, a bad file or name is one line naming the field, and an
episode records the arm that pushed and that arm's joint names."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest

from kinet_manip.errors import ConfigError
from kinet_manip.sim.robot import ROBOTS_DIR, RobotFileError, load_robot, robot_names


def test_every_robot_file_loads_into_the_same_fields():
    assert robot_names() == ("panda", "sawyer", "ur5e")
    specs = {name: load_robot(name) for name in robot_names()}
    assert {s.robosuite for s in specs.values()} == {"Panda", "Sawyer", "UR5e"}
    for name, spec in specs.items():
        assert spec.name == name and len(spec.home) == 3 and spec.kp > 0
    assert dataclasses.replace(specs["sawyer"], name="x") != specs["sawyer"]


def _broken(tmp_path: Path, old: str, new: str) -> Path:
    text = (ROBOTS_DIR / "panda.toml").read_text()
    assert old in text
    path = tmp_path / "arm.toml"
    path.write_text(text.replace(old, new))
    return path


BAD = [
    ("kp = 1000.0", "", "[control] kp is missing; it must be a number"),
    ("kp = 1000.0", 'kp = "high"', "[control] kp must be a number, got 'high'"),
    (
        "push_speed = 0.17",
        "push_speed = 0.17\nspeed = 2.0",
        "[motion] speed is not a robot setting; allowed: home, push_height",
    ),
    ("home = [-0.30, 0.0, 0.35]", "home = [-0.30, 0.0]", "[motion] home must be [x, y, z] in metres"),
    ('robosuite = "Panda"', "robosuite = 7", "robosuite must be a robosuite robot name"),
    ("kp = 1000.0", "kp = 1e9", "kp must be a number >= 50.0 and <= 5000.0"),
]


@pytest.mark.parametrize("old, new, words", BAD, ids=[b[2].split(" must")[0].split(" is")[0] for b in BAD])
def test_a_bad_robot_file_exits_2_with_one_line_naming_the_field_and_writes_nothing(tmp_path, capsys, old, new, words):
    from kinet_manip.collect import main as collect_main

    path = _broken(tmp_path, old, new)
    with pytest.raises(RobotFileError, match=r"^arm.toml: ") as info:
        load_robot(str(path))
    assert isinstance(info.value, ConfigError) and words in str(info.value)
    out = tmp_path / "data"
    assert collect_main(["--robot", str(path), "--episodes", "1", "--pushes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and "Traceback" not in err
    assert not out.exists()


def test_an_unknown_robot_lists_the_arms_there_are(capsys):
    from kinet_manip.plan import main as plan_main

    assert plan_main(["--robot", "ur10", "--episodes", "1", "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--robot: robot must be one of panda, sawyer, ur5e" in err and "'ur10'" in err


def test_a_robot_file_outside_robots_is_named_by_its_path(tmp_path):
    path = tmp_path / "my_arm.toml"
    shutil.copy(ROBOTS_DIR / "sawyer.toml", path)
    assert load_robot(str(path)).name == "my_arm"
    with pytest.raises(RobotFileError, match="does not exist"):
        load_robot(str(tmp_path / "none.toml"))


@pytest.mark.slow
def test_an_episode_records_its_arm_and_the_arm_s_own_joint_names(tmp_path):
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.data.reader import open_episode
    from kinet_manip.sim.config import WorldConfig

    names = {}
    for robot in ("sawyer", "panda"):
        (tmp_path / robot).mkdir()
        write_episode(
            CollectConfig(WorldConfig(cameras=("top",), image_size=32, robot=robot), pushes=1, seed=3),
            0,
            tmp_path / robot,
        )
        ep = open_episode(tmp_path / robot / "episode_000000.mcap")
        assert ep.metadata["robot"] == robot
        names[robot] = ep.joint_names
    assert names["sawyer"][0] == "robot0_right_j0" and names["panda"][0] == "robot0_joint1"
    assert len(names["sawyer"]) == len(names["panda"]) == 7
