"""Probe: objects knocked where no push can bring them back, and how far the model foresees it. Read back
from finished plan runs (the poses and segmentations are evaluation only; nothing here plans).

For every GraphMPC step of the given `plan` run folders:

- an object whose centre leaves the push region (sim/workspace.PUSH_REGION) over the step is counted as
  pushed (the push's path, start to end in the image, meets it first) or knocked (another object met it);
- the share of the final distance held by objects whose centre ends outside the push region;
- each keypoint on an object that moved at least 1 cm: its predicted displacement (the logged prediction
  for the executed push) against its observed one (the next image's keypoint), for keypoints on the pushed
  object and on the others (knocked on by it).

    .venv/bin/python research/collateral.py logs/plan/dev/s100-ycb5 logs/plan/dev/s100-blocks5
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from plan_runs import object_at, planned_episodes

from kinet_manip.sim.workspace import PUSH_REGION

FINGER_PX = 1  # pixels either side of the push's path that the closed gripper covers (2 cm at 64 px)
MOVED = 0.01  # m: an object that moved less over a step is left out of the displacement rows


def first_met(segmentation: np.ndarray, push: np.ndarray) -> int:
    """The object index (1-based; 0 none) the push's path (u0, v0, u1, v1) meets first in `segmentation`:
    the first quarter-pixel point along it with an object within the closed gripper's reach."""
    start, end = push[:2], push[2:]
    path = start + np.linspace(0.0, 1.0, int(np.ceil(4 * np.linalg.norm(end - start))) + 2)[:, None] * (end - start)
    met = object_at(segmentation, path, reach=FINGER_PX)
    return int(met[met > 0][0]) if (met > 0).any() else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="plan run folders (config.json, summary.json)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        leaving = {"pushed": 0, "knocked": 0}
        final = outside = 0.0
        rows: dict[str, list[tuple[float, float]]] = {"pushed": [], "knocked": []}
        for ep in planned_episodes(run):
            camera = ep.config.camera
            poses, segs = np.asarray(ep.log.boundary_poses), ep.log.segmentation[camera]
            distances = np.asarray(ep.summary["distances_mm"])
            final += distances[-1].sum()
            outside += distances[-1][~PUSH_REGION.inside(poses[-1, :, :2])].sum()
            steps = {s["step"]: s for s in ep.log.planning.steps}
            for t, step in steps.items():
                if t + 1 >= len(poses):
                    continue
                push = np.asarray(ep.summary["pushes"][t], dtype=float)
                met = first_met(segs[t], push) - 1
                left = PUSH_REGION.inside(poses[t, :, :2]) & ~PUSH_REGION.inside(poses[t + 1, :, :2])
                for o in np.nonzero(left)[0]:
                    leaving["pushed" if o == met else "knocked"] += 1
                if t + 1 not in steps:  # the last step: no next keypoints to compare with
                    continue
                moved = np.linalg.norm(poses[t + 1, :, :2] - poses[t, :, :2], axis=1) >= MOVED
                now = np.asarray(step["keypoints"])
                predicted, seen = np.asarray(step["predicted_keypoints"]), np.asarray(steps[t + 1]["keypoints"])
                for k, o in enumerate(object_at(segs[t], now) - 1):
                    if o >= 0 and moved[o]:
                        rows["pushed" if o == met else "knocked"].append(
                            (np.linalg.norm(predicted[k] - now[k]), np.linalg.norm(seen[k] - now[k]))
                        )
        print(f"{run}: objects that left the push region: {leaving['pushed']} pushed, {leaving['knocked']} knocked")
        print(f"  final distance {final:.0f} mm summed, {outside / max(final, 1e-9):.0%} of it on objects outside")
        for kind, r in rows.items():
            if r:
                a = np.asarray(r)
                print(
                    f"  keypoints on {kind} objects ({len(a)}): predicted {a[:, 0].mean():.2f} px, seen "
                    f"{a[:, 1].mean():.2f} px, predicted / seen {a[:, 0].sum() / a[:, 1].sum():.2f}"
                )


if __name__ == "__main__":
    main()
