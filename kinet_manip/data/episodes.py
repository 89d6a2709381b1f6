"""The episode files of a dataset: the one listing that readers, the trainer, the checks and the tools share.

A dataset folder's episodes are its `episode_*.mcap` files (schema.EPISODE_GLOB) in name order, which is
index order; `.partial` files and dataset.json are not episodes. A path that cannot be listed raises a
DatasetError that names it and says what was expected.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from kinet_manip.data import schema as S
from kinet_manip.errors import DatasetError

__all__ = ["episode_files"]

COLLECT_HINT = "collect some with python -m kinet_manip.collect"


def episode_files(
    root: str | Path | Sequence[str | Path], *, folder: bool = False, require: bool = False, what: str = ""
) -> list[Path]:
    """The episode files of `root`: a folder's episode_*.mcap (sorted), an episode file as itself, or
    for a sequence of folders and files, theirs in the order given.

    folder: `root` must be one dataset folder (a file is refused). require: finding no episode file is
    an error, not []. what: how messages name `root`, e.g. the option it came from ("--data").
    """
    roots = [Path(r) for r in root] if isinstance(root, (list, tuple)) else [Path(root)]
    label = f"{what} " if what else ""
    files: list[Path] = []
    for r in roots:
        if r.is_dir():
            files.extend(sorted(r.glob(S.EPISODE_GLOB)))
        elif folder:
            raise DatasetError(f"{label}{r} is not a folder (expected a dataset folder of {S.EPISODE_GLOB} files)")
        elif r.exists():
            files.append(r)
        else:
            raise DatasetError(f"{label}{r}: no such file or folder (expected a dataset folder or an episode file)")
    if require and not files:
        where = roots[0] if len(roots) == 1 else [str(r) for r in roots]
        raise DatasetError(f"{label}{where} holds no episode files ({S.EPISODE_GLOB}); {COLLECT_HINT}")
    return files
