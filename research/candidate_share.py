"""Probe: how many of a decision's candidates are offered to each object, above all to the one furthest
from its goal. Read back from finished `plan` run folders (the segmentations and the logged distances are
evaluation only; nothing here plans).

Every fourth GraphMPC step where the object furthest from its goal lies more than 4 cm from it: the share
of the logged candidates whose finger path, start to end, comes within 1 px of that object's pixels (an
object out of view has none). The least-offered object in general says little: the settled rule offers
nothing to an object at its goal.

    .venv/bin/python research/candidate_share.py logs/plan/dev14/t2h1-y4-s100 logs/plan/dev14/t2h1-y4-s101
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy import ndimage

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.data.episodes import episode_files
from kinet_manip.data.reader import open_episode
from kinet_manip.planning.free_space import _at, finger_path

EVERY = 4  # steps between the decisions read
FAR_M = 0.04  # the furthest object counts when it lies further than this from its goal
PATH_POINTS = 12
REACH_PX = 1.0


def shares(segmentation: np.ndarray, candidates: np.ndarray) -> dict[int, float]:
    """Object id -> the share of `candidates` (M, 4) px whose path comes within REACH_PX of its pixels;
    objects out of view are left out."""
    path = finger_path(candidates, PATH_POINTS)
    out = {}
    for i in np.unique(segmentation):
        if 0 < i < 255:
            distance = ndimage.distance_transform_edt(segmentation != i)
            out[int(i)] = float((_at(distance, path).min(axis=1) <= REACH_PX).mean())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="plan --out folders with GraphMPC episodes")
    args = p.parse_args()
    for run in args.runs:
        furthest = []
        for path in episode_files(run / "graphmpc"):
            log = open_episode(path)
            segmentation = log.segmentation[log.cameras[0]]
            frame = np.searchsorted(log.image_times, log.planning.step_times, side="right") - 1
            for t, step in enumerate(log.planning.steps):
                if t % EVERY or not len(step["candidates"]):
                    continue
                distances = np.asarray(step["distances_before"])
                far = int(np.argmax(distances))
                if distances[far] > FAR_M:
                    offered = shares(segmentation[frame[t]], np.asarray(step["candidates"], dtype=float))
                    furthest.append(offered.get(far + 1, 0.0))
        furthest = np.array(furthest)
        print(
            f"{run}: the furthest object (> {100 * FAR_M:.0f} cm from its goal) is offered a median share "
            f"{np.median(furthest):.3f} of the candidates, under 2% in {(furthest < 0.02).mean():.0%} of "
            f"{len(furthest)} decisions"
        )


if __name__ == "__main__":
    main()
