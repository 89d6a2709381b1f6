"""How YCB objects rest under random pushes: per object and rest pose, the share of pushes that tip
it, roll it, or are refused by the push primitive.

One object at a time lies on the table of a PushWorld (arena ycb; the Sawyer unless --robot), pushed
as collection pushes it: draws of control.policy.RandomPushPolicy, planned and executed by
control.pusher.Pusher.
After each executed push the object is read where an episode logs it (the image boundary):
  tipped   its up axis is more than TILTED_DEG from the table's normal (it rests with it upright);
  rolled   it moved ROLL_MARGIN further than the push itself, or is still moving faster than ROLL_SPEED;
  left     its centre was pushed out of the push region (it slid there and stopped);
  moved    it moved more than MOVED (the push touched it).
An object that tipped, rolled, left or was missed is placed afresh before the next push. `refused` is the
share of drawn pushes the primitive refused (PushRejected.reason, counted per reason).

    MUJOCO_GL=egl .venv/bin/python research/ycb_rest_poses.py --pushes 20 --seeds 3
    MUJOCO_GL=egl .venv/bin/python research/ycb_rest_poses.py --fit 10 --seeds 2   # which sets fit the push region
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinet_manip.control.policy import RandomPushPolicy
from kinet_manip.control.pusher import Pusher
from kinet_manip.errors import ArenaError, PushRejected
from kinet_manip.sim import ycb
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.objects import ObjectSpec
from kinet_manip.sim.workspace import PUSH_REGION
from kinet_manip.sim.world import PushWorld

TILTED_DEG = 20.0
ROLL_MARGIN = 0.02  # m beyond the push's length
ROLL_SPEED = 0.05  # m/s at the boundary
MOVED = 0.005  # m
MAX_ATTEMPTS_PER_PUSH = 5  # as collection: refused draws are redrawn, up to this many per executed push
# A primitive's opposite sides are alike; a hull is tried on each side and in its lowest stable pose.
POSES = {"box": ("-z", "-y", "-x"), "cylinder": ("-z", "-x"), "hull": ycb.REST_POSES}
DEFAULT_ROOT = Path(__file__).resolve().parents[2] / "shared" / "ycb"


def tilt_deg(wxyz: np.ndarray) -> float:
    """Angle between a body's z axis and the world's, from its orientation (w, x, y, z)."""
    x, y = wxyz[1], wxyz[2]
    return float(np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0))))


class OneObjectWorld(PushWorld):
    """A PushWorld holding exactly `spec` (in the rest pose it was loaded in)."""

    def __init__(self, config: WorldConfig, seed: int, spec: ObjectSpec) -> None:
        self._spec = spec
        super().__init__(config, seed)

    def _sample_objects(self) -> list[ObjectSpec]:
        return [self._spec]


def palm_above_table(world: PushWorld, pusher: Pusher) -> float:
    """Lowest point of the hand above the fingers (palm, wrist) above the table while pushing (m)."""
    world.set_arm(pusher.home_q)  # the gripper points down at home as during a push
    site = world.data.site_xpos[world.ee_site]
    lowest = np.inf
    for g in world.robot_geoms:
        m = world.model
        if not (m.geom_contype[g] or m.geom_conaffinity[g]) or "finger" in m.geom(g).name:
            continue
        rot = world.data.geom_xmat[g].reshape(3, 3)
        half = np.abs(rot) @ m.geom_aabb[g][3:]
        centre = world.data.geom_xpos[g] + rot @ m.geom_aabb[g][:3]
        if np.linalg.norm(centre[:2] - site[:2]) < 0.15:
            lowest = min(lowest, centre[2] - half[2] - site[2])
    return float(pusher.push_height + lowest)


@dataclass
class Tally:
    """Counts over the pushes of one object in one rest pose."""

    spec: ObjectSpec
    palm: float = np.nan
    attempts: int = 0
    executed: int = 0
    moved: int = 0
    tipped: int = 0
    rolled: int = 0
    left: int = 0
    refused: Counter = field(default_factory=Counter)
    wall: float = 0.0


def probe(root: Path, object_id: str, rest: str, pushes: int, seeds: list[int], robot: str = "sawyer") -> Tally:
    """Push `object_id`, resting in pose `rest`, `pushes` times in each seed's world, with arm `robot`."""
    tally = Tally(ycb.load_object(root, object_id, "object_0", rest=rest))
    config = WorldConfig(arena="ycb", objects=1, ycb_root=root, image_size=16, robot=robot)
    policy = RandomPushPolicy()
    t0 = time.perf_counter()
    for seed in seeds:
        with OneObjectWorld(config, seed, tally.spec) as world:
            pusher = Pusher(world)
            tally.palm = palm_above_table(world, pusher)
            pusher.reset()
            rng = np.random.default_rng([seed, 2])
            executed = attempts = 0
            while executed < pushes and attempts < MAX_ATTEMPTS_PER_PUSH * pushes:
                before = world.object_poses()[0]
                push = policy.sample(rng, world.objects, world.object_poses())
                attempts += 1
                try:
                    pusher.push(push)
                except PushRejected as exc:
                    tally.refused[exc.reason] += 1
                    continue
                executed += 1
                after = world.object_poses()[0]
                moved = float(np.linalg.norm(after[:2] - before[:2]))
                speed = float(np.linalg.norm(world.data.qvel[world.object_dof_adr[0] : world.object_dof_adr[0] + 3]))
                tipped = tilt_deg(after[3:]) > TILTED_DEG
                rolled = not tipped and (moved > push.length + ROLL_MARGIN or speed > ROLL_SPEED)
                left = not PUSH_REGION.contains(after[:2])
                tally.moved += moved > MOVED
                tally.tipped += tipped
                tally.rolled += rolled
                tally.left += left
                if tipped or rolled or left or moved <= MOVED:
                    world.place_objects()
                    world.settle(pusher.home_q, 0.3)
            tally.attempts += attempts
            tally.executed += executed
    tally.wall = time.perf_counter() - t0
    return tally


def _pct(k: int, n: int) -> str:
    return f"{100 * k / n:.0f}" if n else "-"


COLUMNS = (
    "object",
    "rest pose",
    "height cm",
    "palm - top cm",
    "footprint cm",
    "pushes",
    "refused %",
    "moved %",
    "tipped %",
    "rolled %",
    "left %",
)


def table(root: Path, rows: list[tuple[str, str, Tally]]) -> str:
    """The markdown table of the probe's tallies; the pose load_object rests an object in by default is marked."""
    out = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for object_id, rest, t in rows:
        size = np.subtract(t.spec.bbox_max, t.spec.bbox_min) * 100
        reasons = ", ".join(f"{r} {k}" for r, k in t.refused.most_common())
        default = " (default)" if ycb.load_object(root, object_id, "object_0") == t.spec else ""
        cells = [
            object_id,
            rest + default,
            f"{size[2]:.1f}",
            f"{(t.palm - t.spec.height) * 100:+.1f}",
            f"{size[0]:.1f} x {size[1]:.1f}",
            str(t.executed),
            _pct(sum(t.refused.values()), t.attempts) + (f" ({reasons})" if reasons else ""),
            *(_pct(k, t.executed) for k in (t.moved, t.tipped, t.rolled, t.left)),
        ]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def placed(root: Path, subset: tuple[str, ...], seeds: int, tries: int, image_size: int) -> int:
    """How many of `tries` placements in each of `seeds` worlds holding exactly `subset` succeed."""
    ok = 0
    for seed in range(seeds):
        config = WorldConfig(arena="ycb", objects=len(subset), ycb_root=root, ycb_objects=subset, image_size=image_size)
        with PushWorld(config, seed) as world:
            for _ in range(tries):
                try:
                    world.place_objects()
                    ok += 1
                except ArenaError:
                    pass
    return ok


def fit(root: Path, seeds: int, tries: int, image_size: int) -> str:
    """Per scene size n: the widest footprint radius cap under which every n objects of the default
    height limit were placed in all of `seeds` x `tries` placements (the first set that was not)."""
    specs = {o: ycb.load_object(root, o, o) for o in ycb.list_objects(root)}
    low = {o: s.footprint_radius for o, s in specs.items() if s.height <= ycb.DEFAULT_MAX_HEIGHT}
    radii = ", ".join(f"{o} (r {r:.3f})" for o, r in sorted(low.items(), key=lambda x: x[1]))
    out = [
        f"objects at most {ycb.DEFAULT_MAX_HEIGHT} m tall: {radii}",
        "",
        "| objects | widest radius cap, all placed | first set not always placed |",
        "|---|---|---|",
    ]
    for n in range(1, 6):
        cap, failure = None, "-"
        for r in sorted(set(low.values())):
            members = sorted(o for o, ro in low.items() if ro <= r)
            if len(members) < n:
                continue
            fresh = [c for c in itertools.combinations(members, n) if max(low[o] for o in c) == r]
            counts = {c: placed(root, c, seeds, tries, image_size) for c in fresh}
            bad = [(k, c) for c, k in counts.items() if k < seeds * tries]
            if bad:
                k, c = min(bad)
                failure = f"{', '.join(c)}: {k}/{seeds * tries}"
                break
            cap = r
        out.append(f"| {n} | {'none' if cap is None else f'{cap:.3f}'} | {failure} |")
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path(os.environ.get(ycb.YCB_ROOT_ENV, DEFAULT_ROOT)))
    parser.add_argument("--objects", nargs="*", default=None, help="object ids (default: all under the root)")
    parser.add_argument(
        "--poses",
        type=lambda s: s.split(","),
        default=None,
        help=f"comma-separated rest poses to try, of {', '.join(ycb.REST_POSES)} and default "
        "(load_object's), e.g. --poses=-x,lowest (default: each distinct one of the object's shape)",
    )
    parser.add_argument("--pushes", type=int, default=20, help="executed pushes per pose and seed")
    parser.add_argument("--seeds", type=int, default=3, help="worlds per pose (seeds 0..SEEDS-1)")
    parser.add_argument("--robot", default="sawyer", help="the arm that pushes (a file in robots/)")
    parser.add_argument(
        "--fit",
        type=int,
        default=0,
        metavar="TRIES",
        help="instead: place every set of low objects TRIES times in each of SEEDS worlds",
    )
    parser.add_argument(
        "--image-size", type=int, default=32, help="--fit: image side (placement keeps objects in both views)"
    )
    args = parser.parse_args()
    root = ycb.resolve_root(args.root)
    if args.fit:
        print(fit(root, args.seeds, args.fit, args.image_size))
        return
    rows = []
    for object_id in args.objects or ycb.list_objects(root):
        kind = ycb.load_object(root, object_id, "object_0").mesh.collision
        for rest in args.poses or POSES[kind]:
            rest = ycb.default_rest(kind) if rest == "default" else rest
            tally = probe(root, object_id, rest, args.pushes, list(range(args.seeds)), args.robot)
            print(f"{object_id} {rest}: {tally.executed} pushes in {tally.wall:.0f} s", flush=True)
            rows.append((object_id, rest, tally))
    print()
    print(table(root, rows))


if __name__ == "__main__":
    main()
