"""Probe: how far an image region's centre lies from where the object's pose puts it, as the object turns.

The settled rule (kinet_manip/planning/settled.py) calls an object at its goal when its image region's
centre lies within a pixel of the goal region's. The task measures the objects' body positions, which for
a YCB object is the centre of its footprint. This places each shared YCB object alone on the table at
eight turns and prints, per object, the median and the largest distance (px, top view, 64 px) between
its projected body position and three centres of its region: the pixel centroid, the middle of its
extent along its principal axes, and the centre of the smallest rectangle that holds it (the one the
rule uses). The poses are read to measure the proxy, as evaluation reads them; nothing here plans.

    .venv/bin/python research/region_centres.py --ycb-root ../shared/ycb
"""

from __future__ import annotations

import argparse

import numpy as np

from kinet_manip.control.pusher import Pusher
from kinet_manip.planning.free_space import FreeSpace, _rect_centre
from kinet_manip.sim import ycb
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.world import PushWorld


def principal_extent_centre(pixels: np.ndarray) -> np.ndarray:
    mean = pixels.mean(axis=0)
    _, axes = np.linalg.eigh(np.cov((pixels - mean).T))
    along = (pixels - mean) @ axes
    return mean + axes @ ((along.max(axis=0) + along.min(axis=0)) / 2)


CENTRES = {
    "centroid": lambda pixels: pixels.mean(axis=0),
    "principal extent": principal_extent_centre,
    "smallest rectangle": _rect_centre,
}


def turned_errors(root: str, label: str, turns: int) -> dict[str, list[float]]:
    """Per centre of CENTRES, its distance (px) from the object's projected position at each turn."""
    errors: dict[str, list[float]] = {name: [] for name in CENTRES}
    world = PushWorld(WorldConfig(arena="ycb", ycb_root=root, ycb_objects=(label,), objects=1, cameras=("top",)), 0)
    with world:
        pusher = Pusher(world)
        pusher.reset()
        free = FreeSpace(world.table_image("top"), world.cameras["top"], pusher.footprint())
        pose = np.concatenate([[-0.03, 0.04], world.object_poses()[0, 2:3], np.zeros(4)])
        for yaw in np.linspace(0.0, 2 * np.pi, turns, endpoint=False):
            pose[3], pose[6] = np.cos(yaw / 2), np.sin(yaw / 2)  # w and z: a turn about the vertical
            world.set_object_poses(pose[None])
            world.settle(pusher.home_q, 0.3)
            v, u = np.nonzero(free.occupied(world.render("top")))
            pixels = np.stack([u, v], axis=1).astype(float)
            where = world.cameras["top"].project(world.object_poses()[:1, :3])[0]
            for name, centre in CENTRES.items():
                errors[name].append(float(np.linalg.norm(centre(pixels) - where)))
    return errors


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ycb-root", required=True)
    p.add_argument("--turns", type=int, default=8)
    args = p.parse_args()
    print("| object | " + " | ".join(f"{name}: median / largest (px)" for name in CENTRES) + " |")
    print("|---|" + "---|" * len(CENTRES))
    for label in ycb.list_objects(args.ycb_root):
        errors = turned_errors(args.ycb_root, label, args.turns)
        cells = " | ".join(f"{np.median(e):.2f} / {np.max(e):.2f}" for e in errors.values())
        print(f"| {label} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
