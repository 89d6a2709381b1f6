"""A full disk during collect (local and on Ray), train, plan, evaluate and replay --rerun: one line naming
what could not be written, what is kept and the command that continues, exit code 74, no traceback, no
partial file, and what was kept still reads."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from kinet_manip.cli import DISK_FULL
from kinet_manip.learn.checkpoint import load_checkpoint

pytestmark = pytest.mark.slow  # collects and trains in processes of their own

REPO = Path(__file__).resolve().parents[1]
TINY = ["--keypoints", "4", "--feature-channels", "8", "--map-size", "8", "--batch-size", "4"]


@pytest.fixture
def small_disk(tmp_path):
    """A folder on a tmpfs of a given size (in KiB), unmounted afterwards; skipped where mounting is not allowed."""
    mounted = []

    def make(kib: int) -> Path:
        where = tmp_path / f"disk{len(mounted)}"
        where.mkdir()
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={kib}k", "tmpfs", str(where)], capture_output=True, text=True
        )
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
        mounted.append(where)
        return where

    yield make
    for where in mounted:
        subprocess.run(["umount", str(where)], check=False)


def _run(module: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", f"kinet_manip.{module}", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )


def _one_line_of_advice(done: subprocess.CompletedProcess, prog: str) -> str:
    assert done.returncode == DISK_FULL, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) <= 5 and "Traceback" not in done.stderr, done.stderr
    error = [line for line in lines if line.startswith(f"python -m kinet_manip.{prog}: error: ")]
    assert len(error) == 1 and "No space left on device writing " in error[0], done.stderr
    return error[0]


def test_collect_on_a_full_disk_keeps_its_finished_episodes_and_says_how_to_go_on(small_disk):
    out = small_disk(400) / "data"
    done = _run("collect", "--episodes", "8", "--pushes", "5", "--image-size", "32", "--seed", "3", "--out", str(out))
    error = _one_line_of_advice(done, "collect")
    finished = sorted(out.glob("episode_*.mcap"))
    assert 1 <= len(finished) < 8 and f"{len(finished)} finished episodes are kept in {out}" in error, error
    assert error.endswith(f"python -m kinet_manip.collect --out {out} --resume")
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p.name != ".lock"]  # no .partial, no temp file
    check = _run("replay", str(out), "--check")
    assert check.returncode == 0 and "check: all files pass" in check.stdout, check.stdout + check.stderr


def test_a_ray_node_without_room_for_its_episode_stops_the_collection_as_a_full_disk(small_disk, tmp_path):
    """A task records into its node's temporary folder (TMPDIR; Ray's own files stay in RAY_TMPDIR): when that
    is full, the collection stops with the same one line, instead of failing every episode in turn."""
    import os

    pytest.importorskip("ray")
    out = tmp_path / "data"
    args = ["--episodes", "3", "--pushes", "4", "--cameras", "top", "--seed", "9", "--workers", "1", "--backend", "ray"]
    env = os.environ | {"TMPDIR": str(small_disk(64)), "RAY_TMPDIR": tempfile.gettempdir()}
    done = _run("collect", *args, "--out", str(out), env=env)
    error = _one_line_of_advice(done, "collect")
    assert "on the Ray node that ran it; 0 finished episodes are kept" in error, error
    assert error.endswith(f"python -m kinet_manip.collect --out {out} --resume")


def test_plan_on_a_full_disk_keeps_its_finished_episodes_and_says_how_to_go_on(small_disk):
    out = small_disk(300) / "run"
    done = _run("plan", "--episodes", "4", "--steps", "6", "--candidates", "32", "--out", str(out))
    error = _one_line_of_advice(done, "plan")
    assert f"finished episodes are kept in {out}" in error and error.endswith(
        f"python -m kinet_manip.plan --out {out} --resume"
    )
    episodes = out / "graphmpc"
    assert 1 <= len(list(episodes.glob("episode_*.mcap"))) < 4
    assert not [p for p in episodes.iterdir() if p.name.startswith(".")]
    check = _run("replay", str(episodes), "--check")
    assert check.returncode == 0 and "check: all files pass" in check.stdout, check.stdout + check.stderr


def test_evaluate_on_a_full_disk_names_the_file_and_the_command_that_continues(small_disk):
    out = small_disk(200) / "ws"
    done = _run("evaluate", "--scale", "tiny", "--only", "table1", "--out", str(out))
    error = _one_line_of_advice(done, "evaluate")
    assert f"finished parts are kept in {out}" in error, error
    assert error.endswith(f"python -m kinet_manip.evaluate --scale tiny --only table1 --out {out}")
    assert not [p for p in out.rglob(".*") if p.name != ".lock"]


def test_train_on_a_full_disk_keeps_a_loadable_last_checkpoint(blocks32, small_disk):
    run = small_disk(160) / "run"
    done = _run(
        "train",
        "--data",
        str(blocks32),
        "--out",
        str(run),
        "--max-steps",
        "200",
        "--checkpoint-every",
        "1",
        "--threads",
        "1",
        *TINY,
    )
    error = _one_line_of_advice(done, "train")
    assert error.endswith(f"python -m kinet_manip.train --out {run} --resume"), error
    assert not [p for p in run.iterdir() if p.name.startswith(".") and p.name != ".lock"]
    if (run / "last.pt").exists():
        step = load_checkpoint(run / "last.pt")["step"]
        assert f"{run / 'last.pt'} holds step {step}" in error, error
    else:
        assert "no checkpoint was written yet" in error, error


def test_a_recording_on_a_full_disk_is_not_left_half_written(blocks32, small_disk):
    out = small_disk(64) / "episodes.rrd"
    done = _run("replay", str(blocks32), "--rerun", str(out))
    error = _one_line_of_advice(done, "replay")
    assert f"writing {out}" in error and not list(out.parent.iterdir()), error
    assert error.endswith(f"python -m kinet_manip.replay {blocks32} --rerun {out}"), error
