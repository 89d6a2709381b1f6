"""Probe: a graph told what the image may not show, to ask whether knocks can be learnt from random pushes.

Each keypoint's node also reads the true pose of the object it sits on (its position on the table and its
xyzw quaternion) and whether it sits on one; each edge also says whether its two keypoints sit on the same
object and the true offset between their objects' centres. If a graph told that much still does not
foresee unseen knocks, the limit is not in what the image shows. Poses and segmentations feed this probe
only (research/fit_dynamics.py --privileged), never a planner or the package. The node encoder's and f_e's
first layers are widened with zero columns, so the model predicts what it did until they are trained.
"""

from __future__ import annotations

import numpy as np
import torch
from between_edges import widen
from plan_runs import object_at
from torch import nn

from kinet_manip.model.graph import Graph, edge_features
from kinet_manip.model.keypoints import Keypoints

NODE_EXTRA = 7  # x, y (scaled), quaternion, on an object
EDGE_EXTRA = 3  # same object, dx, dy between the objects' centres (scaled)
SCALE = 5.0  # m to about [-1, 1] over the table


def privileged_inputs(
    px: np.ndarray, seg: np.ndarray, state: np.ndarray, real: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """Keypoints (B, K, 2) in pixels, segmentations (B, H, W), object poses (B, N, 7) and which objects are
    real (B, N) to node extras (B, K, NODE_EXTRA) and edge extras (B, K, K, EDGE_EXTRA)."""
    b, k, _ = px.shape
    node = np.zeros((b, k, NODE_EXTRA), np.float32)
    edge = np.zeros((b, k, k, EDGE_EXTRA), np.float32)
    for i in range(b):
        o = object_at(seg[i], px[i]) - 1
        on = (o >= 0) & (o < state.shape[1])
        on[on] = real[i, o[on]]
        pose = state[i, np.clip(o, 0, state.shape[1] - 1)]
        node[i, on, :2] = pose[on, :2] * SCALE
        node[i, on, 2:6] = pose[on, 3:7]
        node[i, on, 6] = 1.0
        both = on[:, None] & on[None, :]
        edge[i, ..., 0] = both & (o[:, None] == o[None, :])
        edge[i, ..., 1:] = (node[i, None, :, :2] - node[i, :, None, :2]) * both[..., None]
    return torch.from_numpy(node), torch.from_numpy(edge)


def batch_inputs(model: nn.Module, kp: Keypoints, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """privileged_inputs of a collated batch (with_states) at its frame t."""
    return privileged_inputs(
        model.to_pixels(kp.xy).numpy(),
        batch["seg_t"].numpy(),
        batch["state_t"].numpy(),
        batch["object_mask"].numpy(),
    )


class PrivilegedGraph:
    """Widens `model`'s node encoder and f_e for the extras, and builds graphs that carry them."""

    def __init__(self, model: nn.Module) -> None:
        model.node_encoder.net[0] = widen(model.node_encoder.net[0], NODE_EXTRA)
        model.dynamics.f_e[0] = widen(model.dynamics.f_e[0], EDGE_EXTRA)
        self.model = model

    def graph(self, xy: torch.Tensor, visual: torch.Tensor, node: torch.Tensor, edge: torch.Tensor) -> Graph:
        nodes = self.model.node_encoder.net(torch.cat([visual, xy, node], dim=-1))
        return Graph(xy, visual, nodes, torch.cat([edge_features(xy), edge], dim=-1))

    def encode(self, batch: dict) -> Graph:
        """The graph of a collated batch's frame t, with the extras."""
        kp = self.model.detect(batch["It"])
        return self.graph(kp.xy, kp.pooled(), *batch_inputs(self.model, kp, batch))
