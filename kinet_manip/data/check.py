"""Dataset checks and summaries for `python -m kinet_manip.replay`: every file read with CRCs, the
contract's topics and schemas, and the counts in dataset.json."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from kinet_manip.data import schema as S
from kinet_manip.data.dataset_index import load_index
from kinet_manip.data.episodes import episode_files
from kinet_manip.data.reader import contract_problems, read_raw
from kinet_manip.errors import DatasetError, EpisodeError


@dataclass
class EpisodeSummary:
    path: Path
    attempts: int
    executed: int
    objects: list[str]
    cameras: list[str]
    duration: float


@dataclass
class Report:
    """What a folder or file holds and what is wrong with it (`problems`: path -> messages)."""

    root: Path
    episodes: list[EpisodeSummary] = field(default_factory=list)
    problems: dict[str, list[str]] = field(default_factory=dict)

    def problem(self, path: Path | str, message: str) -> None:
        self.problems.setdefault(str(path), []).append(message)

    @property
    def ok(self) -> bool:
        return not self.problems


def summarise(raw) -> EpisodeSummary:
    pushes = [json.loads(m.data) for m in raw.messages if m.topic == S.PUSH_TOPIC]
    objects = [o.get("kind", "?") for o in json.loads(raw.metadata.get("objects", "[]"))]
    return EpisodeSummary(
        path=raw.path,
        attempts=len(pushes),
        executed=sum(1 for p in pushes if p.get("executed")),
        objects=objects,
        cameras=json.loads(raw.metadata.get("cameras", "[]")),
        duration=max((m.log_time for m in raw.messages), default=0) / 1e9,
    )


def inspect(root: Path, check_index: bool = True) -> Report:
    """Read every episode under `root` (CRCs checked) and test it against the contract; for a folder
    also compare with its dataset.json (listed episodes exist, counts agree, nothing unlisted)."""
    root = Path(root)
    report = Report(root)
    files = episode_files(root)
    if root.is_dir() and not files:
        report.problem(root, "holds no episode files")
    for path in files:
        try:
            raw = read_raw(path)
        except EpisodeError as exc:
            report.problem(path, f"{type(exc).__name__}: {exc.detail}")
            continue
        for message in contract_problems(raw):
            report.problem(path, message)
        report.episodes.append(summarise(raw))
    if root.is_dir() and check_index:
        _check_index(root, report)
    for partial in sorted(root.glob(S.PARTIAL_GLOB)) if root.is_dir() else []:
        report.problem(partial, "unfinished episode (a run was interrupted; --resume removes it)")
    return report


def _check_index(root: Path, report: Report) -> None:
    index_path = root / S.DATASET_INDEX
    if not index_path.is_file():
        report.problem(index_path, "missing")
        return
    try:
        index = load_index(index_path)
    except DatasetError as exc:
        report.problem(index_path, str(exc))
        return
    found = {Path(e.path).name: e for e in report.episodes}
    listed = {e["file"]: e for e in index.episodes.values()}
    for name, entry in listed.items():
        summary = found.get(name)
        if summary is None:
            if name not in {Path(p).name for p in report.problems}:
                report.problem(root / name, "listed in dataset.json but missing")
            continue
        if (summary.attempts, summary.executed) != (entry["attempts"], entry["executed"]):
            report.problem(
                root / name,
                f"dataset.json says {entry['executed']} executed of {entry['attempts']} pushes, the file holds "
                f"{summary.executed} of {summary.attempts}",
            )
        if sorted(summary.cameras) != sorted(index.config.world.cameras):
            report.problem(
                root / name, f"cameras {summary.cameras} differ from dataset.json's {list(index.config.world.cameras)}"
            )
    for name in sorted(set(found) - set(listed)):
        report.problem(root / name, "not listed in dataset.json")
