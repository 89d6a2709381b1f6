"""collect --backend ray on a local Ray cluster started by the test (2 CPUs): the same episodes as the
local backend, message for message, and a worker killed mid-episode is retried (and seen to be)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.ray_backend import ATTEMPT_LOG_ENV, parse_attempt_marker
from kinet_manip.collection.run import collect
from kinet_manip.data import schema as S
from kinet_manip.data.check import inspect
from kinet_manip.data.reader import read_raw
from kinet_manip.sim.config import WorldConfig

pytestmark = pytest.mark.slow  # simulates, trains or starts processes for more than a few seconds

ray = pytest.importorskip("ray")
REPO = Path(__file__).resolve().parents[2]
CONFIG = CollectConfig(WorldConfig(cameras=("top",)), episodes=2, pushes=4, seed=9)


def messages(folder: Path) -> dict[str, tuple]:
    """Per episode file: every raw message (topic, log time, bytes) and the metadata."""
    out = {}
    for path in sorted(folder.glob(S.EPISODE_GLOB)):
        raw = read_raw(path)
        out[path.name] = ([(m.topic, m.log_time, bytes(m.data)) for m in raw.messages], raw.metadata)
    return out


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "data"
    assert not collect(CONFIG, out, workers=1).failed
    return out


def test_ray_episodes_equal_local_ones_message_for_message(local, tmp_path):
    out = tmp_path / "ray"
    result = collect(CONFIG, out, workers=2, backend="ray")
    assert not result.failed and sorted(result.written) == [0, 1]
    ours, theirs = messages(out), messages(local)
    assert list(ours) == [S.episode_name(0), S.episode_name(1)] and ours == theirs
    assert not list(out.glob(S.PARTIAL_GLOB))
    index = json.loads((out / S.DATASET_INDEX).read_text())
    assert index["complete"] is True and [e["file"] for e in index["episodes"]] == list(ours)


def test_a_worker_killed_mid_episode_is_retried_and_the_dataset_is_complete(local, tmp_path):
    """The first attempt to start marks itself (ATTEMPT_LOG_ENV) and is killed only then; its episode
    must be attempted exactly twice, the other once, and the dataset must come out whole."""
    out, attempts = tmp_path / "killed", tmp_path / "attempts"
    attempts.mkdir()
    args = [
        "--episodes",
        "2",
        "--pushes",
        "4",
        "--cameras",
        "top",
        "--seed",
        "9",
        "--workers",
        "2",
        "--backend",
        "ray",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.collect", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {ATTEMPT_LOG_ENV: str(attempts)},
    )
    first = None
    deadline = time.monotonic() + 120
    while first is None and time.monotonic() < deadline and proc.poll() is None:
        started = sorted(attempts.iterdir())
        if started:
            first = started[0].name
        else:
            time.sleep(0.02)
    if first is not None:
        os.kill(parse_attempt_marker(first)[1], signal.SIGKILL)  # its worker, now recording the episode
    stdout, stderr = proc.communicate(timeout=300)
    assert first is not None, f"no episode task was seen starting: {stderr}"
    assert proc.returncode == 0, stderr
    assert "wrote 2 episodes" in stdout
    tries = Counter(parse_attempt_marker(m.name)[0] for m in attempts.iterdir())
    killed = parse_attempt_marker(first)[0]
    assert tries == {name: 2 if name == killed else 1 for name in (S.episode_name(0), S.episode_name(1))}, tries
    assert messages(out) == messages(local)  # the retried episode is the same file
    assert not list(out.glob(S.PARTIAL_GLOB))
    assert inspect(out).ok and json.loads((out / S.DATASET_INDEX).read_text())["complete"] is True


def test_sigterm_to_a_ray_collection_keeps_what_landed_and_resume_completes_it(local, tmp_path):
    """The collecting process answers SIGTERM as Ctrl-C: the tasks in flight are cancelled, Ray is shut
    down, exit code 143 with the command that continues, and that command completes the dataset."""
    out, attempts = tmp_path / "data", tmp_path / "attempts"
    attempts.mkdir()
    args = ["--episodes", "2", "--pushes", "4", "--cameras", "top", "--seed", "9", "--workers", "1"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.collect", *args, "--backend", "ray", "--out", str(out)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {ATTEMPT_LOG_ENV: str(attempts)},
    )
    deadline = time.monotonic() + 120
    while not list(attempts.iterdir()):  # a task is recording an episode
        assert proc.poll() is None and time.monotonic() < deadline, "no episode task started"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].split()[3:] == ["--out", str(out), "--resume"], err
    again = subprocess.run(
        [sys.executable, "-m", "kinet_manip.collect", "--out", str(out), "--resume"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr
    assert messages(out) == messages(local)
