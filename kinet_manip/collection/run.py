"""A whole collection run: the output folder, dataset.json, resume, and episodes spread over workers.

dataset.json lists finished episodes only and is replaced atomically after each one, so `kill -9` at
any moment loses at most the episodes in progress; their .partial files are removed on --resume.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from kinet_manip.collection.episode import EpisodeStats, episode_seed, write_episode
from kinet_manip.collection.progress import Progress
from kinet_manip.collection.config import CollectConfig
from kinet_manip.settings import differences
from kinet_manip.data import schema as S
from kinet_manip.data.dataset_index import DatasetIndex, load_index, write_index
from kinet_manip.data.episodes import episode_files
from kinet_manip.errors import DatasetError, EpisodeError, KinetError
from kinet_manip.runfolder import RunLock, is_empty, refuse_if_busy

COMMAND = "python -m kinet_manip.collect"


@dataclass
class CollectionResult:
    out: Path
    index: DatasetIndex
    written: list[int] = field(default_factory=list)
    adopted: list[int] = field(default_factory=list)
    failed: dict[int, str] = field(default_factory=dict)


def prepare_output(config: CollectConfig, out: Path, resume: bool) -> DatasetIndex:
    """Check `out` for this run and return the index to continue from; writes nothing.

    Raises DatasetError for a file, a non-empty folder without resume, or a resume whose
    dataset.json was written with a different config.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out} is a file, not a folder")
    refuse_if_busy(out)
    if not out.exists() or is_empty(out):
        return DatasetIndex(config=config, episodes={})
    index_path = out / S.DATASET_INDEX
    if not resume:
        raise DatasetError(f"--out {out} is not empty; pass --resume to continue that dataset, or choose another folder")
    if not index_path.is_file():
        raise DatasetError(f"--resume: {out} holds no {S.DATASET_INDEX}, so it is not a dataset this command wrote")
    previous = load_index(index_path)
    mismatched = differences(previous.config.to_json(), config.to_json(), ignore=("episodes",))
    if mismatched:
        detail = ", ".join(f"{k}: {old!r} there, {new!r} now" for k, (old, new) in mismatched.items())
        raise DatasetError(f"--resume: {out} was collected with other settings ({detail})")
    return DatasetIndex(config=config, episodes={i: e for i, e in previous.episodes.items() if i < config.episodes})


def _adopt_finished(out: Path, index: DatasetIndex) -> list[int]:
    """Episode files renamed into place but not yet listed (a kill between the two steps): keep the
    ones that read back fully and belong to this run; remove the rest and every .partial file."""
    from kinet_manip.data.reader import read_raw

    for partial in out.glob(".episode_*.mcap.partial"):
        partial.unlink()
    adopted = []
    for path in episode_files(out):
        try:
            i = int(path.stem.split("_")[1])
        except (IndexError, ValueError):
            continue
        if i in index.episodes:
            continue
        try:
            raw = read_raw(path)
            ok = int(raw.metadata.get("index", -1)) == i and int(raw.metadata.get("seed", -1)) == episode_seed(index.config.seed, i)
        except EpisodeError:
            ok = False
        if ok and i < index.config.episodes:
            index.add_file(path, raw)
            adopted.append(i)
        else:
            path.unlink()
    return adopted


PARENT_POLL_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """Worker initializer: end this worker when the collecting process is gone (kill -9, SIGTERM),
    rather than finish an episode that a resume may be writing too. Its .partial file is left for
    the resume to remove."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _run_one(config_json: dict, index: int, out: str) -> EpisodeStats:
    """Worker entry point (module level so that spawned processes can import it)."""
    return write_episode(CollectConfig.from_json(config_json), index, Path(out))


BACKENDS = ("local", "ray")


def collect(config: CollectConfig, out: Path, workers: int = 1, resume: bool = False, progress: Progress | None = None,
            backend: str = "local", ray_address: str | None = None) -> CollectionResult:
    """Write episodes 0..config.episodes-1 that `out` does not hold yet; returns what was done.
    backend "local": this process (workers 1) or a process pool; "ray": Ray tasks (collection.ray_backend),
    on a local Ray with `workers` CPUs or on the cluster at `ray_address`."""
    out = Path(out)
    if backend not in BACKENDS:
        raise DatasetError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise DatasetError(f"--workers must be a positive integer, got {workers!r}")
    prepare_output(config, out, resume)
    with RunLock(out, COMMAND):  # a second collect on this folder stops here, before touching anything
        index = prepare_output(config, out, resume)  # again: another run may have added episodes meanwhile
        if backend == "ray":
            from kinet_manip.collection.ray_backend import session

            with session(workers, ray_address):  # joined before anything is written
                return _collect(config, out, workers, index, progress, backend)
        return _collect(config, out, workers, index, progress, backend)


def _collect(config: CollectConfig, out: Path, workers: int, index: DatasetIndex, progress: Progress | None,
             backend: str) -> CollectionResult:
    out.mkdir(parents=True, exist_ok=True)
    result = CollectionResult(out=out, index=index)
    result.adopted = _adopt_finished(out, index)
    write_index(out, index)
    todo = [i for i in range(config.episodes) if i not in index.episodes]
    progress = progress or Progress(config.episodes, len(index.episodes), config.pushes)
    progress.done = len(index.episodes)
    progress.start_message()

    def finished(stats: EpisodeStats) -> None:
        index.add_stats(stats)
        write_index(out, index)
        result.written.append(stats.index)
        progress.update(stats)

    try:
        if backend == "ray":
            from kinet_manip.collection.ray_backend import run_ray

            if todo:
                run_ray(config, out, todo, workers, finished, result.failed)
        elif workers == 1 or len(todo) <= 1:
            for i in todo:
                try:
                    finished(write_episode(config, i, out))
                except KinetError as exc:
                    result.failed[i] = str(exc)
        else:
            _run_pool(config, out, todo, workers, finished, result)
    finally:
        progress.close()
    return result


def _run_pool(config: CollectConfig, out: Path, todo: list[int], workers: int, finished, result: CollectionResult) -> None:
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_exit_with_parent,
                               initargs=(os.getpid(),))
    pending: dict[Future, int] = {}
    queue = list(todo)
    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                i = queue.pop(0)
                pending[pool.submit(_run_one, config.to_json(), i, str(out))] = i
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=lambda f: pending[f]):
                i = pending.pop(future)
                try:
                    finished(future.result())
                except KinetError as exc:
                    result.failed[i] = str(exc)
    except BaseException:
        for future in pending:
            future.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
