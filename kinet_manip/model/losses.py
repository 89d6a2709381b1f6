"""KINet's losses, each on (B, ...) tensors and returning a scalar.

L_rec, spread and separation (image), L_fwd (keypoint forward), L_infer (edge KL, in interaction.py),
L_ctr (InfoNCE over graphs).
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def reconstruction(target: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
    """||I_t - I^_t||^2: squared error summed over channels, averaged over pixels and batch."""
    return ((target - rendered) ** 2).sum(dim=1).mean()


def spread(spreads: torch.Tensor, sigma: float) -> torch.Tensor:
    """sum_k max(0, spread_k - sqrt(2) sigma) averaged over the batch: a heatmap wider than the Gaussian
    it is drawn as costs what it exceeds it by. A keypoint on the table (a flat heatmap: nothing there
    to explain) pays, so the term pulls it onto structure; one that sits on an object pays nothing."""
    return torch.relu(spreads - sigma * 2**0.5).sum(dim=1).mean()


def separation(xy: torch.Tensor, sigma: float) -> torch.Tensor:
    """sum over keypoint pairs of exp(-d^2 / (2 sigma^2)) within each frame, averaged over the batch: keypoints
    drawn on top of each other pay, so they do not all gather on one object."""
    d2 = (xy[:, :, None] - xy[:, None]).pow(2).sum(-1)
    k = xy.shape[1]
    pairs = torch.triu(torch.ones(k, k, dtype=torch.bool, device=xy.device), diagonal=1)
    return torch.exp(-d2[:, pairs] / (2 * sigma**2)).sum(-1).mean()


def forward_error(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sum_k ||x^_k - f_kp(I_t+1)_k||^2 averaged over the batch; the target is detached."""
    return ((predicted - target.detach()) ** 2).sum(dim=(1, 2)).mean()


def graph_similarity(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    """S(G1, G2) = sum_k n1_k . n2_k / (K temperature) with unit-length node embeddings, for every pair of
    the two batches: (B, K, D) x (B, K, D) -> (B, B). Unit length keeps the logits bounded."""
    a, b = F.normalize(a, dim=-1), F.normalize(b, dim=-1)
    return torch.einsum("ikd,jkd->ij", a, b) / (a.shape[1] * temperature)


def contrastive(predicted_nodes: torch.Tensor, next_nodes: torch.Tensor, temperature: float) -> torch.Tensor:
    """InfoNCE: the predicted G^_t+1 of sample i should match the encoded G_t+1 of sample i, not of j."""
    logits = graph_similarity(predicted_nodes, next_nodes, temperature)
    return F.cross_entropy(logits, torch.arange(len(logits), device=logits.device))
