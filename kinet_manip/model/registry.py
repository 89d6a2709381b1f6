"""One constructor for every model `train --model` knows: the KINet variants and the baselines."""

from __future__ import annotations

from torch import nn

from kinet_manip.model.baselines import BASELINES
from kinet_manip.model.config import ModelConfig
from kinet_manip.model.kinet import KINet


def build_model(config: ModelConfig) -> nn.Module:
    """KINet for the kinet variants, else the baseline of that name."""
    return BASELINES[config.model](config) if config.baseline else KINet(config)
