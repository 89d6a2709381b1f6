"""The probabilistic Interaction Network: edge posterior, message passing, action, state decoder.

    posterior  f_enc([n_i, n_j]) -> (mu, log_std) of a Gaussian edge logit; z_ij = sigmoid(mu + std * eps)
               (reparameterised; eval mode uses z_ij = sigmoid(mu)); KL(N(mu, std) || N(0, 1)) per edge
    edges      e^_ij = f_e(n_i, n_j, e_ij), or with push_messages f_e([n_i, u - x_i], [n_j, u - x_j], e_ij): a
               message that knows where the push runs relative to both keypoints, so that a keypoint
               can learn that a push moves its neighbour into it (knock-on)
    nodes      n^_k = f_n(n_k, sum_j z_kj e^_kj, u, u relative to x_k)
    state      x^_k(t+1) = x_k + f_state(n^_k)                 (first order)

Shapes: nodes (B, K, D); edges (B, K, K, 3); push u (B, 4) normalised (x0, y0, x1, y1), or B pushes for
one graph; z (B, K, K),
zero on the diagonal; outputs xy_next (B, K, 2), nodes_next (B, K, D).
The deterministic variant fixes z_ij = 1 (fully connected, every edge weight 1). V-CDN's adaptation in
the paper (push_embedding) adds an encoding of the push to every node instead, h_k = n_k + f_u(u),
and passes messages between those: e^_ij = f_e(h_i, h_j, e_ij), n^_k = f_n(h_k, sum_j z_kj e^_kj);
the edge posterior still reads the push-free nodes (the structure is the scene's, not the push's).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from kinet_manip.model.graph import Graph, mlp, off_diagonal, pairwise, pairwise_sum


def gaussian_kl(mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(log_std)^2) || N(0, 1)), elementwise; zero exactly when mu = 0 and log_std = 0."""
    return 0.5 * (mu**2 + torch.exp(2.0 * log_std) - 1.0) - log_std


@dataclass
class Prediction:
    xy_next: torch.Tensor  # (B, K, 2)
    nodes_next: torch.Tensor  # (B, K, D)
    edge_prob: torch.Tensor  # (B, K, K), the weights z used in aggregation
    kl: torch.Tensor  # scalar: mean KL over edges and batch (0 for the deterministic variant)


class EdgePosterior(nn.Module):
    def __init__(self, node: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp([2 * node, hidden, 2])

    def forward(self, nodes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = pairwise(self.net, nodes)
        return out[..., 0], out[..., 1].clamp(-5.0, 3.0)


class InteractionNetwork(nn.Module):
    def __init__(
        self,
        node: int,
        hidden: int,
        probabilistic: bool = True,
        push_embedding: bool = False,
        push_messages: bool = False,
    ) -> None:
        super().__init__()
        self.probabilistic = probabilistic
        self.posterior = EdgePosterior(node, hidden) if probabilistic else None
        self.push_messages = push_messages
        self.f_e = mlp([2 * (node + 4 if push_messages else node) + 3, hidden, node])
        self.f_u = mlp([4, hidden, node]) if push_embedding else None
        self.f_n = mlp([node + node if push_embedding else node + node + 4 + 4, hidden, node])
        self.f_state = mlp([node, hidden, 2])

    def edge_weights(self, nodes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z (B, K, K) with zero diagonal, and the mean KL (0 when deterministic)."""
        b, k, _ = nodes.shape
        mask = off_diagonal(k, nodes.device)
        if self.posterior is None:
            return mask.expand(b, k, k), nodes.new_zeros(())
        mu, log_std = self.posterior(nodes)
        logit = mu + torch.exp(log_std) * torch.randn_like(mu) if self.training else mu
        kl = (gaussian_kl(mu, log_std) * mask).sum() / (mask.sum() * b)
        return torch.sigmoid(logit) * mask, kl

    def _aggregate(self, nodes: torch.Tensor, edges: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """sum_j z_kj f_e(nodes_k, nodes_j, e_kj) (B, K, D): the message from j to k sits at [k, j]."""
        return pairwise_sum(self.f_e, nodes, edges, z)

    def forward(self, graph: Graph, push: torch.Tensor) -> Prediction:
        """One graph per push, or one graph (batch 1) for M pushes: its edge weights, and its messages
        unless they read the push (push_messages), do not depend on the push, so they are computed once
        and shared (candidate scoring: K^2 messages once, not M times)."""
        nodes, xy = graph.nodes, graph.xy
        b, k, d = nodes.shape
        z, kl = self.edge_weights(nodes)
        if self.f_u is not None:
            return self._push_embedded(graph, push, z, kl)
        shared = None if self.push_messages else self._aggregate(nodes, graph.edges, z)
        if b == 1 and push.shape[0] > 1:
            b = push.shape[0]
            nodes, xy, z = nodes.expand(b, k, d), xy.expand(b, k, 2), z.expand(b, k, k)
            shared = None if shared is None else shared.expand(b, k, d)
        u = push[:, None, :].expand(b, k, 4)
        u_rel = u - xy.repeat(1, 1, 2)
        aggregate = self._aggregate(torch.cat([nodes, u_rel], dim=-1), graph.edges, z) if shared is None else shared
        nodes_next = self.f_n(torch.cat([nodes, aggregate, u, u_rel], dim=-1))
        return Prediction(xy + self.f_state(nodes_next), nodes_next, z, kl)

    def _push_embedded(self, graph: Graph, push: torch.Tensor, z: torch.Tensor, kl: torch.Tensor) -> Prediction:
        """V-CDN's step: the push's encoding added to every node, then messages between those (so one
        graph for M pushes passes M sets of messages; the graph's own tensors broadcast over them)."""
        h = graph.nodes + self.f_u(push)[:, None]
        aggregate = self._aggregate(h, graph.edges, z)
        nodes_next = self.f_n(torch.cat([h, aggregate], dim=-1))
        return Prediction(graph.xy + self.f_state(nodes_next), nodes_next, z.expand(len(h), -1, -1), kl)
