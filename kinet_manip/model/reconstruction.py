"""f_rec: renders frame I_t from the reference frame I_0 and the keypoints of I_0 and I_t.

It reads I_0's encoder features and skip connections and the Gaussian maps of both keypoint sets
(at every decoder scale), never I_t itself, so a frame can be rendered from predicted keypoints.
The output is I_0 plus a learned residual (squashed into (-1, 1) when bounded): what did not move is copied,
keypoints explain changes.

Shapes: reference (B, 3, H, W); features (B, C, H/4, W/4); skips [(B, c1, H, W), (B, c2, H/2, W/2)];
xy_ref, xy (B, K, 2) normalised; output (B, 3, H, W).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from kinet_manip.model.keypoints import conv, gaussian_maps


class Reconstructor(nn.Module):
    """appearance=True also splats each keypoint's I_0 feature vector (pooled under its I_0 heatmap) at
    its I_t position, so that a moved object's look can be drawn where it went (Transporter-like)."""

    def __init__(self, keypoints: int, channels: tuple[int, int, int], image_size: int, sigma: float, appearance: bool = False,
                 bounded: bool = True) -> None:
        super().__init__()
        self.bounded = bounded
        c1, c2, c3 = channels
        k2 = 2 * keypoints
        self.sigma = sigma
        self.image_size = image_size
        self.appearance = appearance
        self.block3 = nn.Sequential(conv(c3 + k2 + (c3 if appearance else 0), c3), conv(c3, c2))
        self.block2 = conv(c2 + c2 + k2, c1)
        self.block1 = nn.Sequential(conv(c1 + c1 + k2, c1), nn.Conv2d(c1, 3, 1))

    def _maps(self, xy_ref: torch.Tensor, xy: torch.Tensor, size: int) -> torch.Tensor:
        g = lambda p: gaussian_maps(p, size, size, self.sigma, self.image_size)  # noqa: E731
        return torch.cat([g(xy_ref), g(xy)], dim=1)

    def forward(
        self, reference: torch.Tensor, features: torch.Tensor, skips: list[torch.Tensor], xy_ref: torch.Tensor, xy: torch.Tensor,
        looks: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """looks (B, K, C): each keypoint's pooled I_0 features, used when appearance=True."""
        s1, s2 = skips
        size = features.shape[-1]
        inputs = [features, self._maps(xy_ref, xy, size)]
        if self.appearance:
            if looks is None:
                raise ValueError("appearance=True needs the keypoints' pooled I_0 features (looks)")
            at = gaussian_maps(xy, size, size, self.sigma, self.image_size)
            inputs.append(torch.einsum("bkhw,bkc->bchw", at, looks))
        h3 = self.block3(torch.cat(inputs, dim=1))
        h2 = F.interpolate(h3, scale_factor=2, mode="bilinear", align_corners=False)
        h2 = self.block2(torch.cat([h2, s2, self._maps(xy_ref, xy, s2.shape[-1])], dim=1))
        h1 = F.interpolate(h2, scale_factor=2, mode="bilinear", align_corners=False)
        residual = self.block1(torch.cat([h1, s1, self._maps(xy_ref, xy, s1.shape[-1])], dim=1))
        return reference + (torch.tanh(residual) if self.bounded else residual)
