"""What the baselines share: the batch they read, image encoder and decoder, push maps, feature
sampling around objects and the position loss.

Shapes: images (B, 3, H, W) in [0, 1]; features (B, C, H/4, W/4); push u (B, 4) normalised;
object positions uv_* (B, N, 2) normalised image coordinates (data.coords), object_mask (B, N) bool.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from kinet_manip.model.config import BaselineConfig
from kinet_manip.model.keypoints import gaussian_maps


def conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3x3 conv with replicate padding and LeakyReLU: the baselines' building block."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, padding_mode="replicate"), nn.LeakyReLU(0.1)
    )


class BaselineModel(nn.Module):
    """The interface the trainer and evaluation use; subclasses set `fixed_objects` and implement
    `training_losses` and `predict_objects`."""

    # True: the model is built for one object count and refuses data whose count varies (in, visin).
    fixed_objects = False

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__()
        self.config = config

    def image_parameters(self) -> list[nn.Parameter]:
        """What sees pixels (encoders, decoders): clipped as one group, like KINet's f_kp and f_rec."""
        return []

    def graph_parameters(self) -> list[nn.Parameter]:
        """Everything else (dynamics, probes, inverse models)."""
        ids = {id(p) for p in self.image_parameters()}
        return [p for p in self.parameters() if id(p) not in ids]

    def training_losses(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        """(losses with "total", extra scalars for the metrics row) on a collated batch with states."""
        raise NotImplementedError

    def predict_objects(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, N, 2): each object's position at t + 1, normalised image coordinates."""
        raise NotImplementedError


def image_encoder(channels: tuple[int, int, int]) -> nn.Sequential:
    """(B, 3, H, W) -> (B, C, H/4, W/4), position-blind like KINet's detector (replicate padding)."""
    c1, c2, c3 = channels
    return nn.Sequential(conv(3, c1), conv(c1, c2, stride=2), conv(c2, c2), conv(c2, c3, stride=2), conv(c3, c3))


class ImageDecoder(nn.Module):
    """(B, C, H/4, W/4) -> (B, 3, H, W) in (0, 1): the frame a feature map describes."""

    def __init__(self, channels: tuple[int, int, int]) -> None:
        super().__init__()
        c1, c2, c3 = channels
        self.block3 = conv(c3, c2)
        self.block2 = conv(c2, c1)
        self.out = nn.Sequential(conv(c1, c1), nn.Conv2d(c1, 3, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(self.block3(features), scale_factor=2, mode="bilinear", align_corners=False)
        x = F.interpolate(self.block2(x), scale_factor=2, mode="bilinear", align_corners=False)
        return torch.sigmoid(self.out(x))


def push_maps(u: torch.Tensor, size: int, sigma: float, image_size: int) -> torch.Tensor:
    """(B, 4) push -> (B, 2, size, size) Gaussian maps at its start and end."""
    return gaussian_maps(u.view(-1, 2, 2), size, size, sigma, image_size)


def to_grid(xy: torch.Tensor, image_size: int) -> torch.Tensor:
    """Normalised image coordinates (pixel centres 0 .. W-1 -> -1 .. 1) to grid_sample's
    align_corners=False coordinates (image edges -> -1 .. 1), valid for any map covering the image."""
    pixels = (xy + 1.0) * (image_size - 1) / 2.0
    return (2.0 * pixels + 1.0) / image_size - 1.0


def sample_around(
    features: torch.Tensor, xy: torch.Tensor, image_size: int, taps: int = 5, spacing_px: float = 4.0
) -> torch.Tensor:
    """(B, C, h, w) features bilinearly read on a taps x taps grid (spacing_px apart) centred on each
    of (B, N, 2) positions: (B, N, C * taps * taps)."""
    b, n, _ = xy.shape
    offsets = (
        (torch.arange(taps, device=xy.device, dtype=xy.dtype) - (taps - 1) / 2) * spacing_px * 2.0 / (image_size - 1)
    )
    oy, ox = torch.meshgrid(offsets, offsets, indexing="ij")
    points = xy[:, :, None, :] + torch.stack([ox, oy], dim=-1).view(1, 1, taps * taps, 2)
    grid = to_grid(points, image_size)  # (B, N, taps^2, 2)
    read = F.grid_sample(
        features, grid, mode="bilinear", padding_mode="border", align_corners=False
    )  # (B, C, N, taps^2)
    return read.permute(0, 2, 1, 3).reshape(b, n, -1)


def crops(images: torch.Tensor, xy: torch.Tensor, crop_px: int, image_size: int) -> torch.Tensor:
    """(B, 3, H, W) images and (B, N, 2) centres -> (B * N, 3, crop_px, crop_px) crops centred there."""
    b, n, _ = xy.shape
    scale = crop_px / image_size
    theta = torch.zeros(b * n, 2, 3, device=xy.device, dtype=xy.dtype)
    theta[:, 0, 0] = theta[:, 1, 1] = scale
    theta[:, :, 2] = to_grid(xy, image_size).reshape(b * n, 2)
    grid = F.affine_grid(theta, (b * n, images.shape[1], crop_px, crop_px), align_corners=False)
    source = images.repeat_interleave(n, dim=0)
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=False)


def object_mask(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, N) float: 1 for real objects, 0 for collate padding."""
    mask = batch.get("object_mask")
    return torch.ones(batch["uv_t"].shape[:2], device=batch["uv_t"].device) if mask is None else mask.float()


def position_loss(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """sum_n ||uv^_n - uv_n||^2 over real objects, averaged over the batch (KINet's L_fwd, on objects)."""
    return (((predicted - target) ** 2).sum(-1) * mask).sum(-1).mean()


def position_error_px(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, image_size: int) -> float:
    """Mean object position error in pixels over real objects (the progress bar's number)."""
    d = (predicted - target).norm(dim=-1) * (image_size - 1) / 2.0
    return float((d * mask).sum() / mask.sum().clamp(min=1))
