"""Run folders: crash-safe writes and one writer at a time.

    with RunLock(out, "python -m kinet_manip.collect"):   # a second writer gets RunFolderBusy
        atomic_write(out / "summary.json", text)           # readers see the old file or the new one

The lock is an exclusive `flock` on `<folder>/.lock`, held for the life of the run. The kernel drops
it when its process ends in any way (kill -9 included), so a lock left by a dead run is simply taken
by the next one; the file stays, holding the last holder's pid and command for the message.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from kinet_manip.errors import RunFolderBusy

LOCK_NAME = ".lock"
_HELD: set[Path] = set()  # folders whose lock this process holds


def fsync_dir(path: Path) -> None:
    """Make a rename or a new file in `path` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# A write that failed for want of room: a full disk, a quota, or a file-size limit (ulimit -f).
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
FULL_MARGIN_BYTES = 1 << 20  # free space below which a write that failed without an errno counts as a full disk


def disk_full(exc: BaseException | None) -> OSError | None:
    """The OSError behind `exc` (itself or a cause) when it is a full disk, a quota or a size limit."""
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


def as_disk_full(exc: BaseException, path: Path) -> BaseException:
    """`exc`, a failed write of `path`, as an OSError naming `path` when it is for want of room: a full-disk
    error that names no file (a flush, an fsync), or any failure while the disk has no room left (libraries
    that write in C++ or Rust, torch's zip writer or the MCAP SDK, lose the errno); else `exc` itself."""
    full = disk_full(exc)
    if full is not None:
        if full.filename is not None:
            return exc
        named = OSError(full.errno, full.strerror, str(path))  # a flush or an fsync names no file
        named.__cause__ = exc
        return named
    try:
        free = shutil.disk_usage(Path(path).parent).free
    except OSError:
        return exc
    if free >= FULL_MARGIN_BYTES:
        return exc
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    full.__cause__ = exc
    return full


@contextmanager
def naming_full_disk(path: Path) -> Iterator[None]:
    """A write of `path` inside the block that fails for want of room is raised as as_disk_full's OSError."""
    try:
        yield
    except (OSError, RuntimeError) as exc:
        failed = as_disk_full(exc, path)
        if failed is exc:
            raise
        raise failed from exc


@contextmanager
def atomic_path(path: Path, partial: Path | None = None) -> Iterator[Path]:
    """The one way a file is published: a temporary name beside `path` (`partial`, or `.<name>.tmp-<pid>`)
    for the writer to fill; when the block ends cleanly the file is fsynced, renamed onto `path` and the
    folder fsynced, so a reader sees the old file or the new one, never half of one, and a power cut keeps
    the rename. When the block raises, the temporary file is removed, `path` is untouched and a failure
    for want of room is named (as_disk_full)."""
    path = Path(path)
    tmp = partial or path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with naming_full_disk(path):
        try:
            yield tmp
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    fsync_dir(path.parent)


def atomic_write(path: Path, data: bytes | str) -> Path:
    """Replace `path` with `data` through atomic_path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


def write_json_atomic(path: Path, payload: dict) -> Path:
    """`atomic_write` of `payload` as indented, key-sorted JSON."""
    return atomic_write(path, json.dumps(payload, indent=1, sort_keys=True) + "\n")


def is_empty(folder: Path) -> bool:
    """No entries but a lock file left by an earlier run."""
    return all(p.name == LOCK_NAME for p in Path(folder).iterdir())


def refuse_if_busy(folder: Path) -> None:
    """RunFolderBusy if a live process holds `folder`'s lock; creates nothing. Checked before a folder's
    contents are judged, so that a run in progress is reported as such, not as a half-made folder."""
    path = Path(folder) / LOCK_NAME
    if not path.is_file() or Path(folder).resolve() in _HELD:
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise RunFolderBusy(f"{folder} is in use by {_holder(fd)}; wait for it to finish or stop it") from None
    finally:
        os.close(fd)


def _holder(fd: int) -> str:
    return os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"


class RunLock:
    """An exclusive lock on a run folder for as long as the context (or `release`) lasts; creates the
    folder. RunFolderBusy, naming the holder's pid and command, if another process holds it."""

    def __init__(self, folder: Path, command: str) -> None:
        self.folder = Path(folder)
        self.command = command
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise RunFolderBusy(f"{self.folder} is in use by {holder}; wait for it to finish or stop it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()} ({self.command})\n".encode(), 0)
        self._fd = fd
        _HELD.add(self.folder.resolve())
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None
            _HELD.discard(self.folder.resolve())

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
