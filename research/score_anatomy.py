"""Probe: where the keypoint score parts from the task's distance, read back from finished plan runs.

For every GraphMPC step of the given `plan` run folders it sets the keypoint score's change over that
step (the next image's score against this one's: what the score says with perfect dynamics) beside
the true change of the mean object distance to goal, and splits the disagreement into its parts with
the segmentations (evaluation only; nothing here plans):

- re-paired: the score as the planner computes it, pairs drawn anew on the next image;
- same pairs: the next image scored with this image's pairs (keypoint index k stays k);
- same-object pairs only: the pairs whose keypoint and goal keypoint lie on the same object;
- per object: each object's paired keypoints averaged first, then objects averaged (every object
  counts once, however many keypoints it holds);
- per region pair: the same with groups the image gives, the pairs whose keypoint lies on one region of
  occupied pixels and whose goal keypoint on one region of the goal image;
- translation targets: each keypoint measured against where it would be if its object moved to its
  goal without turning (its object's centroid shift, from the segmentations), not against a goal
  keypoint: what the score would read if keypoints did not move about on the objects.

Each correlation is printed twice: against the task's distance and, in parentheses, against a pose
distance that counts the objects' turn too (`pose_distance`). `--colour-weight 0` pairs as the planner
did before the colour term.

It also prints the share of pairs that join two different objects, and how the paired keypoints fall
over the objects (objects with none; the most on one).

    .venv/bin/python research/score_anatomy.py logs/plan/dev/s100-shapes3 logs/plan/dev/s101-shapes3
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from plan_runs import object_at, planned_episodes

from kinet_manip.data.coords import pixels_to_normalised
from kinet_manip.planning import scoring
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.scoring import pairs


def regions(free_space: FreeSpace, image: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(K,) the connected region of occupied pixels nearest each keypoint (what the planner could group by)."""
    from scipy import ndimage

    occupied = free_space.occupied(image)
    labels, _ = ndimage.label(occupied, structure=np.ones((3, 3)))
    _, (vi, ui) = ndimage.distance_transform_edt(~occupied, return_indices=True)
    h, w = occupied.shape
    u = np.clip(np.rint(px[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(px[:, 1]).astype(int), 0, h - 1)
    return labels[vi[v, u], ui[v, u]]


def centroids(segmentation: np.ndarray) -> dict[int, np.ndarray]:
    """Each object's pixel centroid (normalised units) in a segmentation (evaluation only)."""
    h, w = segmentation.shape
    out = {}
    for o in np.unique(segmentation[(segmentation > 0) & (segmentation < 255)]):
        v, u = np.nonzero(segmentation == o)
        out[int(o)] = pixels_to_normalised(np.array([[u.mean(), v.mean()]]), w, h)[0]
    return out


def grouped_mean(errors: np.ndarray, groups: np.ndarray) -> float:
    """The mean over groups (labels > 0; all errors when none is) of each group's mean error."""
    labels = np.unique(groups[groups > 0])
    return float(np.mean([errors[groups == g].mean() for g in labels])) if len(labels) else float(errors.mean())


SQUARE = np.array([[x, y, 0.0] for x in (-0.03, 0.03) for y in (-0.03, 0.03)])  # m, in the object's frame


def pose_distance(poses: np.ndarray, goal: np.ndarray) -> float:
    """mm: the mean xy distance of the corners of a 6 cm square fixed to each object, now against at its goal:
    the task's distance with the objects' turn counted too."""
    from scipy.spatial.transform import Rotation

    def corners(p):
        return np.stack([Rotation.from_quat(q).apply(SQUARE) for q in p[:, 3:]]) + p[:, None, :3]

    return float(np.linalg.norm((corners(poses) - corners(goal))[..., :2], axis=-1).mean() * 1000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="plan run folders (config.json, summary.json)")
    parser.add_argument("--colour-weight", type=float, default=scoring.COLOUR_WEIGHT, help="the pairing's colour term")
    args = parser.parse_args()
    scoring.COLOUR_WEIGHT = args.colour_weight
    torch.set_num_threads(1)
    rows, cross, empty, most, turned = [], [], [], [], []
    for run in args.runs:
        for ep in planned_episodes(run):
            log, scorer, free_space, camera = ep.log, ep.scorer, ep.free_space, ep.config.camera
            ep.world.set_object_poses(log.planning.goal_poses)
            goal_seg = ep.world.segmentation(camera, show_robot=False)
            images, segs = log.images[camera], log.segmentation[camera]
            goal_xy = scorer.goal.xy[0].numpy()
            goal_obj = object_at(goal_seg, scorer.keypoints_px(scorer.goal))
            goal_region = regions(free_space, log.planning.goal_image, scorer.keypoints_px(scorer.goal))
            distance = np.asarray(ep.summary["mean_distance_mm"])
            goal_poses, goal_centroids = log.planning.goal_poses, centroids(goal_seg)
            posed = [pose_distance(p, goal_poses) for p in log.boundary_poses]
            graphs: dict[int, tuple] = {}
            for step in log.planning.steps:
                t = step["step"]
                for k in (t, t + 1):
                    if k not in graphs:
                        g = scorer.encode(images[k])
                        graphs[k] = (g, scorer.present(g), scorer.colours(g))
                (g0, p0, k0), (g1, p1, k1) = graphs[t], graphs[t + 1]
                r0, c0 = pairs(g0, scorer.goal, p0, scorer.goal_present, (k0, scorer.goal_colours))
                r1, c1 = pairs(g1, scorer.goal, p1, scorer.goal_present, (k1, scorer.goal_colours))
                x0, x1 = g0.xy[0].numpy(), g1.xy[0].numpy()
                px0 = scorer.keypoints_px(g0)
                obj0 = object_at(segs[t], px0)[r0]
                same = (obj0 == goal_obj[c0]) & (obj0 > 0)
                cross.append(float(np.mean((obj0 != goal_obj[c0]) & (obj0 > 0) & (goal_obj[c0] > 0))))
                counts = np.bincount(obj0, minlength=len(goal_poses) + 1)[1:]
                empty.append(float(np.mean(counts == 0)))
                most.append(int(counts.max()))
                region = regions(free_space, images[t], px0)[r0] * 1000 + goal_region[c0]
                e0 = np.linalg.norm(x0[r0] - goal_xy[c0], axis=1)
                e1 = np.linalg.norm(x1[r0] - goal_xy[c0], axis=1)
                repaired = np.linalg.norm(x1[r1] - goal_xy[c1], axis=1).mean()
                turned.append(posed[t + 1] - posed[t])
                here, there = centroids(segs[t]), goal_centroids
                known = np.array([o in here and o in there for o in obj0])
                shift = np.array([there[o] - here[o] if k else (0.0, 0.0) for o, k in zip(obj0, known)]).reshape(-1, 2)
                target = x0[r0] + shift  # where each keypoint goes if its object moves to its goal without turning
                t0 = np.linalg.norm(x0[r0] - target, axis=1)[known]
                t1 = np.linalg.norm(x1[r0] - target, axis=1)[known]
                rows.append(
                    (
                        distance[t + 1] - distance[t],
                        repaired - e0.mean(),
                        e1.mean() - e0.mean(),
                        (e1[same].mean() - e0[same].mean()) if same.any() else 0.0,
                        grouped_mean(e1, obj0) - grouped_mean(e0, obj0),
                        grouped_mean(e1, region) - grouped_mean(e0, region),
                        (t1.mean() - t0.mean()) if known.any() else 0.0,
                    )
                )
    a = np.array(rows)
    print(f"{len(a)} steps; correlation with the true change of the mean object distance (and of the pose distance):")
    names = (
        "re-paired",
        "same pairs",
        "same-object pairs only",
        "per object",
        "per region pair",
        "translation targets",
    )
    for i, name in enumerate(names, start=1):
        print(f"  {name}: {np.corrcoef(a[:, i], a[:, 0])[0, 1]:.2f} ({np.corrcoef(a[:, i], turned)[0, 1]:.2f})")
    print(f"pairs joining two objects: {np.mean(cross):.3f}; objects without a paired keypoint: {np.mean(empty):.3f}; ")
    print(f"most paired keypoints on one object: mean {np.mean(most):.1f}")


if __name__ == "__main__":
    main()
