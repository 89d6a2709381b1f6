"""Validated configuration dataclasses; every CLI builds one of these and nothing else parses input."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kinet_manip.errors import ArenaError, CameraError, ConfigError

ARENAS = ("blocks", "ycb")
GEOMETRIES = ("train", "ood")
BACKGROUNDS = ("fixed", "random")
CAMERAS = ("top", "angled")
MAX_OBJECTS = 5


@dataclass(frozen=True)
class WorldConfig:
    """What one push world holds and how it is simulated.

    arena: "blocks" (sampled blocks) or "ycb" (objects from a YCB root).
    objects: how many objects (1-5).
    geometry: "train" (moderate cuboids) or "ood" (bars, L, T and prism shapes); blocks only.
    background: "fixed" (white table; wood for YCB) or "random" (one of 10 table textures).
    cameras: which of "top" and "angled" to render.
    image_size: square image side in pixels (16-512); 64 is what KINet learns from.
    ycb_root: YCB root (None: $KINET_YCB_ROOT); ycb_objects: restrict the draw to these ids.
    kp: joint-position gain; 1000 tracks a push to about 1 mm (DESIGN.md pitfall 8).
    control_freq: IK and controller update rate in Hz; 20 keeps mink under 10% of a push.
    """

    arena: str = "blocks"
    objects: int = 3
    geometry: str = "train"
    background: str = "fixed"
    cameras: tuple[str, ...] = ("top", "angled")
    image_size: int = 64
    ycb_root: Path | None = None
    ycb_objects: tuple[str, ...] | None = None
    kp: float = 1000.0
    control_freq: int = 20

    def __post_init__(self) -> None:
        if self.arena not in ARENAS:
            raise ArenaError(f"arena must be one of {', '.join(ARENAS)}, got {self.arena!r}")
        if isinstance(self.objects, bool) or not isinstance(self.objects, int) or not 1 <= self.objects <= MAX_OBJECTS:
            raise ArenaError(f"objects must be an integer from 1 to {MAX_OBJECTS}, got {self.objects!r}")
        if self.geometry not in GEOMETRIES:
            raise ArenaError(f"geometry must be one of {', '.join(GEOMETRIES)}, got {self.geometry!r}")
        if self.background not in BACKGROUNDS:
            raise ArenaError(f"background must be one of {', '.join(BACKGROUNDS)}, got {self.background!r}")
        cams = tuple(self.cameras)
        if not cams or len(set(cams)) != len(cams) or any(c not in CAMERAS for c in cams):
            raise CameraError(f"cameras must be distinct names from {', '.join(CAMERAS)}, got {list(cams)!r}")
        object.__setattr__(self, "cameras", cams)
        if isinstance(self.image_size, bool) or not isinstance(self.image_size, int) or not 16 <= self.image_size <= 512:
            raise ConfigError(f"image_size must be an integer from 16 to 512, got {self.image_size!r}")
        if not 50.0 <= float(self.kp) <= 2000.0:
            raise ConfigError(f"kp must be between 50 and 2000, got {self.kp!r}")
        if not isinstance(self.control_freq, int) or self.control_freq not in (10, 20, 25, 50, 100):
            raise ConfigError(f"control_freq must be one of 10, 20, 25, 50, 100 Hz, got {self.control_freq!r}")
        if self.ycb_root is not None:
            object.__setattr__(self, "ycb_root", Path(self.ycb_root))


@dataclass(frozen=True)
class CollectConfig:
    """A random-push dataset: what `python -m kinet_manip.collect` writes.

    arena, geometry, background, cameras, image_size, ycb_root: as in WorldConfig.
    objects: (min, max) objects per episode, drawn uniformly per episode (min == max: fixed).
    episodes: episode files to write. pushes: executed pushes per episode (the paper: 90 blocks, 60 YCB);
        rejected attempts are logged too and do not count.
    seed: run seed; episode i's seed derives from (seed, i), so content never depends on workers or resume.
    """

    arena: str = "blocks"
    objects: tuple[int, int] = (3, 3)
    episodes: int = 10
    pushes: int = 25
    geometry: str = "train"
    background: str = "fixed"
    cameras: tuple[str, ...] = ("top",)
    image_size: int = 64
    ycb_root: Path | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.objects
        if any(isinstance(v, bool) or not isinstance(v, int) for v in (lo, hi)) or not 1 <= lo <= hi <= MAX_OBJECTS:
            raise ArenaError(f"objects must be N or A-B with 1 <= A <= B <= {MAX_OBJECTS}, got {lo}-{hi}")
        for name, value, top in (("episodes", self.episodes, 1_000_000), ("pushes", self.pushes, 10_000)):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ConfigError(f"{name} must be an integer from 1 to {top}, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        # Validates arena, geometry, background, cameras and image size with WorldConfig's rules.
        object.__setattr__(self, "cameras", self.world(lo).cameras)
        if self.ycb_root is not None:
            object.__setattr__(self, "ycb_root", Path(self.ycb_root))

    def world(self, objects: int) -> WorldConfig:
        """The world config of an episode with `objects` objects."""
        return WorldConfig(
            arena=self.arena,
            objects=objects,
            geometry=self.geometry,
            background=self.background,
            cameras=tuple(self.cameras),
            image_size=self.image_size,
            ycb_root=self.ycb_root,
        )

    def to_json(self) -> dict:
        return {
            "arena": self.arena,
            "objects": list(self.objects),
            "episodes": self.episodes,
            "pushes": self.pushes,
            "geometry": self.geometry,
            "background": self.background,
            "cameras": list(self.cameras),
            "image_size": self.image_size,
            "ycb_root": None if self.ycb_root is None else str(self.ycb_root),
            "seed": self.seed,
        }

    @classmethod
    def from_json(cls, d: dict) -> CollectConfig:
        d = dict(d)
        d["objects"] = tuple(d["objects"])
        d["cameras"] = tuple(d["cameras"])
        return cls(**d)
