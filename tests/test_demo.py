"""The demo that `make demo` runs: collect, check, plan with the shipped model, pictures and recordings."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import REPO

pytestmark = pytest.mark.slow


def _run(*args: str, cwd=REPO):
    return subprocess.run(
        [sys.executable, "-m", "kinet_manip.demo", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_the_demo_runs_the_whole_loop_and_names_what_it_wrote(tmp_path):
    out = tmp_path / "demo"
    proc = _run("--episodes", "2", "--pushes", "2", "--steps", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "every file passes" in proc.stdout and "4/4 done" in proc.stdout
    for name in ("pushes.png", "episodes.rrd", "plan.rrd", "plan/distance.png", "plan/graphmpc/episode_000000.png"):
        assert (out / name).is_file() and str(out / name) in proc.stdout, name
    assert len(list((out / "data").glob("episode_*.mcap"))) == 2
    summary = json.loads((out / "plan" / "summary.json").read_text())
    assert len(summary["planners"]["graphmpc"]["episode_files"]) == 1
    assert "python -m rerun " in proc.stdout  # the venv's interpreter, runnable without activating it


def test_demo_bad_input_is_one_line_and_exit_2(tmp_path):
    proc = _run("--episodes", "0", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--episodes must be at least 1, got 0" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "x").exists()
