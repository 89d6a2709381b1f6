"""A closed-loop planning episode's decisions in Rerun, on the episode's own entities and timelines.

    planning/goal                          the goal image the planner was shown (static)
    planning/goal/keypoints                the model's keypoints of the goal image
    world/camera/<cam>/image/plan/keypoints   the model's keypoints of the current image, at each decision
    world/camera/<cam>/image/plan/goal_keypoints  the goal's keypoints drawn on the current image (hollow targets)
    world/camera/<cam>/image/plan/candidates  every candidate push, brighter for a higher score
    world/camera/<cam>/image/plan/chosen      the executed push (thick)
    world/camera/<cam>/image/plan/predicted   where the model expected the keypoints after it
    planning/distance_mm                   mean true distance of the objects to their goals (evaluation only)

A decision made at boundary k is logged at push k: the push timeline shows the image, the plan and
the push that leads to image k + 1.
"""

from __future__ import annotations

import numpy as np

from kinet_manip.data.schema import UNSCORED
from kinet_manip.viz.rerun_common import RERUN_PIXEL_OFFSET, keypoint_colours, rerun_module, set_time

CHOSEN_RGBA = (255, 255, 255, 255)


def _arrows(pushes: np.ndarray):
    pushes = np.asarray(pushes, dtype=float).reshape(-1, 4)
    return pushes[:, :2] + RERUN_PIXEL_OFFSET, pushes[:, 2:] - pushes[:, :2]


def log_plan(ep, rec, root: str) -> None:
    """Log `ep.planning` (data.reader.PlanningLog) under `root`; nothing for an episode without it."""
    log = ep.planning
    if log is None:
        return
    rr = rerun_module()
    camera = ep.metadata.get("push_camera", ep.cameras[0])
    image = f"{root}/world/camera/{camera}/image/plan"
    rec.log(f"{root}/planning/goal", rr.Image(log.goal_image), static=True)
    boundary = 0
    for record, t_ns in zip(log.steps, log.step_times):
        set_time(rec, int(t_ns), boundary)
        kp = np.asarray(record["keypoints"], dtype=float)
        colours = keypoint_colours(len(kp))
        goal = np.asarray(record["goal_keypoints"], dtype=float) + RERUN_PIXEL_OFFSET
        if boundary == 0:
            rec.log(f"{root}/planning/goal/keypoints", rr.Points2D(goal, colors=colours, radii=1.2), static=True)
        rec.log(
            f"{image}/keypoints",
            rr.Points2D(kp + RERUN_PIXEL_OFFSET, colors=colours, radii=1.2, labels=[f"k{i}" for i in range(len(kp))]),
        )
        rec.log(
            f"{image}/goal_keypoints",
            rr.Points2D(goal, colors=colours // 2, radii=0.5, labels=[f"goal k{i}" for i in range(len(kp))]),
        )
        scores = np.asarray(record["scores"], dtype=float)
        finite = scores != UNSCORED
        span = np.ptp(scores[finite]) if finite.any() else 0.0
        level = (scores - scores[finite].min()) / span if span > 0 else np.ones_like(scores)
        level = np.where(finite, level, 0.0)
        origins, vectors = _arrows(record["candidates"])
        rec.log(
            f"{image}/candidates",
            rr.Arrows2D(
                origins=origins, vectors=vectors, radii=0.15, colors=[(255, 200, 0, int(30 + 150 * v)) for v in level]
            ),
        )
        if record["chosen"] is not None:
            o, v = _arrows(record["candidates"][record["chosen"]])
            rec.log(
                f"{image}/chosen",
                rr.Arrows2D(
                    origins=o,
                    vectors=v,
                    radii=0.5,
                    colors=[CHOSEN_RGBA],
                    labels=[f"step {record['step']}: score {scores[record['chosen']]:.3f}"],
                ),
            )
            rec.log(
                f"{image}/predicted",
                rr.Points2D(
                    np.asarray(record["predicted_keypoints"]) + RERUN_PIXEL_OFFSET, colors=colours // 2 + 127, radii=0.7
                ),
            )
        else:
            rec.log(f"{image}/chosen", rr.Arrows2D(origins=np.zeros((0, 2)), vectors=np.zeros((0, 2))))
        rec.log(f"{root}/planning/distance_mm", rr.Scalars(1e3 * float(np.mean(record["distances_before"]))))
        boundary += record["chosen"] is not None


def plan_views(root: str) -> list:
    """Blueprint views of the goal image and the distance curve, to sit beside the camera views."""
    rrb = rerun_module().blueprint
    return [
        rrb.Spatial2DView(origin=f"{root}/planning/goal", name="goal"),
        rrb.TimeSeriesView(origin=f"{root}/planning/distance_mm", name="distance to goal (mm)"),
    ]
