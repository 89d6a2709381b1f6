"""f_kp: images to K keypoints and the feature map they index (Transporter's encoders, Kulkarni et al. 2019).

Two conv encoders of the same shape read the image: Phi gives the feature map that the transport
bottleneck moves and the graph pools; Psi gives K heatmaps, and a spatial softmax turns each into an
(x, y) keypoint.

Shapes (B batch, K keypoints, H = W = image side, h = w = map side, C feature channels):
    images   (B, 3, H, W) float in [0, 1]
    features (B, C, h, w)   Phi(I)
    heatmaps (B, K, h, w)   softmax over h*w, sums to 1 per keypoint
    xy       (B, K, 2)      expected (x, y) under the heatmap, in normalised image coordinates
                            (pixel centre u maps to 2u / (W - 1) - 1, kinet_manip.data.coords)
    spread   (B, K)         sqrt(var x + var y) under the heatmap, normalised units: about 0.8 for a
                            flat heatmap, under 0.15 for one that sits on a block
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


def conv_block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3x3 conv, instance norm, ReLU; replicate padding, so the border looks like the table next to it.
    The instance norm is GroupNorm with one group per channel: the same function and parameters as
    InstanceNorm2d(affine=True), on a CPU kernel that takes a third of its time in a training step."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, padding_mode="replicate"),
        nn.GroupNorm(c_out, c_out),
        nn.ReLU(),
    )


def downsampling(image_size: int, map_size: int) -> int:
    """How many stride-2 layers take image_size to map_size (1 to 3); ValueError otherwise."""
    for halvings in (1, 2, 3):
        if image_size == map_size * 2**halvings:
            return halvings
    raise ValueError(f"map side {map_size} must be the image side {image_size} over 2, 4 or 8")


def encoder(channels: int, halvings: int) -> nn.Sequential:
    """Four conv blocks, 3 -> C/2 -> C -> C -> C; the 1st, 3rd and (for 8x) 4th halve the map. Halving
    at once keeps full-resolution convs out: the encoder then trains about twice as fast."""
    strides = {1: (2, 1, 1, 1), 2: (2, 1, 2, 1), 3: (2, 1, 2, 2)}[halvings]
    widths = (3, channels // 2, channels, channels, channels)
    return nn.Sequential(*(conv_block(a, b, s) for a, b, s in zip(widths[:-1], widths[1:], strides)))


def cell_centres(cells: int, pixels: int, device=None) -> torch.Tensor:
    """Normalised image coordinate of each map cell's centre: cell j covers pixels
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


def moments(heatmaps: torch.Tensor, image_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Heatmaps (B, K, h, w) summing to 1 to their means xy (B, K, 2) and spreads sqrt(var x + var y)
    (B, K), in normalised image coordinates."""
    _, _, h, w = heatmaps.shape
    ys = cell_centres(h, image_size, heatmaps.device)
    xs = cell_centres(w, image_size, heatmaps.device)
    px, py = heatmaps.sum(dim=2), heatmaps.sum(dim=3)
    x_mean, y_mean = (px * xs).sum(dim=-1), (py * ys).sum(dim=-1)
    var = (px * xs**2).sum(dim=-1) - x_mean**2 + (py * ys**2).sum(dim=-1) - y_mean**2
    return torch.stack([x_mean, y_mean], dim=-1), var.clamp_min(1e-8).sqrt()


@dataclass
class Keypoints:
    xy: torch.Tensor  # (B, K, 2)
    heatmaps: torch.Tensor  # (B, K, h, w)
    features: torch.Tensor  # (B, C, h, w)
    spread: torch.Tensor  # (B, K)

    def pooled(self) -> torch.Tensor:
        """(B, K, C): Phi averaged under each keypoint's heatmap (the node's visual part), in the
        heatmaps' precision (float32: the spatial softmax runs in it under autocast too)."""
        return torch.einsum("bkhw,bchw->bkc", self.heatmaps, self.features.to(self.heatmaps.dtype))

    def __getitem__(self, index: slice | torch.Tensor) -> Keypoints:
        """The keypoints of a slice of the batch, or of the samples an index tensor names."""
        return Keypoints(self.xy[index], self.heatmaps[index], self.features[index], self.spread[index])

    def expand(self, n: int) -> Keypoints:
        """A batch of one repeated n times (a view, no copy)."""
        return Keypoints(
            self.xy.expand(n, -1, -1),
            self.heatmaps.expand(n, -1, -1, -1),
            self.features.expand(n, -1, -1, -1),
            self.spread.expand(n, -1),
        )


class KeypointDetector(nn.Module):
    """Phi (features) and Psi (heatmaps), each `encoder(channels)`, maps of `map_size` cells a side."""

    def __init__(self, keypoints: int, channels: int = 32, image_size: int = 64, map_size: int = 16) -> None:
        super().__init__()
        halvings = downsampling(image_size, map_size)
        self.image_size = image_size
        self.keypoints = keypoints
        self.phi = encoder(channels, halvings)
        self.psi = nn.Sequential(encoder(channels, halvings), nn.Conv2d(channels, keypoints, 1))

    def forward(self, images: torch.Tensor) -> Keypoints:
        x = images - 0.5
        features = self.phi(x)
        logits = self.psi(x)
        b, k, h, w = logits.shape
        heatmaps = torch.softmax(logits.view(b, k, h * w), dim=-1).view(b, k, h, w)
        xy, spread = moments(heatmaps, self.image_size)
        return Keypoints(xy, heatmaps, features, spread)
