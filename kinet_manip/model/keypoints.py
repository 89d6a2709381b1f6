"""f_kp: images to K keypoints, through a position-blind conv encoder, heatmaps and a spatial softmax.

Shapes (B batch, K keypoints, H = W = image side, h = w = H / 4):
    images   (B, 3, H, W) float in [0, 1]
    features (B, C, h, w)   the encoder's map Phi(I), also what f_rec and the graph read
    skips    [(B, c1, H, W), (B, c2, H/2, W/2)]   for f_rec's skip connections
    heatmaps (B, K, h, w)   softmax over h*w, sums to 1 per keypoint (h = w = H / 2 when `fine`)
    xy       (B, K, 2)      expected (x, y) under the heatmap, in normalised image coordinates
                            (pixel centre u maps to 2u / (W - 1) - 1, kinet_manip.data.coords)

Position-blind (no coordinate channels, replicate padding): DESIGN.md section 6 measured that zero
padding lets keypoints park at fixed border positions.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


def conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, padding_mode="replicate"), nn.LeakyReLU(0.1))


def cell_centres(cells: int, pixels: int, device=None) -> torch.Tensor:
    """Normalised image coordinate of each feature cell's centre: cell j covers pixels
    [j s, (j + 1) s) with s = pixels / cells, so its centre is pixel (j + 0.5) s - 0.5."""
    s = pixels / cells
    u = (torch.arange(cells, device=device, dtype=torch.float32) + 0.5) * s - 0.5
    return 2.0 * u / (pixels - 1) - 1.0


def gaussian_maps(xy: torch.Tensor, height: int, width: int, sigma: float, image_size: int) -> torch.Tensor:
    """(B, K, 2) keypoints to (B, K, height, width) isotropic Gaussians of std `sigma` (normalised units)."""
    ys = cell_centres(height, image_size, xy.device).view(1, 1, height, 1)
    xs = cell_centres(width, image_size, xy.device).view(1, 1, 1, width)
    d2 = (xs - xy[..., 0:1, None]) ** 2 + (ys - xy[..., 1:2, None]) ** 2
    return torch.exp(-d2 / (2.0 * sigma**2))


def competing(logits: torch.Tensor, strength: float = 1.0) -> torch.Tensor:
    """Heatmap logits (B, K, h, w) reweighed by each cell's share among the K keypoints (a softmax over
    K), raised to `strength`: a cell one keypoint claims is dimmed for the others, so keypoints cannot
    all sit on one object."""
    return logits + strength * torch.log_softmax(logits, dim=1)


@dataclass
class Keypoints:
    xy: torch.Tensor  # (B, K, 2)
    heatmaps: torch.Tensor  # (B, K, h, w)
    features: torch.Tensor  # (B, C, h, w)
    skips: list[torch.Tensor]

    def pooled(self) -> torch.Tensor:
        """(B, K, C): the encoder features averaged under each keypoint's heatmap (the node's visual part);
        a finer heatmap is summed onto the feature grid first."""
        heatmaps = self.heatmaps
        factor = heatmaps.shape[-1] // self.features.shape[-1]
        if factor > 1:
            heatmaps = F.avg_pool2d(heatmaps, factor) * factor**2
        return torch.einsum("bkhw,bchw->bkc", heatmaps, self.features)


class KeypointDetector(nn.Module):
    """Encoder (stride 4) plus a 1x1 heatmap head; `channels` = (c1, c2, C) at H, H/2 and H/4. `fine`:
    the head reads the H/4 features upsampled beside the H/2 stage and gives H/2 heatmaps (four times
    the cells, so two keypoints fit on one block)."""

    def __init__(self, keypoints: int, channels: tuple[int, int, int] = (16, 32, 64), image_size: int = 64,
                 competition: bool = False, competition_strength: float = 1.0, fine: bool = False) -> None:
        super().__init__()
        self.fine = fine
        self.competition = competition
        self.competition_strength = competition_strength
        c1, c2, c3 = channels
        self.image_size = image_size
        self.keypoints = keypoints
        # One conv at full resolution: there it costs 16x what it costs at H/4 (DESIGN.md section 8).
        self.stage1 = conv(3, c1)
        self.stage2 = nn.Sequential(conv(c1, c2, stride=2), conv(c2, c2))
        self.stage3 = nn.Sequential(conv(c2, c3, stride=2), conv(c3, c3), conv(c3, c3))
        self.head = nn.Conv2d(c3 + c2 if fine else c3, keypoints, 1)
        self.channels = channels

    def forward(self, images: torch.Tensor) -> Keypoints:
        x = images - 0.5
        s1 = self.stage1(x)
        s2 = self.stage2(s1)
        features = self.stage3(s2)
        if self.fine:
            up = F.interpolate(features, scale_factor=2, mode="bilinear", align_corners=False)
            logits = self.head(torch.cat([up, s2], dim=1))
        else:
            logits = self.head(features)
        if self.competition:
            logits = competing(logits, self.competition_strength)
        b, k, h, w = logits.shape
        heatmaps = torch.softmax(logits.view(b, k, h * w), dim=-1).view(b, k, h, w)
        ys = cell_centres(h, self.image_size, images.device)
        xs = cell_centres(w, self.image_size, images.device)
        x_mean = (heatmaps.sum(dim=2) * xs).sum(dim=-1)
        y_mean = (heatmaps.sum(dim=3) * ys).sum(dim=-1)
        return Keypoints(torch.stack([x_mean, y_mean], dim=-1), heatmaps, features, [s1, s2])
