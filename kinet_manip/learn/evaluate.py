"""A model scored on transitions with ground truth: every loss, and the DESIGN.md section 7 metrics.

`evaluate_model` serves every model: KINet through its keypoints (`evaluate`), the baselines through
the object positions they predict (`evaluate_objects`), both into the same MetricAccumulator.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from kinet_manip.config import SELECTIONS, ModelConfig
from kinet_manip.data.coords import normalised_to_pixels
from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.learn.metrics import MetricAccumulator, positions_from_pixels
from kinet_manip.model.baselines import BaselineModel
from kinet_manip.model.kinet import LOSS_NAMES, KINet


def _batches(dataset: PushTransitions, batch_size: int, max_samples: int | None):
    if not dataset.with_states:
        raise ValueError("evaluation needs a PushTransitions built with with_states=True")
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    for start in range(0, n, batch_size):
        yield [dataset[i] for i in range(start, min(n, start + batch_size))]


@torch.no_grad()
def evaluate(model: KINet, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None) -> dict:
    """Mean losses and keypoint forward error (px), plus MetricAccumulator's report, over the first
    `max_samples` transitions of a with_states dataset (all of them by default), in eval mode."""
    model.eval()
    device = next(model.parameters()).device
    sums = {k: 0.0 for k in (*LOSS_NAMES, "kp_forward_px")}
    acc = MetricAccumulator()
    size = model.config.image_size
    n = 0
    for items in _batches(dataset, batch_size, max_samples):
        out = model(*(torch.stack([it[k] for it in items]).to(device) for k in ("I0", "It", "It1", "u")))
        for k in LOSS_NAMES:
            sums[k] += float(out.losses[k]) * len(items)
        sums["kp_forward_px"] += float(out.kp_error_px) * len(items)
        n += len(items)
        kp_t, kp_pred, kp_t1 = (normalised_to_pixels(x.cpu().numpy(), size, size)
                                for x in (out.kpt.xy, out.prediction.xy_next, out.kpt1.xy))
        for j, it in enumerate(items):
            acc.add(kp_t[j], kp_pred[j], it["seg_t"].numpy(), it["state_0"].numpy(), it["state_t"].numpy(),
                    it["state_t1"].numpy(), dataset.camera(int(it["episode"])), kp_t1[j])
    row = {k: v / max(1, n) for k, v in sums.items()}
    row.update(acc.report())
    return row


@torch.no_grad()
def evaluate_objects(model: BaselineModel, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None) -> dict:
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
        uv_t, uv_pred = (normalised_to_pixels(x.cpu().numpy(), size, size) for x in (batch["uv_t"], model.predict_objects(batch)))
        for j, it in enumerate(items):
            count = len(it["state_t"])
            predicted = positions_from_pixels(uv_t[j, :count], uv_pred[j, :count], it["state_t"].numpy(), dataset.camera(int(it["episode"])))
            acc.add_positions(predicted, it["state_t"].numpy(), it["state_t1"].numpy())
    row = {k: v / max(1, n) for k, v in sums.items()}
    row.update(acc.report())
    return row


def evaluate_model(model: nn.Module, dataset: PushTransitions, batch_size: int = 32, max_samples: int | None = None) -> dict:
    """`evaluate` for KINet, `evaluate_objects` for a baseline."""
    if isinstance(model, BaselineModel):
        return evaluate_objects(model, dataset, batch_size, max_samples)
    return evaluate(model, dataset, batch_size, max_samples)


TARGETS = {"on_object": 0.7, "coverage": 0.6, "position_gain": 0.5}
"""Issue 4's targets on validation: keypoints on objects, moved objects carrying one, and how far the
object position error falls below nothing-moves' (position_gain = 1 - KINet's error / nothing-moves')."""


def position_gain(row: dict) -> float:
    """1 - the object position error / nothing-moves' error on pushed objects (0.6: 60% lower); nan where
    either is unmeasured or nothing-moves' error is 0."""
    nothing = row.get("nothing_moves_mm", math.nan)
    return 1.0 - row.get("position_error_mm", math.nan) / nothing if nothing else math.nan


def target_margin(row: dict) -> float:
    """The smallest of each TARGETS metric over its target (1.0: the weakest one just meets it), over the
    metrics the row measures; nan where it measures none."""
    values = {"on_object": row.get("on_object", math.nan), "coverage": row.get("coverage", math.nan),
              "position_gain": position_gain(row)}
    ratios = [values[k] / t for k, t in TARGETS.items() if values[k] == values[k]]
    return min(ratios) if ratios else math.nan


def selection_score(row: dict, config: ModelConfig, select: str = "coverage") -> float:
    """What best.pt maximises over validations; -inf where it is nan. A baseline: minus the object
    position error. KINet: coverage (select "coverage", DESIGN.md section 7: the detector is what
    stalls), or `target_margin` (select "targets"), which keeps a checkpoint only when its weakest
    target improves, so no single metric is bought with another."""
    if select not in SELECTIONS:
        raise ValueError(f"select must be one of {', '.join(SELECTIONS)}, got {select!r}")
    if config.baseline:
        value = -row.get("position_error_mm", math.nan)
    else:
        value = row.get("coverage", math.nan) if select == "coverage" else target_margin(row)
    return float(value) if value == value else -math.inf
