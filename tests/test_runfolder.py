"""Run folders: atomic writes, and one writer per folder (a second process is refused, a dead one's lock is taken)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from kinet_manip.errors import KinetError, RunFolderBusy
from kinet_manip.runfolder import LOCK_NAME, RunLock, atomic_write, is_empty, write_json_atomic

HOLD = (
    "import sys, time; from kinet_manip.runfolder import RunLock; "
    "RunLock(sys.argv[1], 'the holder').acquire(); print('held', flush=True); time.sleep(120)"
)


def hold(folder: Path) -> subprocess.Popen:
    """Another process holding `folder`'s lock until killed."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_atomic_writes_replace_whole_files_and_leave_no_temporaries(tmp_path):
    path = atomic_write(tmp_path / "a.txt", "one")
    atomic_write(path, b"two")
    write_json_atomic(tmp_path / "b.json", {"z": 1, "a": [1, 2]})
    assert path.read_text() == "two" and json.loads((tmp_path / "b.json").read_text()) == {"z": 1, "a": [1, 2]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.json"]


def test_a_second_process_is_refused_naming_the_holder_and_a_killed_holders_lock_is_taken(tmp_path):
    folder = tmp_path / "run"
    proc = hold(folder)
    try:
        with pytest.raises(RunFolderBusy, match=rf"{folder} is in use by process {proc.pid} \(the holder\)") as info:
            RunLock(folder, "me").acquire()
        assert isinstance(info.value, KinetError)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with RunLock(folder, "me"):  # the kernel dropped the dead holder's lock
        assert (folder / LOCK_NAME).read_text() == f"process {os.getpid()} (me)\n"
    assert is_empty(folder)  # the lock file alone does not make a folder a run


def test_a_second_collect_on_a_folder_in_use_exits_2_and_touches_nothing(tmp_path, capsys):
    from kinet_manip.collect import main as collect_main

    out = tmp_path / "data"
    out.mkdir()
    partial = out / ".episode_000000.mcap.partial"
    partial.write_bytes(b"being written by the other run")
    proc = hold(out)
    try:
        code = collect_main(["--episodes", "1", "--pushes", "1", "--out", str(out), "--resume"])
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"is in use by process {proc.pid}" in err, err
    assert sorted(p.name for p in out.iterdir()) == [
        ".episode_000000.mcap.partial",
        LOCK_NAME,
    ] and partial.read_bytes().startswith(b"being")


@pytest.mark.slow
def test_a_second_trainer_on_a_run_in_use_exits_2(blocks32, tmp_path, capsys):
    """The trainer takes the lock before its first write; a folder held by another process is refused."""
    from kinet_manip.train import main as train_main

    data = blocks32
    run = tmp_path / "run"
    proc = hold(run)
    try:
        code = train_main(
            [
                "--data",
                str(data),
                "--out",
                str(run),
                "--max-steps",
                "1",
                "--batch-size",
                "4",
                "--keypoints",
                "4",
                "--val-fraction",
                "0",
            ]
        )
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    err = capsys.readouterr().err
    assert code == 2 and err.strip().endswith(
        f"is in use by process {proc.pid} (the holder); wait for it to finish or stop it"
    ), err
    assert sorted(p.name for p in run.iterdir()) == [LOCK_NAME]


def test_the_holder_itself_is_not_refused(tmp_path):
    """A run re-checks its folder after taking the lock (collect does): its own lock is no obstacle."""
    from kinet_manip.runfolder import refuse_if_busy

    with RunLock(tmp_path / "run", "me"):
        refuse_if_busy(tmp_path / "run")


def _wait_for_lock(folder: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until `proc` holds `folder`'s lock (its pid in the lock file)."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lock = folder / LOCK_NAME
        if lock.is_file() and lock.read_text().startswith(f"process {proc.pid} "):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{proc.args} never took the lock of {folder}")


def _python_m(command: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *command],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )


def _second_is_refused_while_first_runs(args: list[str], folder: Path) -> None:
    """Start `python -m args`, wait until it holds `folder`, run the same with --resume beside it: the
    second must exit 2 with one line naming the first, and the first must then finish cleanly."""
    first = subprocess.Popen(
        [sys.executable, "-m", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    try:
        _wait_for_lock(folder, first)
        second = _python_m([*args, "--resume"])
        assert first.poll() is None, "the first run ended before the second was refused: the test proves nothing"
    finally:
        _, first_err = first.communicate(timeout=600)
    assert second.returncode == 2 and second.stderr.count("\n") == 1, second.stderr
    assert f"is in use by process {first.pid}" in second.stderr and "Traceback" not in second.stderr
    assert first.returncode == 0, first_err


@pytest.mark.slow
def test_two_real_collects_on_one_folder_the_second_exits_2_and_the_first_finishes(tmp_path):
    """Two `collect --resume` processes on one dataset: the one that comes second is refused in one line
    while the first writes; the first finishes every episode and the dataset checks clean."""
    out = tmp_path / "data"
    _second_is_refused_while_first_runs(
        [
            "kinet_manip.collect",
            "--episodes",
            "3",
            "--pushes",
            "3",
            "--image-size",
            "32",
            "--seed",
            "4",
            "--out",
            str(out),
        ],
        out,
    )
    assert sorted(p.name for p in out.glob("episode_*.mcap")) == [f"episode_{i:06d}.mcap" for i in range(3)]
    check = _python_m(["kinet_manip.replay", str(out), "--check"])
    assert check.returncode == 0, check.stdout + check.stderr


@pytest.mark.slow
def test_two_real_trainings_on_one_run_the_second_exits_2_and_the_first_finishes(blocks32, tmp_path):
    """A second `train --resume` on a run that another process is training is refused in one line; the
    first reaches its last step and leaves a checkpoint of it."""
    from kinet_manip.learn.checkpoint import load_checkpoint

    run = tmp_path / "run"
    _second_is_refused_while_first_runs(
        [
            "kinet_manip.train",
            "--data",
            str(blocks32),
            "--out",
            str(run),
            "--max-steps",
            "400",
            "--batch-size",
            "4",
            "--keypoints",
            "4",
            "--val-fraction",
            "0",
            "--threads",
            "1",
            "--window",
            "2",
        ],
        run,
    )
    assert load_checkpoint(run / "last.pt")["step"] == 400
