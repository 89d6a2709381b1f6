"""IN: an Interaction Network on ground-truth object states (Battaglia et al. 2016).

    node n_i = f_node([x_i, v_i])     x_i: object i's position at t, v_i = x_i(t) - x_i(t-1) (zero at
                                      t = 0), both in normalised image coordinates of the camera
    edges, messages, action and first-order state decoder: KINet's InteractionNetwork, deterministic
    (every edge weight 1), so IN differs from KINet only in where its nodes come from.

Objects rest at push boundaries, so v is the last push's displacement. Built for one object count:
the trainer refuses data whose count varies.
"""

from __future__ import annotations

import torch

from kinet_manip.model.baselines.common import BaselineModel, object_mask, position_error_px, position_loss
from kinet_manip.model.config import BaselineConfig
from kinet_manip.model.graph import Graph, edge_features, mlp
from kinet_manip.model.interaction import InteractionNetwork


class StateIN(BaselineModel):
    fixed_objects = True

    def __init__(self, config: BaselineConfig) -> None:
        super().__init__(config)
        self.node_encoder = mlp([self.node_inputs(), config.hidden, config.node_dim])
        self.dynamics = InteractionNetwork(config.node_dim, config.hidden, probabilistic=False)

    def node_inputs(self) -> int:
        return 4

    def node_features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, N, node_inputs()): what each object node is built from."""
        return torch.cat([batch["uv_t"], batch["uv_t"] - batch["uv_prev"]], dim=-1)

    def graph(self, batch: dict[str, torch.Tensor]) -> Graph:
        xy = batch["uv_t"]
        features = self.node_features(batch)
        return Graph(xy, features, self.node_encoder(features), edge_features(xy))

    def predict_objects(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.dynamics(self.graph(batch), batch["u"]).xy_next

    def training_losses(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        predicted = self.predict_objects(batch)
        mask = object_mask(batch)
        position = position_loss(predicted, batch["uv_t1"], mask)
        parts = {"position": position, "total": self.config.w_fwd * position}
        return parts, {
            "object_forward_px": position_error_px(predicted.detach(), batch["uv_t1"], mask, self.config.image_size)
        }
