"""Episodes as Ray tasks (`collect --backend ray [--ray-address ADDR]`), for a machine or a cluster.

A task records episode i into a private temporary folder on whichever node runs it and returns the
finished file's bytes with its stats. Only this process writes into the dataset folder, through a
.partial name, fsync and rename, exactly as the local backend's episodes are finished, so a cluster
needs no shared file system, and episode i is the same file whatever the backend and the workers.
A task whose worker dies (killed, out of memory, node lost) is retried by Ray up to MAX_RETRIES
times; a task that raises is not retried (the error is the episode's, and would repeat), and one whose
node has no room left in its temporary folder (TMPDIR there) stops the collection as a full disk here does. With
ATTEMPT_LOG_ENV set, each attempt leaves a marker file as it starts, which shows the retries.

Ray is an optional extra: pip install 'kinet_manip[ray]'.
"""

from __future__ import annotations

import os
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import EpisodeStats, write_episode
from kinet_manip.data import schema as S
from kinet_manip.errors import ConfigError, KinetError
from kinet_manip.runfolder import atomic_path, disk_full

MAX_RETRIES = 3
TASK_NAME = "kinet_manip_collect_episode"  # what `ray list tasks` (and the worker's process title) shows
ATTEMPT_LOG_ENV = "KINET_MANIP_RAY_ATTEMPT_LOG"
"""Names a folder (on the node that runs the task) where every attempt at episode i creates the empty
file `attempt_marker(i, pid)` before it starts recording; unset, nothing is written. Ray retries
silently, so this is how a test (tests/collection/test_ray.py) or a person sees that a killed task ran again."""


def require_ray():
    """The ray module, or a ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install 'kinet_manip[ray]' (or pip install ray)") from None
    return ray


def attempt_marker(index: int, pid: int) -> str:
    """The file name with which process `pid` marks its attempt at episode `index` (ATTEMPT_LOG_ENV)."""
    return f"{S.episode_name(index)}.attempt-{pid}"


def parse_attempt_marker(name: str) -> tuple[str, int]:
    """(episode file name, pid) of an attempt_marker name."""
    episode, _, pid = name.rpartition(".attempt-")
    return episode, int(pid)


def record_in_temp(config_json: dict, index: int) -> tuple[EpisodeStats, bytes]:
    """The task: episode `index` recorded in a temporary folder; its stats and the file's bytes."""
    log = os.environ.get(ATTEMPT_LOG_ENV)
    if log:
        (Path(log) / attempt_marker(index, os.getpid())).touch()
    with tempfile.TemporaryDirectory(prefix="kinet_ray_") as tmp:
        stats = write_episode(CollectConfig.from_json(config_json), index, Path(tmp))
        return stats, (Path(tmp) / S.episode_name(index)).read_bytes()


def place(out: Path, stats: EpisodeStats, data: bytes) -> EpisodeStats:
    """Write a task's file into `out` as the local writer finishes one: .partial, fsync, rename."""
    final = out / S.episode_name(stats.index)
    with atomic_path(final, out / S.partial_name(stats.index)) as partial:
        partial.write_bytes(data)
    return EpisodeStats(**(stats.to_json() | {"path": str(final)}))


@contextmanager
def session(workers: int, address: str | None = None) -> Iterator[None]:
    """Ray for the length of a collection: address None starts a local Ray with `workers` CPUs, else
    it joins the cluster at `address` ("auto": the one this machine belongs to). Entered before the
    dataset folder is touched, so a cluster that cannot be reached leaves nothing behind. An already
    initialised Ray (e.g. a caller's) is used as it is and left running."""
    ray = require_ray()
    started = not ray.is_initialized()
    if started:
        answer = signal.getsignal(signal.SIGTERM)
        try:
            ray.init(
                address=address,
                num_cpus=workers if address is None else None,
                include_dashboard=False,
                log_to_driver=False,
                logging_level="ERROR",
            )
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise ConfigError(f"--ray-address {address}: cannot join a Ray cluster there ({exc})") from None
        if callable(answer) and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, answer)  # Ray's driver installs its own, which exits with 1
    try:
        yield
    finally:
        if started:
            ray.shutdown()


def run_ray(
    config: CollectConfig,
    out: Path,
    todo: list[int],
    workers: int,
    finished: Callable[[EpisodeStats], None],
    failed: dict[int, str],
) -> None:
    """Run episodes `todo` as Ray tasks inside a `session`, at most 2 x workers in flight, calling
    `finished` in this process as each file lands."""
    ray = require_ray()
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(record_in_temp).options(
        name=TASK_NAME
    )
    queue, pending = list(todo), {}
    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                i = queue.pop(0)
                pending[task.remote(config.to_json(), i)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                try:
                    stats, data = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    full = disk_full(exc.cause)
                    if full is not None:  # the node's temporary folder has no room: every episode there would fail
                        raise OSError(
                            full.errno, full.strerror, f"{full.filename} on the Ray node that ran it"
                        ) from None
                    cause = exc.cause if isinstance(exc.cause, KinetError) else exc
                    failed[i] = str(cause).splitlines()[0]
                    continue
                except ray.exceptions.RayError as exc:  # retries used up: the worker kept dying
                    failed[i] = f"{type(exc).__name__} after {MAX_RETRIES} retries: {str(exc).splitlines()[0]}"
                    continue
                finished(place(out, stats, data))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
