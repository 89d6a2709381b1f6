"""Probe: does the score's predicted gain say what a push will do? Read back from finished plan runs.

For every GraphMPC step of the given `plan` run folders it re-encodes the logged image, takes the
keypoint score of the current graph (no push) and the logged score of the push the loop executed, and
sets their difference, the predicted gain, beside the true change of the mean object distance to goal
over that step (from the run's summary). It prints their correlation and, per band of predicted gain,
the mean true change and the share of steps that ended more than 0.5 mm further. Bands at or below
zero are steps where the planner expected no push to help and pushed anyway.

    .venv/bin/python research/predicted_gain.py logs/plan/dev/s100-shapes3 logs/plan/dev/s101-shapes3
    .venv/bin/python research/predicted_gain.py logs/plan/mine   # scored with the model the run planned with
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from plan_runs import planned_episodes

from kinet_manip.learn.inference import load_trained_model

BANDS = ((-np.inf, 0.0), (0.0, 0.005), (0.005, 0.01), (0.01, 0.02), (0.02, np.inf))  # normalised units


def null_pushes(size: int) -> np.ndarray:
    """(4, 4) px: pushes of zero length two pixels in from each corner of a size x size image (they move nothing)."""
    lo, hi = 2.0, size - 3.0
    return np.array([[u, v, u, v] for u, v in ((lo, lo), (hi, lo), (lo, hi), (hi, hi))])


def steps_of(run: Path, model) -> list[tuple[float, float, float, float, float]]:
    """(predicted gain, true change mm, distance before mm, observed gain, null gain) of every GraphMPC step
    of one run folder, the scores recomputed with `model` (None: the run's own checkpoint). The observed gain
    is the score's change from this image to the next one: what the score would have predicted with perfect
    dynamics; the null gain is what the model predicts for pushes that move nothing (zero length, in the
    image's corners), against the current score."""
    rows = []
    for ep in planned_episodes(run, model):
        images, scorer = ep.log.images[ep.config.camera], ep.scorer
        distance = np.asarray(ep.summary["mean_distance_mm"])
        scores, nothing = {}, {}
        for step in ep.log.planning.steps:
            t = step["step"]
            for k in (t, t + 1):
                if k not in scores:
                    graph = scorer.encode(images[k])
                    scores[k] = -scorer.goal_distance(graph)
                    nothing[k] = float(scorer.score(graph, null_pushes(scorer.size)).max())
            rows.append(
                (
                    step["scores"][step["chosen"]] - scores[t],
                    distance[t + 1] - distance[t],
                    distance[t],
                    scores[t + 1] - scores[t],
                    nothing[t] - scores[t],
                )
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="plan run folders (config.json, summary.json)")
    parser.add_argument("--checkpoint", default=None, help="score with this model (default: each run's own)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_trained_model(args.checkpoint, kinet_only=True)[0] if args.checkpoint else None
    a = np.array([row for run in args.runs for row in steps_of(run, model)])
    gain, change = a[:, 0], a[:, 1]
    print(f"{len(a)} steps; correlation of predicted gain and true decrease {np.corrcoef(gain, -change)[0, 1]:.2f}")
    print(
        f"correlation of observed gain (next image's score) and true decrease {np.corrcoef(a[:, 3], -change)[0, 1]:.2f}"
    )
    print(f"correlation of predicted and observed gain {np.corrcoef(gain, a[:, 3])[0, 1]:.2f}")
    print(
        f"a push that moves nothing: predicted {a[:, 4].mean():+.4f} over the current score on average; "
        f"the executed push predicted above it on {np.mean(gain > a[:, 4]):.2f} of the steps"
    )
    print("| predicted gain | steps | true change (mm, mean) | share > 0.5 mm further | distance before (mm, mean) |")
    print("|---|---|---|---|---|")
    for lo, hi in BANDS:
        m = (gain > lo) & (gain <= hi)
        if m.any():
            print(
                f"| ({lo}, {hi}] | {m.sum()} | {change[m].mean():+.2f} | {np.mean(change[m] > 0.5):.2f} | "
                f"{a[m, 2].mean():.0f} |"
            )


if __name__ == "__main__":
    main()
