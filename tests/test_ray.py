"""collect --backend ray on a local Ray cluster started by the test (2 CPUs): the same episodes as the
local backend, message for message, and a worker killed mid-episode is retried."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kinet_manip.collection.ray_backend import TASK_NAME
from kinet_manip.collection.run import collect
from kinet_manip.config import CollectConfig
from kinet_manip.data import schema as S
from kinet_manip.data.reader import read_raw

pytestmark = pytest.mark.slow  # simulates, trains or starts processes for more than a few seconds

ray = pytest.importorskip("ray")
REPO = Path(__file__).resolve().parents[1]
CONFIG = CollectConfig(episodes=2, pushes=4, cameras=("top",), seed=9)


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
    assert not list(out.glob(".*.partial"))
    index = json.loads((out / S.DATASET_INDEX).read_text())
    assert index["complete"] is True and [e["file"] for e in index["episodes"]] == list(ours)


def _task_processes() -> list[int]:
    """Ray workers now running an episode task (their process title names the task)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if TASK_NAME.encode() in (entry / "cmdline").read_bytes():
                    found.append(int(entry.name))
            except OSError:
                pass
    return found


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="finds the Ray worker in /proc")
def test_a_worker_killed_mid_episode_is_retried_and_the_dataset_is_complete(local, tmp_path):
    out = tmp_path / "killed"
    args = ["--episodes", "2", "--pushes", "4", "--cameras", "top", "--seed", "9", "--workers", "2", "--backend", "ray",
            "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "kinet_manip.collect", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and proc.poll() is None:
        running = _task_processes()
        if running:
            time.sleep(1.0)  # well into the episode
            os.kill(running[0], signal.SIGKILL)
            killed = running[0]
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=300)
    assert killed is not None, "no episode task was seen running"
    assert proc.returncode == 0, stderr
    assert "wrote 2 episodes" in stdout
    assert messages(out) == messages(local)  # the retried episode is the same file
    assert not list(out.glob(".*.partial"))
