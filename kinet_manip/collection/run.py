"""A whole collection run: the output folder, dataset.json, resume, and episodes spread over workers.

dataset.json lists finished episodes only and is replaced atomically after each one, so `kill -9` at
any moment loses at most the episodes in progress; their .partial files are removed on --resume.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import EpisodeStats, episode_seed, import_episode_code, write_episode
from kinet_manip.collection.local_pool import run_local
from kinet_manip.collection.progress import Progress
from kinet_manip.data import schema as S
from kinet_manip.data.dataset_index import DatasetIndex, load_index, write_index
from kinet_manip.data.episodes import episode_files
from kinet_manip.errors import DatasetError, EpisodeError, KinetError
from kinet_manip.runfolder import RunLock, is_empty, refuse_if_busy
from kinet_manip.settings import differences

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
        raise DatasetError(
            f"--out {out} is not empty; pass --resume to continue that dataset, or choose another folder"
        )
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

    for leftover in out.glob(S.PARTIAL_GLOB):
        leftover.unlink()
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
            ok = int(raw.metadata.get("index", -1)) == i and int(raw.metadata.get("seed", -1)) == episode_seed(
                index.config.seed, i
            )
        except EpisodeError:
            ok = False
        if ok and i < index.config.episodes:
            index.add_file(path, raw)
            adopted.append(i)
        else:
            path.unlink()
    return adopted


def _run_one(config_json: dict, out: str, index: int) -> EpisodeStats:
    """One episode, in this process or another worker (module level, so that a spawned worker can import it)."""
    return write_episode(CollectConfig.from_json(config_json), index, Path(out))


BACKENDS = ("local", "ray")


def collect(
    config: CollectConfig,
    out: Path,
    workers: int = 1,
    resume: bool = False,
    progress: Progress | None = None,
    backend: str = "local",
    ray_address: str | None = None,
) -> CollectionResult:
    """Write episodes 0..config.episodes-1 that `out` does not hold yet; returns what was done.
    backend "local": this process and workers - 1 more (collection.local_pool); "ray": Ray
    tasks (collection.ray_backend), on a local Ray with `workers` CPUs or on the cluster at `ray_address`."""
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


def _collect(
    config: CollectConfig, out: Path, workers: int, index: DatasetIndex, progress: Progress | None, backend: str
) -> CollectionResult:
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

    def failed(i: int, exc: KinetError) -> None:
        result.failed[i] = str(exc)

    try:
        if backend == "ray":
            from kinet_manip.collection.ray_backend import run_ray

            if todo:
                run_ray(config, out, todo, workers, finished, result.failed)
        else:
            run_local(
                todo,
                workers,
                partial(_run_one, config.to_json(), str(out)),
                finished,
                failed,
                prepare=import_episode_code,
            )
    finally:
        progress.close()
    return result
