"""Probe: edge attributes read from the image between two keypoints (for research/fit_dynamics.py --between).

A keypoint graph's edge e_kj says only where j sits relative to k. Whether a push that moves k's object
drives it into j's turns on what lies between them: table, or the two objects touching. `BetweenEdges`
samples the frozen detector's feature map at points along the segment x_k -> x_j, averages them and
projects them to `extra` more edge attributes; f_e's first layer is widened with zero columns, so the
model predicts exactly what it did until the new columns are trained. Research only: a checkpoint
trained with it is not saved (the package's models do not read these edges).
"""

from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import nn

from kinet_manip.model.graph import Graph
from kinet_manip.model.keypoints import Keypoints

POINTS = (0.25, 0.5, 0.75)  # where along x_k -> x_j the features are read


def between_features(kp: Keypoints, image_size: int) -> torch.Tensor:
    """Detected keypoints (B, K) and their feature maps (B, C, h, w) to (B, K, K, C): the mean feature at
    POINTS along each segment x_k -> x_j (bilinear, on the map's cell centres)."""
    features, xy = kp.features.float(), kp.xy
    b, k, _ = xy.shape
    ends = xy[:, :, None, :], xy[:, None, :, :]
    points = torch.stack([(1 - t) * ends[0] + t * ends[1] for t in POINTS], dim=3)  # (B, K, K, P, 2)
    # normalised image coordinates (pixel centres at -1 and +1) to grid_sample's (map edges at -1 and +1)
    grid = ((points + 1) * (image_size - 1) / 2 + 0.5) * 2 / image_size - 1
    sampled = F.grid_sample(features, grid.reshape(b, k * k, len(POINTS), 2), align_corners=False)
    return sampled.mean(dim=-1).permute(0, 2, 1).reshape(b, k, k, -1)


def widen(layer: nn.Linear, extra: int) -> nn.Linear:
    """`layer` with `extra` more inputs whose weights are zero: the same function until they are trained."""
    wide = nn.Linear(layer.in_features + extra, layer.out_features)
    with torch.no_grad():
        wide.weight.zero_()
        wide.weight[:, : layer.in_features] = layer.weight
        wide.bias.copy_(layer.bias)
    return wide


class BetweenEdges:
    """Widens `model`'s f_e for the projection of between-keypoint features, and builds graphs that carry them."""

    def __init__(self, model: nn.Module, extra: int = 8) -> None:
        self.project = nn.Linear(model.config.feature_channels, extra)
        model.dynamics.f_e[0] = widen(model.dynamics.f_e[0], extra)
        self.model = model

    def graph(self, graph: Graph, between: torch.Tensor) -> Graph:
        """`graph` with the projected features (B, K, K, C) appended to its edges."""
        return replace(graph, edges=torch.cat([graph.edges, self.project(between)], dim=-1))

    def encode(self, batch: dict) -> Graph:
        """The graph of a collated batch's frame t, with the between-keypoint edges."""
        kp = self.model.detect(batch["It"])
        return self.graph(self.model.graph(kp), between_features(kp, self.model.config.image_size))
