"""KINet's losses, each on (B, ...) tensors and returning a scalar.

L_rec, spread and cover (image), L_fwd (keypoint forward), L_infer (edge KL, in interaction.py),
L_ctr (InfoNCE over graphs).
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from kinet_manip.model.keypoints import cell_centres


def reconstruction(target: torch.Tensor, rendered: torch.Tensor) -> torch.Tensor:
    """||I_t - I^_t||^2: squared error summed over channels, averaged over pixels and batch."""
    return ((target - rendered) ** 2).sum(dim=1).mean()


def spread(spreads: torch.Tensor, sigma: float) -> torch.Tensor:
    """sum_k max(0, spread_k - sqrt(2) sigma) averaged over the batch: a heatmap wider than the Gaussian
    it is drawn as costs what it exceeds it by. A keypoint on the table (a flat heatmap: nothing there
    to explain) pays, so the term pulls it onto structure; one that sits on an object pays nothing."""
    return torch.relu(spreads - sigma * 2**0.5).sum(dim=1).mean()


def change_map(before: torch.Tensor, after: torch.Tensor, cells: int) -> torch.Tensor:
    """(B, cells, cells) share of the pixels that changed between two frames (B, 3, H, W), per map cell:
    the largest channel difference, averaged over each cell's pixels, normalised to sum 1 per sample
    (all zero where nothing changed). The arm is not in the images, so what changes is what moved."""
    diff = (after - before).abs().amax(dim=1, keepdim=True)
    pooled = F.adaptive_avg_pool2d(diff, cells)[:, 0]
    return pooled / pooled.sum(dim=(1, 2), keepdim=True).clamp_min(1e-8)


def cover(change: torch.Tensor, xy: torch.Tensor, image_size: int) -> torch.Tensor:
    """sum over cells of change x (squared distance to the nearest keypoint), averaged over the batch:
    change (B, h, w) from `change_map`, xy (B, N, 2) the keypoints of both frames. Each changed cell
    pulls the keypoint nearest to it (a one-sided Chamfer distance to change proposals, after DLP's
    per-patch prior), so a moved object that no keypoint explains pulls one over, however far: the
    reconstruction loss alone has no gradient there once the heatmaps are peaked elsewhere."""
    h, w = change.shape[1:]
    ys, xs = cell_centres(h, image_size, xy.device), cell_centres(w, image_size, xy.device)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1).view(1, h * w, 1, 2)
    d2 = ((grid - xy[:, None]) ** 2).sum(dim=-1).amin(dim=-1)  # (B, h*w)
    return (change.view(-1, h * w) * d2).sum(dim=1).mean()


def forward_error(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sum_k ||x^_k - f_kp(I_t+1)_k||^2 averaged over the batch; the target is detached."""
    return ((predicted - target.detach()) ** 2).sum(dim=(1, 2)).mean()


def graph_similarity(a: torch.Tensor, b: torch.Tensor, temperature: float) -> torch.Tensor:
    """S(G1, G2) = sum_k n1_k . n2_k / (K temperature) with unit-length node embeddings, for every pair of
    the two batches: (B, K, D) x (B, K, D) -> (B, B). Unit length keeps the logits bounded."""
    a, b = F.normalize(a, dim=-1), F.normalize(b, dim=-1)
    return torch.einsum("ikd,jkd->ij", a, b) / (a.shape[1] * temperature)


def candidates(episode: torch.Tensor, t: torch.Tensor, negatives: str) -> tuple[torch.Tensor, torch.Tensor]:
    """InfoNCE's candidate graphs for a batch whose graphs are [G_t of every sample, G_t+1 of every
    sample] (2B columns). Returns each sample's positive column (B,), the first column that holds its
    frame t + 1, and which columns it is scored against (B, 2B) bool: the positive and, as negatives,
    every other frame once: of the same episode ("episode", the paper's G_tau, tau != t + 1), of other
    episodes ("others"), or both."""
    episode, t = episode.long(), t.long()
    b = len(t)
    col_episode = torch.cat([episode, episode])
    col_frame = torch.cat([t, t + 1])
    same_frame = (col_episode[:, None] == col_episode[None]) & (col_frame[:, None] == col_frame[None])
    first = ~torch.tril(same_frame, diagonal=-1).any(dim=1)  # a frame seen twice counts once
    is_next = (col_episode[None] == episode[:, None]) & (col_frame[None] == t[:, None] + 1)  # (B, 2B)
    positive = (is_next & first[None]).float().argmax(dim=1)
    same = col_episode[None] == episode[:, None]
    pool = {"episode": same, "others": ~same, "both": torch.ones_like(same)}[negatives]
    allowed = (pool & first[None] & ~is_next) | (torch.arange(2 * b, device=t.device)[None] == positive[:, None])
    return positive, allowed


def contrastive(
    predicted_nodes: torch.Tensor,
    graph_nodes: torch.Tensor,
    positive: torch.Tensor,
    allowed: torch.Tensor,
    temperature: float,
) -> torch.Tensor:
    """InfoNCE: the predicted G^_t+1 of sample i (B, K, D) should match its encoded G_t+1, column
    positive[i] of graph_nodes (N, K, D), against the columns allowed[i] (`candidates`)."""
    logits = graph_similarity(predicted_nodes, graph_nodes, temperature).masked_fill(~allowed, float("-inf"))
    return F.cross_entropy(logits, positive)


def successors(episode: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(B,) the batch position of each sample's next transition (same episode, t + 1), or -1."""
    match = (episode[:, None] == episode[None]) & (t[None] == t[:, None] + 1)
    return torch.where(match.any(dim=1), match.float().argmax(dim=1), torch.full_like(t, -1)).long()
