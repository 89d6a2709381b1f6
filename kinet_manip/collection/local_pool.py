"""Episodes on this machine's processes: this one and `workers - 1` more, each fed as it frees.

This process collects too: a parent that only waited for `workers` others would put its own start
before theirs and then sit idle for the whole run. On Linux the others are forked from it once it
has imported the episode code (`prepare`), so they begin their first episode when it does; spawned,
they import robosuite, MuJoCo and mink again, and a small two-worker run ends about 0.3 s later on
two cores. Forking is sound only
from a process with one thread; from any other, and on other systems, they are spawned and import
for themselves. Forked workers also hold this process's lock on the run folder, so that a resume
cannot begin while one of them is still writing.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from functools import partial
from typing import TypeVar

from kinet_manip.cli import exit_now
from kinet_manip.errors import KinetError

T = TypeVar("T")
PARENT_POLL_S = 0.5


def start_method() -> str:
    """ "fork" on Linux from a process whose only thread is this one, otherwise "spawn"."""
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _init_worker(parent: int, prepare: Callable[[], None] | None) -> None:
    """Worker initializer: end this worker when the collecting process is gone (kill -9, SIGTERM),
    rather than finish an episode that a resume may be writing too; its .partial file is left for the
    resume to remove. And end it without tearing its modules down once the pool lets it go: every
    result has been sent and every file closed by then, and the teardown (robosuite, numba, MuJoCo)
    takes about 0.4 s that the collecting process would wait for. Ctrl-C is the collecting process's
    to answer (it terminates the workers), so a worker ignores it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
    atexit.register(exit_now, 0)
    if prepare is not None:
        prepare()


@contextmanager
def _children_ignore_ctrl_c() -> Iterator[None]:
    """Processes started inside inherit SIGINT ignored from their first instruction: at a terminal
    Ctrl-C reaches the whole process group, and a worker still starting (before its initializer)
    would print a KeyboardInterrupt traceback of its own. This process ignores it for those few
    milliseconds too."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _ready() -> None:
    """A first task for each worker, so that all of them start here, inside _children_ignore_ctrl_c."""


def run_local(
    todo: list[int],
    workers: int,
    task: Callable[[int], T],
    done: Callable[[T], None],
    failed: Callable[[int, KinetError], None],
    prepare: Callable[[], None] | None = None,
) -> None:
    """task(i) for every i of `todo` on `workers` processes at once (this one included), in order of
    `todo` as processes free up. `task` (and `prepare`) must pickle: module-level functions or
    partials of them. `prepare()`, if given, runs in each other process before its first task: here,
    before forking them, or in each spawned one as it starts.

    done(result) or failed(i, error) is called for each item as it ends, from whichever thread saw it
    end, one call at a time. A task's KinetError is its failure; any other exception, or a worker
    that dies, stops the run and is raised here once this process's own task has ended. On any
    exception here (Ctrl-C included) the other workers are terminated."""
    queue = deque(todo)
    lock = threading.Lock()
    stop = threading.Event()
    errors: list[BaseException] = []

    def take() -> int | None:
        with lock:
            return queue.popleft() if queue and not stop.is_set() else None

    def record(i: int, run: Callable[[], T]) -> None:
        try:
            value = run()
        except KinetError as exc:
            with lock:
                failed(i, exc)
            return
        with lock:
            done(value)

    def feed(pool: ProcessPoolExecutor) -> None:
        """Keep one other worker busy: submit, wait, record, repeat."""
        try:
            while (i := take()) is not None:
                record(i, pool.submit(task, i).result)
        except BaseException as exc:
            if not stop.is_set():
                errors.append(exc)
                stop.set()

    others = max(0, min(workers, len(todo)) - 1)
    pool = None
    if others:
        method = start_method()
        if method == "fork" and prepare is not None:
            prepare()
        sys.stdout.flush()  # a forked worker flushes what it inherits as it ends
        sys.stderr.flush()
        pool = ProcessPoolExecutor(
            max_workers=others,
            mp_context=multiprocessing.get_context(method),
            initializer=_init_worker,
            initargs=(os.getpid(), prepare if method == "spawn" else None),
        )
    feeders = [threading.Thread(target=feed, args=(pool,), name=f"feed-worker-{k}", daemon=True) for k in range(others)]
    try:
        if pool is not None:
            with _children_ignore_ctrl_c():
                for _ in range(others):  # forked workers all start at the first submit; spawned ones one per submit
                    pool.submit(_ready)
        for thread in feeders:
            thread.start()
        while (i := take()) is not None:
            record(i, partial(task, i))
        for thread in feeders:
            thread.join()
    except BaseException:
        stop.set()
        if pool is not None:
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
            # Waiting for the pool's own thread to see them gone: an interpreter exit racing it would
            # write to the pipe it closes and print "Bad file descriptor" from concurrent.futures.
            pool.shutdown(wait=True, cancel_futures=True)
        raise
    if pool is not None:
        pool.shutdown(wait=True)
    if errors:
        raise errors[0]
