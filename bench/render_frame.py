"""Time a 64 px colour frame and segmentation mask with Mesa's llvmpipe on its worker threads and on the
calling thread alone (LP_NUM_THREADS=0, the package's default), in fresh processes, alternating.

No floor: the reference is the threaded setting (Mesa's default), timed in the same run in the
process beside each calling-thread one; the headline is the calling thread's time as a multiple of
it, the median of adjacent pairs (what counts on a shared machine). For scale, also a mask drawn with
the scenery (floor, walls, table legs) that masks leave out.

    .venv/bin/python bench/render_frame.py [--frames 200] [--repeats 3]
    .venv/bin/python bench/render_frame.py --quick   # --frames 20 --repeats 1

The environment variable is read when the GL driver starts, so each setting gets its own process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

QUICK = {"frames": 20, "repeats": 1}  # --quick: these instead of the defaults (options given still win)
SETTINGS = {"llvmpipe on one thread per CPU (Mesa's default)": None, "calling thread only (LP_NUM_THREADS=0)": "0"}


def frames(n: int) -> dict[str, float]:
    """ms per colour frame and per segmentation mask, both cameras, 3 blocks placed on the table; and
    per mask drawn with the scenery."""
    import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.config import WorldConfig
    from kinet_manip.sim.render import SCENERY_GROUP, VISUAL_GROUP
    from kinet_manip.sim.world import PushWorld

    with PushWorld(WorldConfig(objects=3, cameras=("top", "angled"), image_size=64), seed=0) as world:
        Pusher(world).reset()
        for camera in world.cameras:  # first frames out of the timing
            world.render(camera), world.segmentation(camera, show_robot=False)
        t0 = time.perf_counter()
        for _ in range(n):
            for camera in world.cameras:
                world.render(camera)
        t1 = time.perf_counter()
        for _ in range(n):
            for camera in world.cameras:
                world.segmentation(camera, show_robot=False)
        t2 = time.perf_counter()
        world.model.geom_group[world.scenery_geoms] = VISUAL_GROUP
        for _ in range(n):
            for camera in world.cameras:
                world.segmentation(camera, show_robot=False)
        t3 = time.perf_counter()
        world.model.geom_group[world.scenery_geoms] = SCENERY_GROUP
    per = 1e3 / (n * len(world.cameras))
    return {"rgb_ms": (t1 - t0) * per, "seg_ms": (t2 - t1) * per, "seg_scenery_ms": (t3 - t2) * per}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=200, help="frames per camera and kind in each process (default 200)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="a check in seconds: --frames 20 --repeats 1")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.quick:
        args = p.parse_args(namespace=argparse.Namespace(**QUICK))
    if args.child:
        print(json.dumps(frames(args.frames)))
        return
    runs: dict[str, list[dict]] = {name: [] for name in SETTINGS}
    for r in range(args.repeats):
        for name in list(SETTINGS) if r % 2 == 0 else list(SETTINGS)[::-1]:
            # Unset, Mesa starts one thread per CPU; the package would set 0, so each is set explicitly.
            env = dict(os.environ, LP_NUM_THREADS=SETTINGS[name] or str(os.cpu_count()))
            out = subprocess.run(
                [sys.executable, __file__, "--child", "--frames", str(args.frames)],
                env=env,
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            runs[name].append(json.loads(out.strip().splitlines()[-1]))
    threaded, alone = (runs[name] for name in SETTINGS)
    print(f"64x64, both cameras, {args.frames} frames each, {args.repeats} processes per setting (medians)\n")
    print("| | colour frame | segmentation mask | mask drawing the scenery too |\n|---|---|---|---|")
    for name, rs in runs.items():
        print(
            f"| {name} | "
            + " | ".join(f"{np.median([r[k] for r in rs]):.2f} ms" for k in ("rgb_ms", "seg_ms", "seg_scenery_ms"))
            + " |"
        )
    for key, label in (("rgb_ms", "colour"), ("seg_ms", "segmentation")):
        ratio = np.median([a[key] / t[key] for a, t in zip(alone, threaded)])
        print(
            f"\n{label}: the calling thread alone takes {ratio:.2f}x the threaded time (median of adjacent pairs)",
            end="",
        )
    print()


if __name__ == "__main__":
    main()
