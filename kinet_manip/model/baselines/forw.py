"""Forw: a conv encoder of the whole image and an action-conditioned forward model in its feature space.

    phi_t = E(I_t)                                   (B, C, H/4, W/4), normalised over the map (feature_norm)
    phi^_t+1 = phi_t + F([phi_t, push maps])         the forward model, convolutional
    I^_t = D(phi_t), I^_t+1 = D(phi^_t+1)            a decoder keeps the features about the image

Losses: L_rec = ||D(phi_t) - I_t||^2 + ||D(phi^_t+1) - I_t+1||^2 (action-conditioned video prediction),
L_feature = ||phi^_t+1 - sg(E(I_t+1))||^2, and the probe's L_position. The probe reads detached
features around each object's position at t in phi_t and phi^_t+1 and says where the object went: it is
how an image-only representation is scored in object positions, and it never shapes that representation.
For MPC, `feature_distance` compares a predicted feature map with a goal image's.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from kinet_manip.model.baselines.common import (
    BaselineModel,
    ImageDecoder,
    conv,
    image_encoder,
    object_mask,
    position_error_px,
    position_loss,
    push_maps,
    sample_around,
)
from kinet_manip.model.config import BaselineConfig
from kinet_manip.model.graph import mlp
from kinet_manip.model.losses import reconstruction

PROBE_TAPS = 5
PROBE_SPACING_PX = 4.0


class ObjectProbe(nn.Module):
    """[features at t and predicted features around an object, its position] -> its displacement (B, N, 2)."""

    def __init__(self, channels: int, hidden: int, image_size: int) -> None:
        super().__init__()
        self.image_size = image_size
        self.net = mlp([2 * channels * PROBE_TAPS**2 + 2, hidden, hidden, 2])

    def forward(self, phi_t: torch.Tensor, phi_next: torch.Tensor, uv_t: torch.Tensor) -> torch.Tensor:
        read = [sample_around(f, uv_t, self.image_size, PROBE_TAPS, PROBE_SPACING_PX) for f in (phi_t, phi_next)]
        return self.net(torch.cat([*read, uv_t], dim=-1))


class Forw(BaselineModel):
    def __init__(self, config: BaselineConfig) -> None:
        super().__init__(config)
        c3 = config.channels[2]
        self.encoder = image_encoder(config.channels)
        self.decoder = ImageDecoder(config.channels)
        self.forward_model = nn.Sequential(
            conv(c3 + 2, c3), conv(c3, c3), nn.Conv2d(c3, c3, 3, padding=1, padding_mode="replicate")
        )
        self.probe = ObjectProbe(c3, config.hidden, config.image_size)

    def image_parameters(self) -> list[nn.Parameter]:
        return [*self.encoder.parameters(), *self.decoder.parameters()]

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        phi = self.encoder(images - 0.5)
        return F.group_norm(phi, 1) if self.config.feature_norm else phi

    def predict_features(self, phi: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """phi^_t+1 for features (B or 1, C, h, w) and pushes (B, 4); one feature map serves every push."""
        if phi.shape[0] == 1 and u.shape[0] > 1:
            phi = phi.expand(u.shape[0], -1, -1, -1)
        maps = push_maps(u, phi.shape[-1], self.config.sigma, self.config.image_size)
        return phi + self.forward_model(torch.cat([phi, maps], dim=1))

    @staticmethod
    def feature_distance(predicted: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(B,) mean squared distance of predicted feature maps to a goal's (1 or B, C, h, w): the MPC cost."""
        return ((predicted - goal) ** 2).mean(dim=(1, 2, 3))

    def _parts(
        self, batch: dict[str, torch.Tensor]
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
        It, It1, u = batch["It"], batch["It1"], batch["u"]
        b = It.shape[0]
        phi = self.encode(torch.cat([It, It1], dim=0))
        phi_t, phi_t1 = phi[:b], phi[b:]
        phi_next = self.predict_features(phi_t, u)
        parts = {
            "rec": reconstruction(It, self.decoder(phi_t)) + reconstruction(It1, self.decoder(phi_next)),
            "feature": ((phi_next - phi_t1.detach()) ** 2).mean(),
        }
        return parts, phi_t, phi_next, phi_t1

    def _position(self, batch: dict[str, torch.Tensor], phi_t: torch.Tensor, phi_next: torch.Tensor) -> torch.Tensor:
        return batch["uv_t"] + self.probe(phi_t.detach(), phi_next.detach(), batch["uv_t"])

    def _extra_loss(
        self, parts: dict[str, torch.Tensor], phi_t: torch.Tensor, phi_t1: torch.Tensor, batch: dict[str, torch.Tensor]
    ) -> torch.Tensor | float:
        """A subclass's further weighted term of the total (ForwInv: the inverse model); none here."""
        return 0.0

    def training_losses(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        c = self.config
        parts, phi_t, phi_next, phi_t1 = self._parts(batch)
        extra = self._extra_loss(parts, phi_t, phi_t1, batch)
        predicted = self._position(batch, phi_t, phi_next)
        mask = object_mask(batch)
        parts["position"] = position_loss(predicted, batch["uv_t1"], mask)
        parts["total"] = c.w_rec * parts["rec"] + c.w_feature * parts["feature"] + extra + c.w_fwd * parts["position"]
        return parts, {"object_forward_px": position_error_px(predicted.detach(), batch["uv_t1"], mask, c.image_size)}

    def predict_objects(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        phi_t = self.encode(batch["It"])
        return self._position(batch, phi_t, self.predict_features(phi_t, batch["u"]))
