"""The push demo that `make demo` runs: it pushes, reports, and refuses bad input in one line."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO


def _run(*args: str, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "kinet_manip.demo", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_demo_pushes_and_writes_its_picture(tmp_path):
    proc = _run("--pushes", "2", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "pushes executed" in proc.stdout and "line error median" in proc.stdout
    assert (tmp_path / "pushes_seed0.png").is_file()


def test_demo_bad_input_is_one_line_and_exit_2(tmp_path):
    proc = _run("--objects", "9", "--out", str(tmp_path / "x"))
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "objects" in proc.stderr and "9" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "x").exists()
