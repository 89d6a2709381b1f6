"""CollectConfig: a random-push dataset, what `python -m kinet_manip.collect` writes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from kinet_manip.errors import ArenaError, ConfigError
from kinet_manip.settings import from_json, integer, nest, option, set_field, to_json
from kinet_manip.sim.config import MAX_OBJECTS, WorldConfig


def object_range(text: str) -> tuple[int, int]:
    """ "3" or "2-4" to (min, max) objects per episode."""
    try:
        lo, _, hi = text.partition("-")
        return (int(lo), int(hi or lo))
    except ValueError:
        raise ConfigError(f"objects must be N or A-B (e.g. 3 or 2-4), got {text!r}") from None


@dataclass(frozen=True)
class CollectConfig:
    """A random-push dataset.

    world: the scene of every episode; its object count is the largest of `objects`
    objects: objects per episode: N, or A-B drawn uniformly per episode; 1 to 5
    episodes: episode files to write
    pushes: executed pushes per episode; rejected draws are logged and redrawn (the paper: 90 blocks, 60 YCB)
    seed: run seed; episode i's seed derives from it and i, so content never depends on workers or resume
    """

    world: WorldConfig = WorldConfig(cameras=("top",))
    objects: tuple[int, int] = field(default=(3, 3), metadata=option(parse=object_range, show="3", metavar="N|A-B"))
    episodes: int = 10
    pushes: int = 25
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = tuple(self.objects)
        if any(isinstance(v, bool) or not isinstance(v, int) for v in (lo, hi)) or not 1 <= lo <= hi <= MAX_OBJECTS:
            raise ArenaError(f"objects must be N or A-B with 1 <= A <= B <= {MAX_OBJECTS}, got {lo}-{hi}")
        set_field(self, "objects", (lo, hi))
        integer("episodes", self.episodes, 1, 1_000_000)
        integer("pushes", self.pushes, 1, 10_000)
        integer("seed", self.seed, 0)
        if self.world.objects != hi:
            set_field(self, "world", dataclasses.replace(self.world, objects=hi))

    def episode_world(self, objects: int) -> WorldConfig:
        """The world of an episode with `objects` objects."""
        return dataclasses.replace(self.world, objects=objects)

    def to_json(self) -> dict:
        return to_json(self)

    @classmethod
    def from_json(cls, d: dict) -> CollectConfig:
        """A dataset.json's config; also the flat layout of earlier versions (world fields at the top)."""
        flat = ("arena", "geometry", "background", "cameras", "image_size", "ycb_root")
        return from_json(cls, nest(d, "world", flat, objects=d.get("objects", (3, 3))[1]))
