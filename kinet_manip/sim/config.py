"""WorldConfig: what one push world holds and how it is simulated. Imports neither robosuite nor MuJoCo."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from kinet_manip.errors import ArenaError, CameraError, ConfigError
from kinet_manip.settings import distinct, integer, one_of, option, set_field
from kinet_manip.sim.robot import load_robot

ARENAS = ("blocks", "ycb")
GEOMETRIES = ("train", "ood")
BACKGROUNDS = ("fixed", "random")
CAMERAS = ("top", "angled")
MAX_OBJECTS = 5
CONTROL_RATES = (10, 20, 25, 50, 100)


@dataclass(frozen=True)
class WorldConfig:
    """What one push world holds and how it is simulated.

    arena: blocks (sampled blocks) or ycb (objects from a YCB root)
    objects: how many objects, 1 to 5
    geometry: blocks: train (moderate cuboids) or ood (bars, L, T and prism shapes)
    background: table: fixed (white; wood for YCB) or random (one of 10 textures per episode)
    cameras: comma-separated, from top, angled; pushes are logged in the first one's pixels
    image_size: square image side in pixels, a multiple of 4 from 16 to 512; 64 is what KINet learns from
    ycb_root: YCB objects folder for --arena ycb
    ycb_objects: restrict the YCB draw to these ids
    robot: the arm: the name of a file in robots/ (sawyer, panda, ur5e) or the path of a robot .toml (docs/robots.md)
    control_freq: IK and joint-target rate in Hz; 20 keeps mink under 10% of a push
    """

    arena: str = field(default="blocks", metadata=option(choices=ARENAS))
    objects: int = 3
    geometry: str = field(default="train", metadata=option(choices=GEOMETRIES))
    background: str = field(default="fixed", metadata=option(choices=BACKGROUNDS))
    cameras: tuple[str, ...] = ("top", "angled")
    image_size: int = 64
    ycb_root: Path | None = field(default=None, metadata=option(show="$KINET_YCB_ROOT"))
    ycb_objects: tuple[str, ...] | None = None
    robot: str = "sawyer"
    control_freq: int = 20

    def __post_init__(self) -> None:
        one_of("arena", self.arena, ARENAS, ArenaError)
        integer("objects", self.objects, 1, MAX_OBJECTS, ArenaError)
        one_of("geometry", self.geometry, GEOMETRIES, ArenaError)
        if self.arena != "blocks" and self.geometry != "train":
            raise ArenaError(
                f"geometry {self.geometry!r} shapes blocks only; arena {self.arena!r} takes its shapes from its objects"
            )
        one_of("background", self.background, BACKGROUNDS, ArenaError)
        set_field(self, "cameras", distinct("cameras", self.cameras, CAMERAS, CameraError))
        if (
            isinstance(self.image_size, bool)
            or not isinstance(self.image_size, int)
            or not 16 <= self.image_size <= 512
            or self.image_size % 4
        ):
            raise ConfigError(
                f"image_size must be a multiple of 4 from 16 to 512 (KINet's maps are a quarter of the "
                f"side), got {self.image_size!r}"
            )
        load_robot(self.robot)  # a robot file with a missing or mistyped field is refused here, before anything runs
        one_of("control_freq", self.control_freq, CONTROL_RATES)
        if self.ycb_root is not None:
            set_field(self, "ycb_root", Path(self.ycb_root))
        if self.ycb_objects is not None:
            set_field(self, "ycb_objects", tuple(self.ycb_objects))
