"""Turn ObjectSpecs into robosuite object models (boxes, box compounds, textured meshes)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

import kinet_manip.sim.robosuite_quiet  # noqa: F401  (robosuite imported quietly, images upright)

# isort: split

from robosuite.models.objects import BoxObject, CompositeObject, MujocoXMLObject

from kinet_manip.sim.objects import ObjectSpec

# Contact parameters shared by every object: firm contacts, torsional and rolling friction as
# robosuite's defaults, so pushed objects slide rather than roll.
FRICTION = (1.0, 0.005, 0.0001)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def build_object(spec: ObjectSpec, workdir: Path):
    """A robosuite MujocoObject for `spec`; mesh objects get an MJCF file written under `workdir`."""
    if spec.mesh is not None:
        return MujocoXMLObject(
            str(_write_mesh_xml(spec, workdir)),
            name=spec.name,
            joints=[{"type": "free", "damping": "0.0005"}],
            obj_type="all",
            duplicate_collision_geoms=False,
        )
    volume = sum(8 * float(np.prod(p.half_size)) for p in spec.parts)
    density = spec.mass / volume
    if len(spec.parts) == 1 and spec.parts[0].offset == (0.0, 0.0, 0.0):
        return BoxObject(
            name=spec.name,
            size=list(spec.parts[0].half_size),
            rgba=list(spec.rgba),
            density=density,
            friction=FRICTION,
        )
    half = np.array(spec.bbox_max)
    return CompositeObject(
        name=spec.name,
        total_size=list(half),
        geom_types=["box"] * len(spec.parts),
        geom_sizes=[list(p.half_size) for p in spec.parts],
        geom_locations=[list(p.offset) for p in spec.parts],
        geom_frictions=[FRICTION] * len(spec.parts),
        rgba=list(spec.rgba),
        density=density,
        locations_relative_to_center=True,
    )


def _write_mesh_xml(spec: ObjectSpec, workdir: Path) -> Path:
    """MJCF in robosuite's object layout: a root body holding body "object" and three sites."""
    src = spec.mesh
    assert src is not None
    workdir.mkdir(parents=True, exist_ok=True)
    root = ET.Element("mujoco", model=spec.name)
    asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "mesh", name="visual_mesh", file=str(src.visual_mesh))
    material = "mat"
    if src.texture is not None:
        # colorspace linear: MuJoCo draws without converting back to sRGB, so a texture it decoded
        # from sRGB (its default for PNGs that say so) would come out about half as bright.
        flip = {"vflip": "true"} if src.texture_vflip else {}
        ET.SubElement(asset, "texture", name="tex", type="2d", file=str(src.texture), colorspace="linear", **flip)
        ET.SubElement(asset, "material", name=material, texture="tex", specular="0.2", shininess="0.1")
    else:
        ET.SubElement(asset, "material", name=material, rgba=_fmt(spec.rgba), specular="0.2", shininess="0.1")
    world = ET.SubElement(root, "worldbody")
    outer = ET.SubElement(world, "body")
    body = ET.SubElement(outer, "body", name="object")
    collision = {
        "pos": _fmt(src.collision_pos),
        "group": "0",
        "mass": f"{spec.mass:.6g}",
        "friction": _fmt(FRICTION),
        "condim": "4",
        "rgba": "0.5 0.5 0.5 1",
    }
    if src.collision == "box":
        collision.update(type="box", size=_fmt(src.collision_size))
    elif src.collision == "cylinder":
        collision.update(type="cylinder", size=_fmt(src.collision_size))
    else:
        hull_file = src.collision_mesh or src.visual_mesh
        ET.SubElement(asset, "mesh", name="hull_mesh", file=str(hull_file))
        collision.update(type="mesh", mesh="hull_mesh")
    turn = {} if src.quat is None else {"quat": _fmt(src.quat)}
    collision.update(turn)
    ET.SubElement(body, "geom", name="collision", **collision)
    ET.SubElement(
        body,
        "geom",
        name="visual",
        type="mesh",
        mesh="visual_mesh",
        material=material,
        pos=_fmt(src.visual_pos),
        **turn,
        group="1",
        contype="0",
        conaffinity="0",
        mass="0",
    )
    lo, hi = np.array(spec.bbox_min), np.array(spec.bbox_max)
    for site, pos in (
        ("bottom_site", (0, 0, lo[2])),
        ("top_site", (0, 0, hi[2])),
        ("horizontal_radius_site", (spec.footprint_radius, 0, 0)),
    ):
        ET.SubElement(outer, "site", name=site, pos=_fmt(pos), size="0.002", rgba="0 0 0 0")
    path = workdir / f"{spec.name}.xml"
    ET.ElementTree(root).write(path)
    return path
