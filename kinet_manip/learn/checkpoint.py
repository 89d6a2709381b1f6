"""Training checkpoints that survive a crash and refuse to resume a run they do not fit.

    state = make_state(model=net.state_dict(), optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                       rng=rng_state(), step=step, epoch=epoch, config=cfg, data_fingerprint=data_fingerprint(files))
    save_checkpoint(run / "last.pt", state)          # atomic: the previous file stays until the new one is whole
    state = load_checkpoint(run / "last.pt")         # weights_only=True; CheckpointError if missing or damaged
    if diffs := config_differences(state["config"], cfg, ignore=["epochs"]):
        raise CheckpointError("cannot resume: " + "; ".join(diffs))
    set_rng_state(state["rng"])

A state holds only what ``torch.load(weights_only=True)`` accepts (tensors, dicts, lists, tuples, str, int,
float, bool, None), so loading a checkpoint never runs code from the file. Imports torch, never robosuite.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import pickle
import random
import signal
import threading
import zipfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from kinet_manip.data import schema as S
from kinet_manip.errors import CheckpointError, DatasetError
from kinet_manip.runfolder import atomic_path
from kinet_manip.settings import ABSENT, differences

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "config_differences",
    "data_fingerprint",
    "load_checkpoint",
    "make_state",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]

CHECKPOINT_FORMAT = "kinet_manip.checkpoint"
CHECKPOINT_VERSION = 1

FINGERPRINT_TAIL = 64  # bytes: an MCAP file ends with its footer (summary offsets and CRC) and the magic


# --- save / load ------------------------------------------------------------------------------------------


ZIP_MAGIC = b"PK\x03\x04"


def make_state(**parts: Any) -> dict:
    """The dict to save: ``parts`` (model, optimizer, scheduler, rng, step, epoch, config, ...) plus the format tag."""
    reserved = {"format", "format_version"} & parts.keys()
    if reserved:
        raise ValueError(f"make_state: {sorted(reserved)} are set by make_state itself")
    return {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, **parts}


@contextlib.contextmanager
def interrupts_held() -> Iterator[None]:
    """A Ctrl-C or SIGTERM that arrives inside the block is held and delivered as the block ends.
    torch.save turns an exception raised in the middle of its write (a Ctrl-C's KeyboardInterrupt) into
    a RuntimeError ("enforce fail at inline_container.cc"), so the Ctrl-C that asks a trainer to save
    would otherwise cost that very save. The handlers are swapped, not the signal mask: the kernel may
    hand a process signal to any of torch's threads, while Python runs handlers in the main thread.
    Outside the main thread, or beside a handler Python did not install, nothing is held."""
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.getsignal(s) for s in signals}
    if threading.current_thread() is not threading.main_thread() or None in previous.values():
        yield
        return
    caught: list[int] = []
    for s in signals:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(caught):
            signal.raise_signal(s)


def save_checkpoint(path: Path, state: dict) -> Path:
    """Write ``state`` to ``path`` atomically: a crash or an error leaves the previous file as it was.

    The bytes go to ``.<name>.tmp-<pid>`` in the same folder, are fsynced, checked to hold nothing that
    ``weights_only`` loading would refuse (CheckpointError naming the offending globals), then renamed onto
    ``path``; the folder is fsynced so the rename survives a power cut. On any error the temp file is removed
    and the exception propagates. A Ctrl-C or SIGTERM during the write arrives once the file is in place
    (`interrupts_held`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with interrupts_held(), atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            torch.save(state, f)
        unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(tmp)
        if unsafe:
            raise CheckpointError(
                f"{path}: not saved, the state holds objects that weights_only loading refuses: {', '.join(unsafe)} "
                "(store tensors, dicts, lists, tuples, str, int, float, bool or None)"
            )
    return path


def load_checkpoint(path: Path, map_location: Any = "cpu", check_crc: bool = True) -> dict:
    """Read a checkpoint written by `save_checkpoint` with ``weights_only=True``.

    CheckpointError, naming the file, when it is missing or unreadable, truncated or corrupt, not a kinet_manip
    checkpoint, or newer than this code (``format_version`` > CHECKPOINT_VERSION). On damaged bytes torch 2.13
    raises many things: a file cut after its first 4 KiB gives OSError "[Errno 22] Invalid argument" from the zip
    reader, a shorter cut RuntimeError ("PytorchStreamReader failed reading zip archive"), 1-3 bytes
    UnpicklingError, an empty file EOFError, and flipped bytes KeyError, IndexError, UnicodeDecodeError, ... So
    readability is checked by opening the file first, and every exception from torch.load counts as damage.
    torch does not check the zip CRCs, so flipped bytes in tensor data load silently; ``check_crc`` verifies
    them (about a third of the load time) and catches most such damage.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}" + (" (a folder)" if path.is_dir() else ""))
    try:
        with open(path, "rb") as f:
            head = f.read(len(S.MCAP_MAGIC))
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read the checkpoint ({e})") from e
    if head == S.MCAP_MAGIC:
        raise CheckpointError(
            f"{path} is an episode file (MCAP), not a checkpoint; pass a training run folder or its best.pt"
        )
    if len(head) >= 4 and not head.startswith(ZIP_MAGIC):
        raise CheckpointError(
            f"{path}: not a checkpoint (checkpoints are torch zip archives; this file starts with {head[:4]!r})"
        )
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        if "Unsupported global" in str(e):
            raise CheckpointError(f"{path}: holds objects that weights_only loading refuses ({_first_line(e)})") from e
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({_first_line(e)})") from e
    except Exception as e:  # corrupt bytes reach torch's unpickler, which can raise nearly anything
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({_first_line(e)})") from e
    if check_crc:
        _check_crc(path)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{path}: not a kinet_manip checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})"
        )
    version = state.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise CheckpointError(f"{path}: format_version must be an int >= 1, got {version!r}")
    if version > CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: written by a newer kinet_manip "
            f"(format_version {version}, this one reads <= {CHECKPOINT_VERSION});"
            " upgrade to resume from it"
        )
    return state


def _check_crc(path: Path) -> None:
    """CheckpointError if a member of the checkpoint's zip fails its CRC (torch's reader never checks them)."""
    if not zipfile.is_zipfile(path):
        return  # the legacy (pre-1.6) format, which has no CRCs
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except Exception as e:  # a damaged central directory: zipfile raises BadZipFile, UnicodeDecodeError, ...
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({_first_line(e)})") from e
    if bad is not None:
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint (CRC mismatch in {bad})")


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    line = text[0] if text else ""
    line = line if len(line) <= 160 else line[:157] + "..."
    return f"{type(e).__name__}: {line}" if line else type(e).__name__


# --- random number generators -----------------------------------------------------------------------------


def rng_state() -> dict:
    """The state of every generator a training step draws from: torch CPU (and CUDA), numpy's global, Python's.

    Everything is a tensor, str, int, float or None, so it loads with ``weights_only=True``.
    """
    kind, key, pos, has_gauss, cached = np.random.get_state()
    py_version, py_internal, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": list(torch.cuda.get_rng_state_all()) if torch.cuda.is_available() else [],
        "numpy": {
            "bit_generator": str(kind),
            "key": torch.from_numpy(np.asarray(key, dtype=np.int64).copy()),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {
            "version": int(py_version),
            "state": torch.tensor(py_internal, dtype=torch.int64),
            "gauss_next": None if py_gauss is None else float(py_gauss),
        },
    }


def set_rng_state(d: dict) -> None:
    """Restore what `rng_state` captured, so the next random numbers are those the saved run would have drawn.

    CUDA states are restored only where CUDA is available, onto as many devices as both runs have.
    """
    try:
        torch.set_rng_state(d["torch"].cpu())
        cuda = list(d.get("cuda") or [])
        if cuda and torch.cuda.is_available():
            n = min(len(cuda), torch.cuda.device_count())
            for i in range(n):
                torch.cuda.set_rng_state(cuda[i].cpu(), device=i)
        n_state = d["numpy"]
        key = np.asarray(n_state["key"].cpu().numpy(), dtype=np.uint32)
        np.random.set_state(
            (
                n_state["bit_generator"],
                key,
                int(n_state["pos"]),
                int(n_state["has_gauss"]),
                float(n_state["cached_gaussian"]),
            )
        )
        p_state = d["python"]
        internal = tuple(int(v) for v in p_state["state"].tolist())
        random.setstate((int(p_state["version"]), internal, p_state["gauss_next"]))
    except (KeyError, TypeError, AttributeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"the checkpoint's rng state cannot be restored ({_first_line(e)})") from e


# --- fitting the run --------------------------------------------------------------------------------------


def config_differences(saved: Mapping, current: Mapping, ignore: Iterable[str] = ()) -> list[str]:
    """What differs between the checkpoint's config and this run's, one line per field.

    Nested dicts are compared field by field under dotted names ("model.keypoints"); ``ignore`` holds names
    (or prefixes of dotted names) that may change on a resume, e.g. "epochs". Lists and tuples compare equal
    when their items do (a config that went through JSON). An empty list means the run can resume.
    """
    return [
        f"{name}: {_show(a)} in the checkpoint, {_show(b)} now"
        for name, (a, b) in differences(saved, current, ignore, same=_same).items()
    ]


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, Mapping) or isinstance(b, Mapping):
        return isinstance(a, Mapping) and isinstance(b, Mapping) and config_differences(a, b) == []
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, bool) != isinstance(b, bool):  # True == 1 in Python, not in a config
        return False
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return (
            isinstance(a, torch.Tensor)
            and isinstance(b, torch.Tensor)
            and a.shape == b.shape
            and bool(torch.equal(a, b))
        )
    try:
        return bool(a == b)
    except (TypeError, ValueError, RuntimeError):  # an array-like whose == is elementwise or ambiguous
        return repr(a) == repr(b)


def _show(v: Any) -> str:
    if v is ABSENT:
        return "absent"
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def data_fingerprint(files: Sequence[Path]) -> str:
    """A sha256 hex digest that changes when a data file is added, removed, renamed, resized or rewritten.

    Hashes, for each file in order of name: its name (not its folder, so a moved dataset still matches), its
    size and its last 64 bytes. An MCAP episode ends with its footer, whose summary CRC covers the file's
    summary, so any rewrite changes those bytes; reading only the tail keeps this cheap on large datasets.
    Touching a file (mtime) does not change it. A missing file raises DatasetError.
    """
    entries: list[tuple[str, int, bytes]] = []
    for p in files:
        p = Path(p)
        try:
            size = p.stat().st_size
            with open(p, "rb") as f:
                f.seek(max(0, size - FINGERPRINT_TAIL))
                tail = f.read(FINGERPRINT_TAIL)
        except OSError as e:
            raise DatasetError(f"{p}: cannot fingerprint the data file ({e})") from e
        entries.append((p.name, size, tail))
    entries.sort()
    h = hashlib.sha256(b"kinet_manip.data_fingerprint.v1\0")
    h.update(len(entries).to_bytes(8, "little"))
    for name, size, tail in entries:
        raw = name.encode("utf-8", "surrogateescape")
        h.update(len(raw).to_bytes(4, "little") + raw)
        h.update(size.to_bytes(8, "little"))
        h.update(len(tail).to_bytes(4, "little") + tail)
    return h.hexdigest()
