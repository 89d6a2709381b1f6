"""A model scored on transitions with ground truth: every loss, and the DESIGN.md section 7 metrics."""

from __future__ import annotations

import torch

from kinet_manip.data.coords import normalised_to_pixels
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.learn.metrics import MetricAccumulator
from kinet_manip.model.kinet import LOSS_NAMES, KINet


@torch.no_grad()
def evaluate(model: KINet, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None) -> dict:
    """Mean losses and keypoint forward error (px), plus MetricAccumulator's report, over the first
    `max_samples` transitions of a with_states dataset (all of them by default), in eval mode."""
    if not dataset.with_states:
        raise ValueError("evaluate needs a PushTransitions built with with_states=True")
    model.eval()
    device = next(model.parameters()).device
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    sums = {k: 0.0 for k in (*LOSS_NAMES, "kp_forward_px")}
    acc = MetricAccumulator()
    size = model.config.image_size
    for start in range(0, n, batch_size):
        items = [dataset[i] for i in range(start, min(n, start + batch_size))]
        out = model(*(torch.stack([it[k] for it in items]).to(device) for k in ("I0", "It", "It1", "u")))
        for k in LOSS_NAMES:
            sums[k] += float(out.losses[k]) * len(items)
        sums["kp_forward_px"] += float(out.kp_error_px) * len(items)
        kp_t, kp_pred, kp_t1 = (normalised_to_pixels(x.cpu().numpy(), size, size)
                                for x in (out.kpt.xy, out.prediction.xy_next, out.kpt1.xy))
        for j, it in enumerate(items):
            acc.add(kp_t[j], kp_pred[j], it["seg_t"].numpy(), it["state_0"].numpy(), it["state_t"].numpy(),
                    it["state_t1"].numpy(), dataset.camera(int(it["episode"])), kp_t1[j])
    row = {k: v / max(1, n) for k, v in sums.items()}
    row.update(acc.report())
    return row
