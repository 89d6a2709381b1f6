"""The keypoint graph G_t: nodes from keypoint appearance and position, edges from relative position.

    node n_k = f_node([pooled visual feature of keypoint k, x_k])   (B, K, D)
    edge e_ij = [x_i - x_j, ||x_i - x_j||^2]                        (B, K, K, 3), fully connected
The graph never sees raw pixels and gets detached keypoints, so no graph loss reaches f_kp or f_rec.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from kinet_manip.errors import ConfigError


def mlp(sizes: list[int], last_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(nn.LeakyReLU(0.1))
    return nn.Sequential(*layers)


def _pair_preactivation(first: nn.Linear, nodes: torch.Tensor, edges: torch.Tensor | None) -> torch.Tensor:
    """first([n_i, n_j, e_ij]) (B, K, K, H) as W_i n_i + W_j n_j + W_e e_ij: the node parts run on K rows,
    not K^2, and the pair tensor is never built."""
    w, d = first.weight, nodes.shape[-1]
    pre = F.linear(nodes, w[:, :d], first.bias)[:, :, None] + F.linear(nodes, w[:, d : 2 * d])[:, None]
    return pre if edges is None else pre + F.linear(edges, w[:, 2 * d :])


def pairwise(net: nn.Sequential, nodes: torch.Tensor, edges: torch.Tensor | None = None) -> torch.Tensor:
    """net([n_i, n_j, e_ij]) for every pair (B, K, K, ...) of nodes (B, K, D) and edges (B, K, K, E), with
    net's first Linear split by columns: the same function and parameters as net on the concatenation."""
    return net[1:](_pair_preactivation(net[0], nodes, edges))


def pairwise_sum(
    net: nn.Sequential, nodes: torch.Tensor, edges: torch.Tensor | None, weight: torch.Tensor
) -> torch.Tensor:
    """sum_j weight_kj net([n_k, n_j, e_kj]) (B, K, out) for weights (B, K, K): pairwise's outputs summed
    before net's last Linear rather than after it (sum_j w_kj (W a_kj + b) = W sum_j w_kj a_kj +
    b sum_j w_kj), so that Linear runs on K rows, not K^2; the same function up to float rounding. net
    needs a hidden layer: with one Linear alone, its first and last would be the same layer."""
    if len(net) < 3:
        raise ConfigError(f"pairwise_sum needs an MLP with a hidden layer, got {len(net)} module(s): {net}")
    hidden = torch.einsum("bkj,bkjh->bkh", weight, net[1:-1](_pair_preactivation(net[0], nodes, edges)))
    last = net[-1]
    return F.linear(hidden, last.weight) + weight.sum(dim=-1, keepdim=True) * last.bias


def edge_features(xy: torch.Tensor) -> torch.Tensor:
    """(B, K, 2) positions to (B, K, K, 3) edges [x_i - x_j, ||x_i - x_j||^2]."""
    diff = xy[:, :, None, :] - xy[:, None, :, :]
    return torch.cat([diff, (diff**2).sum(-1, keepdim=True)], dim=-1)


def off_diagonal(k: int, device=None) -> torch.Tensor:
    """(K, K) float mask: 1 between distinct keypoints, 0 on the diagonal (no self loops)."""
    return 1.0 - torch.eye(k, device=device)


@dataclass
class Graph:
    xy: torch.Tensor  # (B, K, 2) keypoint positions, normalised
    visual: torch.Tensor  # (B, K, C) pooled encoder features
    nodes: torch.Tensor  # (B, K, D)
    edges: torch.Tensor  # (B, K, K, 3)

    def repeat(self, m: int) -> Graph:
        """The same graph m times along the batch (one copy per candidate push)."""
        return Graph(*(t.repeat_interleave(m, dim=0) for t in (self.xy, self.visual, self.nodes, self.edges)))


class NodeEncoder(nn.Module):
    """n_k = f_node([visual feature, x_k]), or f_node(x_k) without visual features (V-CDN's nodes);
    the graph keeps the features either way (the planner's score reads them)."""

    def __init__(self, visual: int, hidden: int, node: int, use_visual: bool = True) -> None:
        super().__init__()
        self.use_visual = use_visual
        self.net = mlp([visual + 2 if use_visual else 2, hidden, node])

    def forward(self, xy: torch.Tensor, visual: torch.Tensor) -> Graph:
        inputs = torch.cat([visual, xy], dim=-1) if self.use_visual else xy
        return Graph(xy, visual, self.net(inputs), edge_features(xy))
