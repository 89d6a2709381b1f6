"""ForwInv: Forw plus an inverse model trained jointly (Agrawal et al. 2016): from the features of I_t
and I_t+1 it recovers the push, which keeps the features about what the push changed.

    u^ = G(E(I_t), E(I_t+1))           L_inverse = ||u^ - u||^2 (normalised image coordinates)
"""

from __future__ import annotations

import torch
from torch import nn

from kinet_manip.model.baselines.common import conv
from kinet_manip.model.baselines.forw import Forw
from kinet_manip.model.config import BaselineConfig
from kinet_manip.model.graph import mlp


class InverseModel(nn.Module):
    """(B, C, h, w) twice -> (B, 4): the push that turned one feature map into the other."""

    def __init__(self, channels: int, hidden: int, image_size: int) -> None:
        super().__init__()
        cells = image_size // 8
        self.conv = nn.Sequential(conv(2 * channels, channels, stride=2), conv(channels, 16))
        self.head = mlp([16 * cells * cells, hidden, 4])

    def forward(self, phi_t: torch.Tensor, phi_t1: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(torch.cat([phi_t, phi_t1], dim=1)).flatten(1))


class ForwInv(Forw):
    def __init__(self, config: BaselineConfig) -> None:
        super().__init__(config)
        self.inverse = InverseModel(config.channels[2], config.hidden, config.image_size)

    def image_parameters(self) -> list[nn.Parameter]:
        return [*super().image_parameters(), *self.inverse.parameters()]

    def _extra_loss(
        self, parts: dict[str, torch.Tensor], phi_t: torch.Tensor, phi_t1: torch.Tensor, batch: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        parts["inverse"] = ((self.inverse(phi_t, phi_t1) - batch["u"]) ** 2).sum(-1).mean()
        return self.config.w_inverse * parts["inverse"]
