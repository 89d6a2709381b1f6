"""A model scored on transitions with ground truth: every loss, and the metrics of learn/metrics.py.

`validate_model` serves every model: KINet through its keypoints (`validate_keypoints`), the baselines through
the object positions they predict (`validate_objects`), both into the same MetricAccumulator.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from kinet_manip.data.coords import normalised_to_pixels
from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.learn.metrics import MetricAccumulator, positions_from_pixels
from kinet_manip.model.baselines import BaselineModel
from kinet_manip.model.config import ModelConfig
from kinet_manip.model.kinet import LOSS_NAMES, KINet
from kinet_manip.model.losses import reconstruction


def _batches(dataset: PushTransitions, batch_size: int, max_samples: int | None):
    if not dataset.with_states:
        raise ValueError("evaluation needs a PushTransitions built with with_states=True")
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    for start in range(0, n, batch_size):
        yield [dataset[i] for i in range(start, min(n, start + batch_size))]


@torch.no_grad()
def validate_keypoints(
    model: KINet, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None
) -> dict:
    """Mean losses and keypoint forward error (px), plus MetricAccumulator's report, over the first
    `max_samples` transitions of a with_states dataset (all of them by default), in eval mode.

    Also how well the model draws I_t+1 from I_t and f_kp(I_t+1) alone (`render_mse`, KINet.render:
    what predicted keypoints are drawn with), beside the bottleneck's own drawing (the loss `rec`) and
    copying I_t (`copy_mse`), all as L_rec measures them."""
    model.eval()
    device = next(model.parameters()).device
    sums = {k: 0.0 for k in (*LOSS_NAMES, "kp_forward_px", "render_mse", "copy_mse")}
    acc = MetricAccumulator()
    size = model.config.image_size
    n = 0
    for items in _batches(dataset, batch_size, max_samples):
        It, It1, u = (torch.stack([it[k] for it in items]).to(device) for k in ("It", "It1", "u"))
        episode, t = (torch.tensor([it[k] for it in items]) for k in ("episode", "t"))
        out = model(It, It1, u, episode, t)
        for k in LOSS_NAMES:
            sums[k] += float(out.losses[k]) * len(items)
        sums["kp_forward_px"] += float(out.kp_error_px) * len(items)
        sums["render_mse"] += float(reconstruction(It1, model.render(It, out.kpt1.xy, out.kpt))) * len(items)
        sums["copy_mse"] += float(reconstruction(It1, It)) * len(items)
        n += len(items)
        kp_t, kp_pred, kp_t1 = (
            normalised_to_pixels(x.cpu().numpy(), size, size) for x in (out.kpt.xy, out.prediction.xy_next, out.kpt1.xy)
        )
        for j, it in enumerate(items):
            acc.add(
                kp_t[j],
                kp_pred[j],
                it["seg_t"].numpy(),
                it["state_0"].numpy(),
                it["state_t"].numpy(),
                it["state_t1"].numpy(),
                dataset.camera(int(it["episode"])),
                kp_t1[j],
            )
    row = {k: v / max(1, n) for k, v in sums.items()}
    row.update(acc.report())
    return row


@torch.no_grad()
def validate_objects(
    model: BaselineModel, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None
) -> dict:
    """A baseline's mean losses and object forward error (px), plus MetricAccumulator's position report
    (on_object and coverage are nan: a baseline has no keypoints)."""
    model.eval()
    device = next(model.parameters()).device
    sums: dict[str, float] = {}
    acc = MetricAccumulator()
    size = model.config.image_size
    n = 0
    for items in _batches(dataset, batch_size, max_samples):
        batch = {k: v.to(device) for k, v in collate_transitions(items).items()}
        losses, extras = model.training_losses(batch)
        for k, v in [*((k, float(v)) for k, v in losses.items()), *extras.items()]:
            sums[k] = sums.get(k, 0.0) + v * len(items)
        n += len(items)
        uv_t, uv_pred = (
            normalised_to_pixels(x.cpu().numpy(), size, size) for x in (batch["uv_t"], model.predict_objects(batch))
        )
        for j, it in enumerate(items):
            count = len(it["state_t"])
            predicted = positions_from_pixels(
                uv_t[j, :count], uv_pred[j, :count], it["state_t"].numpy(), dataset.camera(int(it["episode"]))
            )
            acc.add_positions(predicted, it["state_t"].numpy(), it["state_t1"].numpy())
    row = {k: v / max(1, n) for k, v in sums.items()}
    row.update(acc.report())
    return row


def validate_model(
    model: nn.Module, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None
) -> dict:
    """`validate_keypoints` for KINet, `validate_objects` for a baseline."""
    if isinstance(model, BaselineModel):
        return validate_objects(model, dataset, batch_size, max_samples)
    return validate_keypoints(model, dataset, batch_size, max_samples)


def selection_score(row: dict, config: ModelConfig) -> float:
    """What best.pt maximises over validations; -inf where it is nan. KINet: minus the validation L_rec
    (images only: ground truth never chooses a KINet checkpoint). Not the total: the graph losses
    are measured on the detector's own keypoints, and keypoints that never move predict themselves
    perfectly (measured: the total rose from 0.43 to 4.9 as keypoints moved onto the blocks). A
    baseline, which trains on object ground truth: minus the object position error."""
    value = -row.get("position_error_mm", math.nan) if config.baseline else -row.get("rec", math.nan)
    return float(value) if value == value else -math.inf


def position_gain(row: dict) -> float:
    """1 - the object position error / nothing-moves' error on pushed objects (0.6: 60% lower); nan where
    either is unmeasured or nothing-moves' error is 0."""
    nothing = row.get("nothing_moves_mm", math.nan)
    return 1.0 - row.get("position_error_mm", math.nan) / nothing if nothing else math.nan
