"""Every command of the README's ten-minute tour runs as written, on tiny sizes and in a temporary folder."""

from __future__ import annotations

import re
import shlex
import subprocess

import pytest
from conftest import REPO

pytestmark = pytest.mark.slow

TINY = [
    ("--episodes 20", "--episodes 2"),
    ("--pushes 30", "--pushes 4"),
    ("--time-limit 5", "--max-steps 2 --batch-size 4"),
    ("--episodes 2 --out", "--episodes 1 --steps 2 --out"),
]


def tour_commands() -> list[str]:
    """The tour's code block, one command per line, comments dropped."""
    text = (REPO / "README.md").read_text()
    block = re.search(r"## A ten-minute tour.*?```\n(.*?)```", text, re.S).group(1)
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.startswith(".venv/bin/python")]


def test_every_tour_command_runs_as_written(tmp_path):
    commands = tour_commands()
    assert len(commands) >= 6 and all(" -m kinet_manip." in c for c in commands)
    for command in commands:
        for big, small in TINY:
            command = command.replace(big, small)
        command = command.replace("logs/", f"{tmp_path}/")
        argv = shlex.split(command)
        argv[0] = str(REPO / argv[0])
        done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, (command, done.stderr[-1500:])
    assert (tmp_path / "tour" / "episodes.rrd").is_file() and (tmp_path / "runs" / "tour" / "model.rrd").is_file()
    assert (tmp_path / "plan" / "tour" / "summary.json").is_file() and (
        tmp_path / "plan" / "mine" / "summary.json"
    ).is_file()
