"""f_rec: Transporter's bottleneck and the decoder that draws an image from a feature map.

Training (`transport`): the target frame is drawn from the source frame's features, with the features
under the source and target keypoints replaced by the target frame's own:

    Phi^ = (1 - H_s)(1 - H_t) Phi(I_s) + H_t Phi(I_t),    H = max over k of the Gaussian map of keypoint k

so the only way to explain what changed is to put keypoints on it (Kulkarni et al. 2019).

Rendering from keypoints alone (`carry`, used for predicted keypoints, which have no frame): the
target frame's features are not there, so each keypoint carries the source features found where it
was to where it is now, a rigid shift of the patch under its Gaussian:

    Phi^ = (1 - H_s)(1 - H_t) Phi(I_s) + H_t sum_k g_t^k shift_k(Phi(I_s)) / sum_k g_t^k

The decoder is trained on `transport` only; docs/training.md measures how well it draws from `carry`.

Shapes: features (B, C, h, w); maps (B, K, h, w); xy (B, K, 2) normalised; images (B, 3, H, W).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from kinet_manip.model.keypoints import conv_block, downsampling, gaussian_maps


def transport(
    source: torch.Tensor, target: torch.Tensor, maps_source: torch.Tensor, maps_target: torch.Tensor
) -> torch.Tensor:
    """Phi^ of the training bottleneck (module docstring)."""
    h_s = maps_source.amax(dim=1, keepdim=True)
    h_t = maps_target.amax(dim=1, keepdim=True)
    return (1 - h_s) * (1 - h_t) * source + h_t * target


def carry(
    source: torch.Tensor, xy_source: torch.Tensor, xy: torch.Tensor, sigma: float, image_size: int
) -> torch.Tensor:
    """Phi^ drawn from the source features and keypoints alone (module docstring)."""
    b, c, h, w = source.shape
    k = xy.shape[1]
    g_s = gaussian_maps(xy_source, h, w, sigma, image_size)
    g_t = gaussian_maps(xy, h, w, sigma, image_size)
    # Sample grid of the map's own cells (align_corners=False), shifted back by each keypoint's move.
    # A move of d normalised image units is d (W - 1) / W in grid units (cell edges span [-1, 1]).
    theta = torch.eye(2, 3, device=source.device).expand(b * k, 2, 3)
    grid = F.affine_grid(theta, [b * k, c, h, w], align_corners=False)
    move = (xy - xy_source).reshape(b * k, 1, 1, 2) * ((image_size - 1) / image_size)
    shifted = F.grid_sample(source.repeat_interleave(k, dim=0), grid - move, padding_mode="border", align_corners=False)
    shifted = shifted.view(b, k, c, h, w)
    look = (g_t[:, :, None] * shifted).sum(dim=1) / g_t.sum(dim=1, keepdim=True).clamp_min(1e-6)
    h_s, h_t = g_s.amax(dim=1, keepdim=True), g_t.amax(dim=1, keepdim=True)
    return (1 - h_s) * (1 - h_t) * source + h_t * look


class Decoder(nn.Module):
    """A feature map (B, C, h, w) to an image (B, 3, H, W): conv blocks between 2x bilinear upsamplings,
    C/2 channels from the last, then one conv block and a 3x3 conv to RGB (unbounded; the loss is pixel
    MSE). Nothing wider than C/2 runs at the last resolutions, where a conv costs 4x and 16x what it does
    on the map.

    `last` says how the last doubling is made: "subpixel" (the default) keeps the last block at half
    resolution and its conv draws 3 x 4 channels, each pixel's 2 x 2 block, that a pixel shuffle lays
    out at full size; "upsample" upsamples once more and runs the block at full resolution, where a
    training step spent 30% of its time (without that block, edges came out blurred; the pixel shuffle
    draws them sharp with its own weights per pixel of the block)."""

    def __init__(self, channels: int, image_size: int, map_size: int, last: str = "subpixel") -> None:
        super().__init__()
        halvings = downsampling(image_size, map_size)
        subpixel = last == "subpixel"
        layers: list[nn.Module] = [conv_block(channels, channels)]
        if halvings == 1:
            layers.append(conv_block(channels, channels // 2))
        for i in range(halvings - subpixel):
            layers.append(nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False))
            if i < halvings - 1:
                layers.append(conv_block(channels, channels // 2 if i == halvings - 2 else channels))
        out = 3 * 4 if subpixel else 3
        layers += [
            conv_block(channels // 2, channels // 2),
            nn.Conv2d(channels // 2, out, 3, padding=1, padding_mode="replicate"),
        ]
        if subpixel:
            layers.append(nn.PixelShuffle(2))
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features) + 0.5
