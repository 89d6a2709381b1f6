"""One arm's push primitive in numbers: a 10 cm push through a lone block's centre at three headings.

Accuracy, not speed, so no floor: for each heading it reports the grip site's distance from the
commanded line (median and max, mm), how far the block moved and at what angle to the push, and MuJoCo
warnings; and the robot's pixels in both views at home. It is read against the fixed limits the tests
hold every arm to: median <= 10 mm, max <= 20 mm, >= 6 cm within 30 degrees, 0 robot pixels at home.

    .venv/bin/python bench/arm_pushes.py [--robot sawyer|panda|ur5e]
    .venv/bin/python bench/arm_pushes.py --quick   # the first heading (0 degrees) only
"""

from __future__ import annotations

import argparse

import numpy as np

import kinet_manip  # noqa: F401  (MUJOCO_GL=egl before mujoco loads)
from kinet_manip.control.pusher import Push, Pusher
from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.render import ROBOT_LABEL
from kinet_manip.sim.workspace import PUSH_REGION
from kinet_manip.sim.world import PushWorld

HEADINGS = (0.0, 135.0, -90.0)  # degrees; --quick pushes at the first only


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="sawyer", help="an arm in robots/ or a robot .toml (default sawyer)")
    p.add_argument("--quick", action="store_true", help="a check in seconds: the first heading (0 degrees) only")
    args = p.parse_args()
    with PushWorld(WorldConfig(objects=1, robot=args.robot), seed=11) as world:
        pusher = Pusher(world)
        pusher.reset()
        pixels = {
            cam: int(np.count_nonzero(world.segmentation(cam, show_robot=True) == ROBOT_LABEL)) for cam in world.cameras
        }
        print(f"{args.robot}: robot pixels at home {pixels}")
        print(
            "| heading (deg) | line error median / max (mm) | block moved (cm) | angle to the push (deg) | warnings |"
        )
        print("|---|---|---|---|---|")
        spec = world.objects[0]
        for heading_deg in HEADINGS[:1] if args.quick else HEADINGS:
            pusher.reset()
            world.set_object_poses(np.r_[PUSH_REGION.centre, TABLE_TOP_Z + spec.bottom_offset, 1, 0, 0, 0][None])
            world.settle(pusher.home_q, 0.2)
            pose = world.object_poses()[0]
            d = np.array([np.cos(np.deg2rad(heading_deg)), np.sin(np.deg2rad(heading_deg))])
            start = pose[:2] - d * (float(np.abs(np.array(spec.bbox_max[:2]) * d).sum()) + 0.025)
            result = pusher.push(Push(start=start, end=start + d * 0.10), trace=True)
            moved = result.objects_after[0, :2] - result.objects_before[0, :2]
            angle = np.degrees(np.arccos(moved @ d / np.linalg.norm(moved)))
            track = result.tracking_mm()
            print(
                f"| {heading_deg:.0f} | {track['median']:.2f} / {track['max']:.2f} | "
                f"{np.linalg.norm(moved) * 100:.1f} | {angle:.1f} | "
                f"{world.warnings() or 'none'} |"
            )


if __name__ == "__main__":
    main()
