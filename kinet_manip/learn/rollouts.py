"""How predictions hold when fed back: keypoint error after h predicted pushes, against nothing-moves.

    errors = rollout_errors(model, PushTransitions(test_folder), horizons=(1, 2, 3, 5))
    errors[3]  # {"predicted_px": ..., "nothing_moves_px": ..., "starts": ...}

From every start t of every episode with t + h <= T, the graph of I_t is rolled through the episode's
pushes u_t .. u_t+h-1 as the planner rolls a sequence (scoring.GraphScorer.score_sequences: each
predicted node re-encoded from its predicted position and the start frame's features) and compared
with the keypoints detected in I_t+h; nothing-moves takes the keypoints of I_t for those of I_t+h.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from kinet_manip.data.dataset import PushTransitions
from kinet_manip.model.kinet import KINet


@torch.no_grad()
def rollout_errors(
    model: KINet, dataset: PushTransitions, horizons: Sequence[int] = (1, 2, 3, 5)
) -> dict[int, dict[str, float]]:
    """Mean keypoint error in pixels after each horizon h, fed back, and nothing-moves' on the same starts."""
    if not horizons or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in horizons):
        raise ValueError(f"horizons must be positive integers, got {list(horizons)!r}")
    model.eval()
    device = next(model.parameters()).device
    sums = {h: [0.0, 0.0, 0] for h in horizons}
    for e in range(len(dataset.episodes)):
        frames, pushes = dataset.episode_frames(e)
        kp = model.detect(frames.to(device))
        pixels = model.to_pixels(kp.xy)  # (T + 1, K, 2)
        graph = model.graph(kp)
        steps = len(pushes)
        xy, visual = graph.xy[:steps], graph.visual[:steps]  # one rollout from every start t < T
        for h in range(1, min(max(horizons), steps) + 1):
            starts = steps - h + 1  # the rollouts from t <= T - h take their h-th push u_t+h-1
            xy, visual = xy[:starts], visual[:starts]
            xy = model.predict(model.node_encoder(xy, visual), pushes[h - 1 : h - 1 + starts].to(device)).xy_next
            if h in sums:
                target = pixels[h : h + starts]
                sums[h][0] += float((model.to_pixels(xy) - target).norm(dim=-1).mean(dim=-1).sum())
                sums[h][1] += float((pixels[:starts] - target).norm(dim=-1).mean(dim=-1).sum())
                sums[h][2] += starts
    return {
        h: {
            "predicted_px": s[0] / s[2] if s[2] else float("nan"),
            "nothing_moves_px": s[1] / s[2] if s[2] else float("nan"),
            "starts": s[2],
        }
        for h, s in sums.items()
    }
