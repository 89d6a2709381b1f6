"""VisIN: the Interaction Network on visual features of fixed-size crops centred on ground-truth object
positions, plus those positions (Watters et al. 2017; Ye et al. 2020).

    node n_i = f_node([CNN(crop of I_t around x_i), x_i])       crop: crop_px square, BaselineConfig

Everything after the nodes is IN's (state_in.py). Built for one object count.
"""

from __future__ import annotations

import torch
from torch import nn

from kinet_manip.model.baselines.common import conv, crops
from kinet_manip.model.baselines.state_in import StateIN
from kinet_manip.model.config import BaselineConfig


class VisIN(StateIN):
    def __init__(self, config: BaselineConfig) -> None:
        c1, c2, c3 = config.channels
        self._visual = c3
        super().__init__(config)
        self.crop_encoder = nn.Sequential(
            conv(3, c1, stride=2), conv(c1, c2, stride=2), conv(c2, c3, stride=2), nn.AdaptiveAvgPool2d(1), nn.Flatten()
        )

    def node_inputs(self) -> int:
        return self._visual + 2

    def image_parameters(self) -> list[nn.Parameter]:
        return list(self.crop_encoder.parameters())

    def node_features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        xy = batch["uv_t"]
        b, n, _ = xy.shape
        patches = crops(batch["It"] - 0.5, xy, self.config.crop_px, self.config.image_size)
        return torch.cat([self.crop_encoder(patches).view(b, n, -1), xy], dim=-1)
