"""KINet's losses, each on (B, ...) tensors and returning a scalar.

L_rec (image), L_fwd (keypoint forward), L_infer (edge KL, in interaction.py), L_ctr (InfoNCE over
graphs), plus the two detector regularisers measured in DESIGN.md section 6: heatmap concentration
and keypoint separation.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from kinet_manip.model.graph import off_diagonal
from kinet_manip.model.keypoints import cell_centres


def reconstruction(target: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
    """||I_t - I^_t||^2: squared error summed over channels, averaged over pixels and batch."""
    return ((target - rendered) ** 2).sum(dim=1).mean()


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


def concentration(heatmaps: torch.Tensor, xy: torch.Tensor, image_size: int) -> torch.Tensor:
    """Mean spatial variance of the heatmaps around their keypoints (normalised units^2): keeps each
    heatmap a peak rather than a spread that averages to a fixed point."""
    h, w = heatmaps.shape[-2:]
    ys = cell_centres(h, image_size, heatmaps.device).view(1, 1, h, 1)
    xs = cell_centres(w, image_size, heatmaps.device).view(1, 1, 1, w)
    d2 = (xs - xy[..., 0, None, None]) ** 2 + (ys - xy[..., 1, None, None]) ** 2
    return (heatmaps * d2).sum(dim=(-2, -1)).mean()


def separation(xy: torch.Tensor, width: float) -> torch.Tensor:
    """Mean Gaussian repulsion exp(-d^2 / 2 width^2) between distinct keypoints: spreads them over objects."""
    k = xy.shape[1]
    d2 = ((xy[:, :, None] - xy[:, None]) ** 2).sum(-1)
    mask = off_diagonal(k, xy.device)
    return (torch.exp(-d2 / (2.0 * width**2)) * mask).sum(dim=(1, 2)).mean() / max(1, k * (k - 1))
