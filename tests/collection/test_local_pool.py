"""collection.local_pool.run_local: this process works beside its other workers, forked or spawned;
failures, bugs and Ctrl-C end where they should. Real processes run the tasks below (spawned ones
import this module)."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from functools import partial
from pathlib import Path

import pytest

from kinet_manip.collection import local_pool
from kinet_manip.collection.local_pool import run_local, start_method
from kinet_manip.errors import EpisodeError

pytestmark = pytest.mark.slow  # starts processes


@pytest.fixture(params=["fork", "spawn"])
def method(request, monkeypatch) -> str:
    """Each test below with the other workers forked, and again with them spawned."""
    monkeypatch.setattr(local_pool, "start_method", lambda: request.param)
    return request.param


def _wait_for(path: Path, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(path)
        time.sleep(0.01)


def meet_then_report(folder: str, i: int) -> tuple[int, int]:
    """Tasks 0 and 1 each wait until the other has started (so they run at once, in two processes);
    task 3 fails as an episode would."""
    if i in (0, 1):
        (Path(folder) / f"started_{i}").touch()
        _wait_for(Path(folder) / f"started_{1 - i}")
    if i == 3:
        raise EpisodeError(f"episode_{i}.mcap", "failed")
    return i, os.getpid()


PREPARED_IN: list[int] = []


def note_prepared() -> None:
    PREPARED_IN.append(os.getpid())


def meet_then_report_prepared(folder: str, i: int) -> tuple[int, list[int]]:
    """This process's pid and the pids that prepared this process's module state."""
    meet_then_report(folder, i)
    return os.getpid(), list(PREPARED_IN)


def fail_in_another_worker(parent: int, i: int) -> int:
    if os.getpid() != parent:
        raise ValueError(f"a bug in task {i}")
    time.sleep(0.05)
    return i


def interrupt_here_once_a_worker_runs(folder: str, parent: int, i: int) -> int:
    if os.getpid() == parent:
        _wait_for(Path(folder) / "worker_started")
        raise KeyboardInterrupt
    (Path(folder) / "worker_started").touch()
    time.sleep(60)
    return i


class _WritesAtTeardown:
    def __init__(self, path: Path) -> None:
        self.path = path

    def __del__(self) -> None:
        self.path.write_text("torn down")


_kept: list[_WritesAtTeardown] = []


def keep_until_teardown(folder: str, i: int) -> int:
    """Leaves an object that writes a file when the interpreter tears its modules down."""
    if not _kept:
        _kept.append(_WritesAtTeardown(Path(folder) / f"teardown_{os.getpid()}"))
    time.sleep(0.2)
    return os.getpid()


def test_this_process_and_another_share_the_work_and_failures_are_reported(tmp_path, method):
    done, failed = [], {}
    run_local(
        list(range(6)),
        2,
        partial(meet_then_report, str(tmp_path)),
        done.append,
        lambda i, exc: failed.__setitem__(i, str(exc)),
    )
    assert sorted(i for i, _ in done) == [0, 1, 2, 4, 5] and failed == {3: "episode_3.mcap: failed"}
    pids = {pid for _, pid in done}
    assert os.getpid() in pids and len(pids) == 2


def test_a_bug_in_another_worker_is_raised_here(method):
    done = []
    with pytest.raises(ValueError, match="a bug in task"):
        run_local(list(range(40)), 2, partial(fail_in_another_worker, os.getpid()), done.append, lambda i, exc: None)
    assert len(done) < 40  # the run stopped instead of finishing every task here


def test_ctrl_c_here_terminates_the_other_workers(tmp_path, method):
    with pytest.raises(KeyboardInterrupt):
        run_local(
            [0, 1],
            2,
            partial(interrupt_here_once_a_worker_runs, str(tmp_path), os.getpid()),
            lambda v: None,
            lambda i, exc: None,
        )
    deadline = time.monotonic() + 10
    while multiprocessing.active_children() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert multiprocessing.active_children() == []


def test_one_worker_or_one_task_starts_no_process():
    done = []
    run_local([0, 1, 2], 1, partial(fail_in_another_worker, os.getpid()), done.append, lambda i, exc: None)
    run_local([7], 4, partial(fail_in_another_worker, os.getpid()), done.append, lambda i, exc: None)
    assert done == [0, 1, 2, 7] and multiprocessing.active_children() == []


def test_other_workers_end_without_tearing_their_modules_down(tmp_path, method):
    """Their results are in and their files closed; the teardown would only keep the parent waiting."""
    pids = []
    run_local(list(range(8)), 2, partial(keep_until_teardown, str(tmp_path)), pids.append, lambda i, exc: None)
    others = set(pids) - {os.getpid()}
    assert len(others) == 1 and multiprocessing.active_children() == []
    assert not (tmp_path / f"teardown_{others.pop()}").exists()


def test_forked_workers_start_prepared_and_spawned_ones_prepare_themselves(tmp_path, method):
    """prepare() runs once in each other worker's module state: here before forking (inherited, not
    run again), or in each spawned worker as it starts, while this process imports on first use."""
    PREPARED_IN.clear()
    done = []
    run_local(
        list(range(4)),
        2,
        partial(meet_then_report_prepared, str(tmp_path)),
        done.append,
        lambda i, exc: None,
        prepare=note_prepared,
    )
    here, other = os.getpid(), {pid for pid, _ in done} - {os.getpid()}
    assert len(other) == 1
    seen = {pid: prepared for pid, prepared in done}
    if method == "fork":
        assert seen == {here: [here], other.pop(): [here]}
    else:
        assert seen == {here: [], (pid := other.pop()): [pid]}


def test_workers_are_forked_only_from_a_process_with_one_thread():
    """fork copies one thread: a lock another thread held at that moment stays locked in the child."""
    fresh = subprocess.run(
        [sys.executable, "-c", "from kinet_manip.collection.local_pool import start_method; print(start_method())"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert fresh.stdout.strip() == ("fork" if sys.platform.startswith("linux") else "spawn")
    stop = threading.Event()
    busy = threading.Thread(target=stop.wait)
    busy.start()
    try:
        assert start_method() == "spawn"
    finally:
        stop.set()
        busy.join()


_CTRL_C_SCRIPT = """
import os, signal, sys, time
from functools import partial
from pathlib import Path
from kinet_manip.collection import local_pool
from kinet_manip.collection.local_pool import run_local

def task(folder, parent, i):
    if os.getpid() != parent:  # the worker ends its task at once and then idles, waiting for the next
        (Path(folder) / "worker_idle").touch()
        return i
    try:
        time.sleep(60)
    except KeyboardInterrupt:  # as an episode closes its file, and slow enough for a worker to answer too
        time.sleep(1)
        raise
    return i

if __name__ == "__main__":
    local_pool.start_method = lambda: sys.argv[2]
    try:
        run_local([0, 1], 2, partial(task, sys.argv[1], os.getpid()), lambda v: None, lambda i, exc: None)
    except KeyboardInterrupt:
        sys.exit(130)
"""


def test_ctrl_c_to_the_process_group_ends_an_idle_worker_without_a_traceback(tmp_path, method):
    """At a terminal Ctrl-C reaches every process of the group; the parent ends the workers itself, so
    a worker, busy or idle, must not answer the signal with a traceback of its own."""
    script = tmp_path / "collect_like.py"
    script.write_text(_CTRL_C_SCRIPT)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path), method],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    _wait_for(tmp_path / "worker_idle")
    time.sleep(0.3)  # the worker is back in the pool's queue
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "Traceback" not in err, err
