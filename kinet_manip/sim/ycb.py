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
# The default draw keeps to objects that rest below the gripper's palm. While the grip site pushes
# 2 cm above the table the palm (a 5 cm-radius cylinder) rides 6 cm above it (5.8 cm on the Panda
# gripper, which pushes at 3.2 cm): a taller object is pushed by the palm, high up, and topples, and
# the descending palm lands on it (the push is refused). Each object rests as load_object puts it.
# Measured (docs/notes/ycb-rest-poses.md, `research/ycb_rest_poses.py --pushes 20 --seeds 3`, 60
# random pushes per pose): every pose below the palm tipped 0% of its pushes and had no refusals;
# every pose above it but the flat cracker box tipped 50-100%. In ../shared/ycb the draw is 004
# (flat), 006 and 035 (on their sides), 007 (standing), 008, 009 and 010 (flat): at most 5.8 cm tall.
# Out: 002 and 005 (standing they topple, lying they roll), 003 (flat it does not tip, but at 6.6 cm
# its top is above the palm: 13-15% of pushes refused).
DEFAULT_MAX_HEIGHT = 0.058
# Placement gives each object a random yaw, its centre OBJECT_MARGIN inside the push region and (YCB)
# every corner of its footprint inside the region, so wide objects only fit few at a time. By scene
# size, 1 to 5 objects: the widest footprint radius for which every set of that size was placed in 20
# of 20 tries (`research/ycb_rest_poses.py --fit 10 --seeds 2`; measured for 1-4 with the corners kept
# 3 cm inside as well, which needs no wider room): the drill (13.1 cm) alone, the mustard bottle
# (10.7 cm) in twos, the sugar box (9.9 cm) in threes, four of 007-010 (at most 7.1 cm), and five:
# 004 and 007-010 (placed 20 of 20, docs/notes/ycb-rest-poses.md).
DEFAULT_MAX_RADIUS = (0.14, 0.11, 0.10, 0.09, 0.10)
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
        raise YCBError(f"YCB root {str(path)!r} holds no objects: expected <id>_<name>/{MESH_SUBDIR}/textured.obj")
    return path.resolve()


def list_objects(root: Path) -> list[str]:
    """Object folder names (e.g. 003_cracker_box) that have a textured google_16k mesh, sorted."""
    return sorted(p.parent.parent.name for p in Path(root).glob(f"*/{MESH_SUBDIR}/textured.obj") if p.is_file())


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


# Rest poses, named by the side of the object's own frame (its manifest or mesh frame) that faces the
# table, and the rotation (wxyz) that puts it there; "-z" is the frame's own orientation. LOWEST is
# the pose whose centre of mass is lowest: a box on its largest face, a cylinder on whichever of its
# end or its side is lower, a hull on the stable face of its convex hull (trimesh) that is lowest.
_H = float(np.sqrt(0.5))
REST_QUATS: dict[str, tuple[float, float, float, float] | None] = {
    "-z": None,
    "+z": (0.0, 1.0, 0.0, 0.0),
    "-x": (_H, 0.0, -_H, 0.0),
    "+x": (_H, 0.0, _H, 0.0),
    "-y": (_H, _H, 0.0, 0.0),
    "+y": (_H, -_H, 0.0, 0.0),
}
LOWEST = "lowest"
REST_POSES = (*REST_QUATS, LOWEST)


def default_rest(kind: str) -> str:
    """The rest pose of an object whose collision shape is `kind` (see load_object)."""
    return "-z" if kind == "cylinder" else LOWEST


def _matrix(quat: tuple[float, float, float, float] | None) -> np.ndarray:
    if quat is None:
        return np.eye(3)
    flat = np.zeros(9)
    mujoco.mju_quat2Mat(flat, np.array(quat, dtype=float))
    return flat.reshape(3, 3)


def _quat(rot: np.ndarray) -> tuple[float, float, float, float] | None:
    if np.allclose(rot, np.eye(3)):
        return None
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
    return tuple(float(v) for v in quat)


@functools.lru_cache(maxsize=64)
def _lowest_hull_rotation(mesh: Path, stamp: tuple) -> np.ndarray:
    """The rotation (3x3) that rests the convex hull of `mesh` on its stable face with the lowest centre of
    mass, turned about the vertical so its footprint's bounding box is smallest. `stamp` keys the cache."""
    import trimesh

    hull = trimesh.Trimesh(vertices=_obj_vertices(mesh)).convex_hull
    transforms, _ = trimesh.poses.compute_stable_poses(hull, n_samples=1, sigma=0.0)
    heights = [(t[:3, :3] @ hull.center_mass + t[:3, 3])[2] for t in transforms]
    rot = np.asarray(transforms[int(np.argmin(heights))][:3, :3])
    xy = hull.vertices @ rot[:2].T
    yaws = np.radians(np.arange(0.0, 90.0, 0.5))
    turns = np.stack([np.cos(yaws), -np.sin(yaws), np.sin(yaws), np.cos(yaws)], axis=1).reshape(-1, 2, 2)
    spans = np.ptp(np.einsum("kij,nj->kni", turns, xy), axis=1)
    yaw = yaws[int(np.argmin(spans.prod(axis=1)))]
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ rot


def _rest_rotation(kind: str, rest: str, half: np.ndarray, mesh: Path) -> tuple[np.ndarray, tuple | None]:
    """The rotation (3x3) and quaternion (wxyz, None for none) of rest pose `rest`."""
    if rest == LOWEST and kind == "hull":
        rot = _lowest_hull_rotation(mesh.resolve(), (mesh.stat().st_size, mesh.stat().st_mtime_ns))
        return rot, _quat(rot)
    if rest == LOWEST:
        sides = ("-x", "-y", "-z") if kind == "box" else ("-z", "-x")
        rest = min(sides, key=lambda side: (np.abs(_matrix(REST_QUATS[side])) @ half)[2])
    return _matrix(REST_QUATS[rest]), REST_QUATS[rest]


def load_object(root: Path, object_id: str, name: str, rest: str | None = None) -> ObjectSpec:
    """The ObjectSpec of YCB object `object_id` under `root`, named `name` in the scene, resting in pose
    `rest` (one of REST_POSES; default: `default_rest`), its footprint centred on the body origin.

    By default a box primitive and a convex hull rest in their lowest pose (a box on its largest face:
    standing on a small one, it topples at the first push); a cylinder stands (lying, it rolls)."""
    folder = root / object_id / MESH_SUBDIR
    mesh = folder / "textured.obj"
    if not mesh.is_file():
        raise YCBError(f"YCB object {object_id!r} not found under {str(root)!r}; have: {', '.join(list_objects(root))}")
    texture = folder / "texture_map.png"
    entry = _read_manifest(root).get(object_id, {})
    col = entry.get("collision") or {}
    visual_pos = np.array(entry.get("visual_pos", (0.0, 0.0, 0.0)), dtype=float)
    kind = col.get("type") if col.get("type") in ("box", "cylinder") else "hull"
    collision_pos = np.array(col.get("pos", visual_pos), dtype=float)
    verts = None
    if kind == "box":
        half = np.array(col["size"], dtype=float)
        size = tuple(float(v) for v in half)
    elif kind == "cylinder":
        r, hh = (float(v) for v in col["size"])
        half, size = np.array([r, r, hh]), (r, hh)
    else:
        verts = _obj_vertices(mesh) + collision_pos
        half, size = np.ptp(verts, axis=0) / 2, ()
    if "mass_kg" in entry:
        mass = float(entry["mass_kg"])
    elif kind == "hull":
        import trimesh

        mass = HULL_DENSITY * float(trimesh.Trimesh(vertices=verts).convex_hull.volume)
    else:
        mass = HULL_DENSITY * float(np.prod(2 * half))
    rest = default_rest(kind) if rest is None else rest
    if rest not in REST_POSES:
        raise YCBError(f"rest pose {rest!r} of YCB object {object_id!r} is not one of {', '.join(REST_POSES)}")
    rot, quat = _rest_rotation(kind, rest, half, mesh)
    if verts is None:  # a primitive turned by a quarter turn: its box stays axis-aligned
        centre, half = rot @ collision_pos, np.abs(rot) @ half
    else:
        turned = verts @ rot.T
        lo, hi = turned.min(axis=0), turned.max(axis=0)
        centre, half = (hi + lo) / 2, (hi - lo) / 2
    # Turned onto its side, the shape is moved so that its footprint is centred over the origin, its bottom on it.
    shift = np.array([0.0, 0.0, half[2]]) - centre
    pos = centre + shift
    collision_pos, visual = rot @ collision_pos + shift, rot @ visual_pos + shift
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


def default_pool(specs: dict[str, ObjectSpec], n: int) -> list[str]:
    """The objects of `specs` (by id, as load_object rests them) that a scene of `n` draws by default:
    at most DEFAULT_MAX_HEIGHT tall, and no wider (footprint radius) than DEFAULT_MAX_RADIUS[n - 1]."""
    cap = DEFAULT_MAX_RADIUS[min(n, len(DEFAULT_MAX_RADIUS)) - 1]
    return [o for o, s in specs.items() if s.height <= DEFAULT_MAX_HEIGHT and s.footprint_radius <= cap]


def sample_objects(rng: np.random.Generator, root: Path, n: int, pool: list[str] | None = None) -> list[ObjectSpec]:
    """n distinct YCB objects drawn from `pool` (default: `default_pool` of the root's objects)."""
    available = list_objects(root)
    missing = sorted(set(pool or ()) - set(available))
    if missing:
        raise YCBError(f"YCB objects {', '.join(missing)} not found under {str(root)!r}; have: {', '.join(available)}")
    specs = {o: load_object(root, o, o) for o in (available if pool is None else pool)}
    named = pool is not None
    pool = list(pool) if named else default_pool(specs, n)
    if n > len(pool):
        cap = DEFAULT_MAX_RADIUS[min(n, len(DEFAULT_MAX_RADIUS)) - 1]
        why = (
            ""
            if named
            else (
                f" (the default pool keeps objects at most {DEFAULT_MAX_HEIGHT} m tall as they rest and, "
                f"in a scene of {n}, at most {cap} m in footprint radius, so that they fit the push region "
                "together; name others to use them)"
            )
        )
        raise YCBError(f"asked for {n} YCB objects but the pool holds {len(pool)}: {', '.join(pool) or 'none'}{why}")
    chosen = rng.choice(len(pool), size=n, replace=False)
    return [replace(specs[pool[int(k)]], name=f"object_{i}") for i, k in enumerate(chosen)]
