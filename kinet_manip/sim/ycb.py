"""YCB objects from a root laid out like the official `google_16k` download.

    <root>/<id>_<name>/google_16k/textured.obj, texture_map.png
    <root>/manifest.json   (optional: mass and a collision primitive per object)

Contact uses the manifest's primitive when there is one (16k-face meshes are slow and jittery
to collide), else the convex hull of the mesh; looks always use the textured mesh.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

from kinet_manip.errors import YCBError
from kinet_manip.sim.objects import MeshSource, ObjectSpec

YCB_ROOT_ENV = "KINET_YCB_ROOT"
MESH_SUBDIR = "google_16k"
HULL_DENSITY = 400.0  # kg/m^3, for objects the manifest does not weigh
# The default draw keeps to objects that only the fingers touch. While the grip site pushes 2 cm
# above the table the gripper's palm (a 5 cm-radius cylinder) starts 6 cm above it: a taller
# object is pushed by the palm, high up, and topples (cans then roll about, and the descending
# palm lands on them). Boxes rest on their largest face (see load_object), so the draw is: at
# most 5.5 cm tall as it rests, with a footprint radius of at most 9 cm.
# In ../shared/ycb this leaves 007, 008, 009 and 010 (lying): at most four at a time (the sugar
# box, lying, is 5.5 cm tall but 10 cm in radius: five objects with it do not fit the push region).
# Name others explicitly.
DEFAULT_MAX_HEIGHT = 0.055
DEFAULT_MAX_RADIUS = 0.09
# A texture atlas leaves its unused area black. Texture coordinates that land there for most
# vertices are read in the wrong row order (meshes converted from MuJoCo's .msh keep MuJoCo's
# top-down v, where OBJ counts v from the bottom): the texture is then loaded flipped.
BACKGROUND_TEXEL = 10  # a texel whose channels are all below this is atlas background
FLIPPED_BACKGROUND_SHARE = 0.2


def resolve_root(root: str | Path | None) -> Path:
    """The YCB root, absolute: the argument, else $KINET_YCB_ROOT; it must exist and hold objects. A relative
    root is taken from the working directory (MuJoCo would read it against the model's folder)."""
    if root is None:
        root = os.environ.get(YCB_ROOT_ENV)
    if root is None or str(root) == "":
        raise YCBError(f"no YCB root given: pass --ycb-root DIR or set ${YCB_ROOT_ENV}")
    path = Path(root).expanduser()
    if not path.is_dir():
        raise YCBError(f"YCB root {str(path)!r} does not exist or is not a directory")
    if not list_objects(path):
        raise YCBError(
            f"YCB root {str(path)!r} holds no objects: expected <id>_<name>/{MESH_SUBDIR}/textured.obj"
        )
    return path.resolve()


def list_objects(root: Path) -> list[str]:
    """Object folder names (e.g. 003_cracker_box) that have a textured google_16k mesh, sorted."""
    return sorted(
        p.parent.parent.name for p in Path(root).glob(f"*/{MESH_SUBDIR}/textured.obj") if p.is_file()
    )


def _read_manifest(root: Path) -> dict:
    path = root / "manifest.json"
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise YCBError(f"YCB manifest {str(path)!r} is not valid JSON: {exc}") from exc


def _obj_vertices(path: Path) -> np.ndarray:
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    if not rows:
        raise YCBError(f"mesh {str(path)!r} has no vertices")
    return np.asarray(rows, dtype=float)


def _obj_texcoords(path: Path) -> np.ndarray:
    rows = [line.split()[1:3] for line in path.read_text().splitlines() if line.startswith("vt ")]
    return np.asarray(rows, dtype=float).reshape(-1, 2)


@functools.lru_cache(maxsize=64)
def _texcoords_top_down(mesh: Path, texture: Path, stamp: tuple) -> bool:
    """Whether `mesh`'s texture coordinates count rows from the top of `texture` (see
    FLIPPED_BACKGROUND_SHARE). `stamp` (sizes and mtimes) keys the cache to the files' contents."""
    from PIL import Image

    uv = _obj_texcoords(mesh)
    if len(uv) == 0:
        return False
    with Image.open(texture) as image:
        texels = np.asarray(image.convert("RGB"))
    h, w = texels.shape[:2]
    cols = np.clip((uv[:, 0] % 1.0 * w).astype(int), 0, w - 1)

    def background_share(rows: np.ndarray) -> float:
        return float(np.mean(texels[np.clip(rows.astype(int), 0, h - 1), cols].max(axis=1) < BACKGROUND_TEXEL))

    bottom_up = background_share((1.0 - uv[:, 1] % 1.0) * h)
    top_down = background_share(uv[:, 1] % 1.0 * h)
    return bottom_up > FLIPPED_BACKGROUND_SHARE and top_down < bottom_up / 4


def texcoords_top_down(mesh: Path, texture: Path) -> bool:
    stamp = tuple((p.stat().st_size, p.stat().st_mtime_ns) for p in (mesh, texture))
    return _texcoords_top_down(Path(mesh).resolve(), Path(texture).resolve(), stamp)


# Rotations (wxyz) that turn a box's x or y axis upright.
_REST_QUATS = {0: (np.sqrt(0.5), 0.0, -np.sqrt(0.5), 0.0), 1: (np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0)}


def load_object(root: Path, object_id: str, name: str) -> ObjectSpec:
    """The ObjectSpec of YCB object `object_id` under `root`, named `name` in the scene.

    A box primitive rests on its largest face (standing on a small one, a box topples at the first
    push); a cylinder stands (lying, it would roll); a hull keeps the mesh's own orientation."""
    folder = root / object_id / MESH_SUBDIR
    mesh = folder / "textured.obj"
    if not mesh.is_file():
        raise YCBError(f"YCB object {object_id!r} not found under {str(root)!r}; have: {', '.join(list_objects(root))}")
    texture = folder / "texture_map.png"
    entry = _read_manifest(root).get(object_id, {})
    col = entry.get("collision") or {}
    visual_pos = tuple(float(v) for v in entry.get("visual_pos", (0.0, 0.0, 0.0)))
    kind = col.get("type") if col.get("type") in ("box", "cylinder") else "hull"
    pos = np.array(col.get("pos", visual_pos), dtype=float)
    if kind == "box":
        half = np.array(col["size"], dtype=float)
        size = tuple(half)
    elif kind == "cylinder":
        r, hh = (float(v) for v in col["size"])
        half = np.array([r, r, hh])
        size = (r, hh)
    else:
        verts = _obj_vertices(mesh)
        lo, hi = (verts + pos).min(axis=0), (verts + pos).max(axis=0)
        half, pos, size = (hi - lo) / 2, (hi + lo) / 2, ()
    if "mass_kg" in entry:
        mass = float(entry["mass_kg"])
    elif kind == "hull":
        import trimesh

        mass = HULL_DENSITY * float(trimesh.Trimesh(vertices=verts).convex_hull.volume)
    else:
        mass = HULL_DENSITY * float(np.prod(2 * half))
    collision_pos = np.array(pos if kind != "hull" else col.get("pos", visual_pos), dtype=float)
    visual = np.array(visual_pos)
    quat = None
    if kind == "box" and int(np.argmin(half)) != 2:
        # A box rests on its largest face: turn its shortest axis upright, its centre over the origin.
        quat = _REST_QUATS[int(np.argmin(half))]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.array(quat))
        rot = rot.reshape(3, 3)
        half = np.abs(rot) @ half
        shift = np.array([0.0, 0.0, half[2]]) - rot @ pos
        pos = rot @ pos + shift
        collision_pos, visual = pos, rot @ visual + shift
    return ObjectSpec(
        name=name,
        kind="ycb",
        label=object_id,
        rgba=(1.0, 1.0, 1.0, 1.0),
        mass=mass,
        bbox_min=tuple(float(v) for v in pos - half),
        bbox_max=tuple(float(v) for v in pos + half),
        mesh=MeshSource(
            visual_mesh=mesh,
            texture=texture if texture.is_file() else None,
            texture_vflip=texture.is_file() and texcoords_top_down(mesh, texture),
            collision=kind,
            collision_size=size,
            collision_pos=tuple(float(v) for v in collision_pos),
            visual_pos=tuple(float(v) for v in visual),
            quat=quat,
        ),
    )


def sample_objects(rng: np.random.Generator, root: Path, n: int, pool: list[str] | None = None) -> list[ObjectSpec]:
    """n distinct YCB objects drawn from `pool` (default: the root's objects that are at most
    DEFAULT_MAX_HEIGHT tall with a footprint radius of at most DEFAULT_MAX_RADIUS)."""
    available = list_objects(root)
    missing = sorted(set(pool or ()) - set(available))
    if missing:
        raise YCBError(f"YCB objects {', '.join(missing)} not found under {str(root)!r}; have: {', '.join(available)}")
    specs = {o: load_object(root, o, o) for o in (available if pool is None else pool)}
    if pool is None:
        pool = [o for o, s in specs.items() if s.height <= DEFAULT_MAX_HEIGHT and s.footprint_radius <= DEFAULT_MAX_RADIUS]
    pool = list(pool)
    if n > len(pool):
        raise YCBError(
            f"asked for {n} YCB objects but the pool holds {len(pool)}: {', '.join(pool) or 'none'} "
            f"(the default pool keeps objects at most {DEFAULT_MAX_HEIGHT} m tall; name others to use them)"
        )
    chosen = rng.choice(len(pool), size=n, replace=False)
    return [replace(specs[pool[int(k)]], name=f"object_{i}") for i, k in enumerate(chosen)]
