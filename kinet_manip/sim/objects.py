"""Object descriptions: sampled blocks (train and out-of-distribution shapes) and their colours.

An ObjectSpec is plain data; `sim.models` turns it into a robosuite model. Sizes are half extents
in metres, in the object body frame (the bounding box of its collision shape is given in that
frame; for blocks its centre is the origin, for YCB objects the origin is at the bottom).
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinet_manip.errors import ArenaError
from kinet_manip.sim.config import GEOMETRIES, MAX_OBJECTS

OOD_SHAPES = ("bar", "L", "T", "prism")
BLOCK_DENSITY = 500.0  # kg/m^3: a 5 cm wooden cube weighs about 60 g


@dataclass(frozen=True)
class Part:
    """One box of a block built from boxes: half sizes and the offset of its centre."""

    half_size: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class MeshSource:
    """A mesh-based object: a visual mesh (optionally textured) and its collision shape.

    collision is "box" (size = half sizes), "cylinder" (size = radius, half height) or "hull"
    (the convex hull of `collision_mesh`, or of the visual mesh when that is None).
    Positions are offsets in the object's body frame. texture_vflip: the mesh's texture
    coordinates count rows from the image's top (not OBJ's bottom-up v), so the texture is loaded
    upside down to match. quat (wxyz), if given, turns both the collision shape and the visual
    mesh in the body frame (the rest pose an object is placed in).
    """

    visual_mesh: Path
    texture: Path | None
    collision: str
    collision_size: tuple[float, ...] = ()
    collision_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    visual_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    collision_mesh: Path | None = None
    texture_vflip: bool = False
    quat: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class ObjectSpec:
    """Everything needed to build, place and describe one object."""

    name: str
    kind: str
    rgba: tuple[float, float, float, float]
    mass: float
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    parts: tuple[Part, ...] = ()
    mesh: MeshSource | None = None
    label: str = ""

    @property
    def footprint_radius(self) -> float:
        """Radius of the smallest origin-centred circle holding the footprint, whatever the yaw."""
        lo, hi = np.array(self.bbox_min[:2]), np.array(self.bbox_max[:2])
        corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
        return float(np.max(np.linalg.norm(corners, axis=1)))

    @property
    def height(self) -> float:
        return float(self.bbox_max[2] - self.bbox_min[2])

    @property
    def bottom_offset(self) -> float:
        """Distance from the body origin down to the object's lowest collision point."""
        return float(-self.bbox_min[2])

    def describe(self) -> dict:
        """A JSON-ready summary (for episode metadata and demo output)."""
        return {
            "name": self.name,
            "kind": self.kind,
            "label": self.label,
            "size": [round(float(h - lo), 5) for lo, h in zip(self.bbox_min, self.bbox_max)],
            "colour": [round(float(c), 4) for c in self.rgba],
            "mass": round(float(self.mass), 5),
        }


def sample_colours(rng: np.random.Generator, n: int) -> list[tuple[float, float, float, float]]:
    """n saturated colours with hues spread around the wheel, so objects stay distinguishable."""
    offset = rng.uniform(0.0, 1.0)
    colours = []
    for i in range(n):
        hue = (offset + i / n + rng.uniform(-0.25, 0.25) / n) % 1.0
        sat = rng.uniform(0.65, 1.0)
        val = rng.uniform(0.55, 0.95)
        r, g, b = colorsys.hsv_to_rgb(hue, sat, val)
        colours.append((r, g, b, 1.0))
    return colours


def _box_spec(name: str, kind: str, rgba, parts: list[Part]) -> ObjectSpec:
    lo = np.min([np.subtract(p.offset, p.half_size) for p in parts], axis=0)
    hi = np.max([np.add(p.offset, p.half_size) for p in parts], axis=0)
    centre = (lo + hi) / 2
    parts = [Part(p.half_size, tuple(float(v) for v in np.subtract(p.offset, centre))) for p in parts]
    volume = sum(8 * np.prod(p.half_size) for p in parts)
    return ObjectSpec(
        name=name,
        kind=kind,
        rgba=rgba,
        mass=float(BLOCK_DENSITY * volume),
        bbox_min=tuple(float(v) for v in lo - centre),
        bbox_max=tuple(float(v) for v in hi - centre),
        parts=tuple(parts),
    )


def _cuboid(rng: np.random.Generator) -> list[Part]:
    """Training range: cuboids 4-6 cm wide with an aspect ratio of at most 1.5."""
    a = rng.uniform(0.02, 0.03)
    b = a * rng.uniform(1.0, 1.5)
    if rng.uniform() < 0.5:
        a, b = b, a
    return [Part((a, b, rng.uniform(0.02, 0.025)))]


def _ood_parts(rng: np.random.Generator, shape: str) -> list[Part]:
    hz = rng.uniform(0.02, 0.025)
    if shape == "bar":
        return [Part((rng.uniform(0.05, 0.07), rng.uniform(0.012, 0.016), hz))]
    arm_len, w = rng.uniform(0.035, 0.05), rng.uniform(0.012, 0.016)
    if shape == "L":
        return [
            Part((arm_len, w, hz), (0.0, 0.0, 0.0)),
            Part((w, arm_len, hz), (-arm_len + w, arm_len - w, 0.0)),
        ]
    # T: a cross bar and a stem below its middle
    return [
        Part((arm_len, w, hz), (0.0, 0.0, 0.0)),
        Part((w, arm_len * 0.8, hz), (0.0, -(arm_len * 0.8) - w, 0.0)),
    ]


def _prism_outline(rng: np.random.Generator) -> np.ndarray:
    """An elongated convex polygon (3-6 corners) 9-12 cm long: a trimesh-extruded prism."""
    k = int(rng.integers(3, 7))
    angles = np.sort(rng.uniform(0, 2 * np.pi, size=k))
    pts = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    pts *= np.array([rng.uniform(0.045, 0.06), rng.uniform(0.02, 0.03)])
    return pts


def sample_blocks(rng: np.random.Generator, n: int, geometry: str, mesh_dir: Path) -> list[ObjectSpec]:
    """n blocks named object_0..object_{n-1}; `mesh_dir` receives the meshes of prism shapes."""
    if not 1 <= n <= MAX_OBJECTS:
        raise ArenaError(f"objects must be between 1 and {MAX_OBJECTS}, got {n}")
    if geometry not in GEOMETRIES:
        raise ArenaError(f"geometry must be one of {', '.join(GEOMETRIES)}, got {geometry!r}")
    colours = sample_colours(rng, n)
    specs = []
    for i in range(n):
        name = f"object_{i}"
        if geometry == "train":
            specs.append(_box_spec(name, "cuboid", colours[i], _cuboid(rng)))
            continue
        shape = OOD_SHAPES[int(rng.integers(len(OOD_SHAPES)))]
        if shape == "prism":
            specs.append(_prism_spec(name, colours[i], rng, mesh_dir))
        else:
            specs.append(_box_spec(name, shape, colours[i], _ood_parts(rng, shape)))
    return specs


def _prism_spec(name: str, rgba, rng: np.random.Generator, mesh_dir: Path) -> ObjectSpec:
    import trimesh

    outline = _prism_outline(rng)
    hz = rng.uniform(0.02, 0.025)
    corners = np.concatenate([np.c_[outline, np.full(len(outline), -hz)], np.c_[outline, np.full(len(outline), hz)]])
    mesh = trimesh.Trimesh(vertices=corners).convex_hull
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh_dir.mkdir(parents=True, exist_ok=True)
    path = mesh_dir / f"{name}_prism.stl"
    mesh.export(path)
    lo, hi = mesh.bounds
    return ObjectSpec(
        name=name,
        kind="prism",
        rgba=rgba,
        mass=float(BLOCK_DENSITY * mesh.volume),
        bbox_min=tuple(float(v) for v in lo),
        bbox_max=tuple(float(v) for v in hi),
        mesh=MeshSource(visual_mesh=path, texture=None, collision="hull"),
    )
