"""PlanConfig: closed-loop rearrangement, what `python -m kinet_manip.plan` runs. Imports no torch."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from kinet_manip.errors import CameraError
from kinet_manip.settings import distinct, from_json, integer, nest, one_of, option, set_field, to_json
from kinet_manip.sim.config import WorldConfig

PLANNER_NAMES = ("graphmpc", "cem", "random", "oracle")
PLAN_SCORES = ("graph", "keypoints")


@dataclass(frozen=True)
class PlanConfig:
    """Closed-loop rearrangement.

    checkpoint: a train run folder or .pt file; its image size and camera fix the world's
    out: run folder; new or empty unless --resume
    world: the scene: objects fixed per run, one camera, the view the planner sees and plans in (the model's)
    steps: pushes per episode, 40 as in the paper
    episodes: closed-loop episodes per planner
    planners: comma-separated, from graphmpc, cem, random, oracle; each runs the same seeded scenes
        (episode i's scene depends on seed and i)
    candidates: pushes scored per decision
    score: graph: the paper's graph similarity to the goal; keypoints: mean distance of matched keypoints,
        the default, since the graph score moved the objects away from their goals (docs/planning.md)
    horizon: cem: pushes per sequence; a few pushes ahead stay cheap
    iterations: cem: refits per decision
    seed: the scenes of episode i derive from it and i
    """

    checkpoint: Path
    out: Path
    world: WorldConfig = WorldConfig(cameras=("top",))
    steps: int = 40
    episodes: int = 5
    planners: tuple[str, ...] = field(default=("graphmpc",), metadata=option(flag="--planner", metavar="PLANNER"))
    candidates: int | None = field(default=None, metadata=option(show="256"))
    score: str = field(default="keypoints", metadata=option(choices=PLAN_SCORES))
    horizon: int = 3
    iterations: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        set_field(self, "checkpoint", Path(self.checkpoint))
        set_field(self, "out", Path(self.out))
        one_of("score", self.score, PLAN_SCORES)
        set_field(self, "planners", distinct("planner", self.planners, PLANNER_NAMES))
        for name, top in (("steps", 10_000), ("episodes", 100_000), ("horizon", 50), ("iterations", 100)):
            integer(name, getattr(self, name), 1, top)
        if self.candidates is not None:
            integer("candidates", self.candidates, 1, 65536)
        integer("seed", self.seed, 0)
        if len(self.world.cameras) != 1:
            raise CameraError(f"camera: a planner sees one view, got {list(self.world.cameras)!r}")

    @property
    def camera(self) -> str:
        """The view the planner sees and plans in."""
        return self.world.cameras[0]

    def candidates_for(self, planner: str) -> int:
        """Every planner, the oracle too, scores the same number of candidates (256 unless given)."""
        return 256 if self.candidates is None else self.candidates

    def to_json(self) -> dict:
        return to_json(self)

    @classmethod
    def from_json(cls, d: dict) -> PlanConfig:
        """A plan folder's config.json; also the flat layout of earlier versions."""
        flat = ("arena", "objects", "geometry", "background", "image_size", "ycb_root")
        d = nest(d, "world", flat, cameras=[d.get("camera", "top")])
        d.pop("camera", None)
        return from_json(cls, d)
