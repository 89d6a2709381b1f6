"""dataset.json: the collect config and the finished episodes of a dataset folder.

It never lists an episode that is not complete on disk; it is replaced atomically.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from kinet_manip.collection.config import CollectConfig
from kinet_manip.data import schema as S
from kinet_manip.errors import ConfigError, DatasetError
from kinet_manip.runfolder import write_json_atomic

INDEX_FORMAT = "kinet_manip.dataset"


@dataclass
class DatasetIndex:
    config: CollectConfig
    episodes: dict[int, dict] = field(default_factory=dict)

    def add_stats(self, stats) -> None:
        """An episode a writer just finished (collection.episode.EpisodeStats)."""
        path = Path(stats.path)
        self.episodes[stats.index] = {
            "index": stats.index,
            "file": path.name,
            "seed": stats.seed,
            "objects": stats.objects,
            "attempts": stats.attempts,
            "executed": stats.executed,
            "sim_seconds": round(stats.sim_seconds, 3),
            "bytes": path.stat().st_size,
        }

    def add_file(self, path: Path, raw) -> None:
        """An episode found finished on disk (data.reader.RawEpisode), e.g. after a kill."""
        pushes = [json.loads(m.data) for m in raw.messages if m.topic == S.PUSH_TOPIC]
        meta = raw.metadata
        i = int(meta["index"])
        self.episodes[i] = {
            "index": i,
            "file": Path(path).name,
            "seed": int(meta["seed"]),
            "objects": len(json.loads(meta["objects"])),
            "attempts": len(pushes),
            "executed": sum(1 for p in pushes if p["executed"]),
            "sim_seconds": round(max(m.log_time for m in raw.messages) / 1e9, 3),
            "bytes": Path(path).stat().st_size,
        }

    @property
    def complete(self) -> bool:
        return all(i in self.episodes for i in range(self.config.episodes))

    def to_json(self) -> dict:
        return {
            "format": INDEX_FORMAT,
            "format_version": S.FORMAT_VERSION,
            "config": self.config.to_json(),
            "complete": self.complete,
            "episodes": [self.episodes[i] for i in sorted(self.episodes)],
        }


def write_index(out: Path, index: DatasetIndex) -> None:
    write_json_atomic(Path(out) / S.DATASET_INDEX, index.to_json())


def load_index(path: Path) -> DatasetIndex:
    """Read a dataset.json; DatasetError names the file if it is not one this package wrote."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text())
        if payload.get("format") != INDEX_FORMAT:
            raise DatasetError(f"{path}: not a kinet_manip dataset index (format {payload.get('format')!r})")
        if int(payload.get("format_version", 0)) > S.FORMAT_VERSION:
            raise DatasetError(
                f"{path}: dataset format {payload['format_version']} is newer than this kinet_manip "
                f"({S.FORMAT_VERSION})"
            )
        config = CollectConfig.from_json(payload["config"])
        episodes = {int(e["index"]): e for e in payload["episodes"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        if isinstance(exc, ConfigError):
            raise DatasetError(f"{path}: its config is invalid ({exc})") from None
        raise DatasetError(f"{path}: unreadable dataset index ({type(exc).__name__}: {exc})") from None
    return DatasetIndex(config=config, episodes=episodes)
