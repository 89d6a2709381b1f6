"""KINet: keypoints (f_kp), reconstruction (f_rec), the keypoint graph and the probabilistic IN.

    model = KINet(ModelConfig())
    out = model(I0, It, It1, u)            # training: out.losses["total"], out.kp_error_px, ...
    g = model.encode(images)               # planning: images (B, 3, H, W) -> Graph
    p = model.predict(g, pushes)           # one graph and M pushes (M, 4), or B graphs and B pushes
    img = model.render(I0, p.xy_next)      # the frame those keypoints describe, drawn from I0

Only L_rec and the two detector regularisers train f_kp and f_rec. The graph modules see detached
keypoints and features (DESIGN.md section 6: detector errors are not backpropagated into the reasoning
modules, nor the other way).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from kinet_manip.config import ModelConfig
from kinet_manip.model import losses
from kinet_manip.model.graph import Graph, NodeEncoder
from kinet_manip.model.interaction import InteractionNetwork, Prediction
from kinet_manip.model.keypoints import KeypointDetector, Keypoints
from kinet_manip.model.reconstruction import Reconstructor

LOSS_NAMES = ("total", "rec", "fwd", "infer", "ctr", "concentration", "separation")


@dataclass
class Output:
    losses: dict[str, torch.Tensor]
    kp0: Keypoints
    kpt: Keypoints
    kpt1: Keypoints
    rendered: torch.Tensor  # (B, 3, H, W), I^_t from I0 and the keypoints of I0 and It
    prediction: Prediction
    kp_error_px: torch.Tensor  # scalar: mean ||x^_t+1 - f_kp(I_t+1)|| in pixels


class KINet(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.detector = KeypointDetector(c.keypoints, c.channels, c.image_size, c.competition, c.competition_strength,
                                          c.fine_heatmaps)
        self.reconstructor = Reconstructor(c.keypoints, c.channels, c.image_size, c.sigma, c.appearance, c.bounded_residual)
        self.node_encoder = NodeEncoder(c.channels[2], c.hidden, c.node_dim)
        self.dynamics = InteractionNetwork(c.node_dim, c.hidden, probabilistic=c.probabilistic)

    def image_parameters(self) -> list[nn.Parameter]:
        """f_kp and f_rec: what L_rec and the detector regularisers train."""
        return [*self.detector.parameters(), *self.reconstructor.parameters()]

    def graph_parameters(self) -> list[nn.Parameter]:
        """The node encoder and the interaction network: what L_fwd, L_infer and L_ctr train."""
        return [*self.node_encoder.parameters(), *self.dynamics.parameters()]

    # --- the planning and evaluation API -------------------------------------------------------
    def detect(self, images: torch.Tensor) -> Keypoints:
        return self.detector(images)

    def graph(self, kp: Keypoints) -> Graph:
        """G from detected keypoints, cut off from the detector's gradients."""
        return self.node_encoder(kp.xy.detach(), kp.pooled().detach())

    def encode(self, images: torch.Tensor) -> Graph:
        return self.graph(self.detect(images))

    def predict(self, graph: Graph, pushes: torch.Tensor) -> Prediction:
        """Next graphs for pushes (M, 4) normalised: one graph is repeated for every push (batched
        candidate evaluation); otherwise the batch sizes must agree."""
        if graph.xy.shape[0] == 1 and pushes.shape[0] > 1:
            graph = graph.repeat(pushes.shape[0])
        if graph.xy.shape[0] != pushes.shape[0]:
            raise ValueError(f"{graph.xy.shape[0]} graphs for {pushes.shape[0]} pushes")
        return self.dynamics(graph, pushes)

    def render(self, reference: torch.Tensor, xy: torch.Tensor, reference_kp: Keypoints | None = None) -> torch.Tensor:
        """The frame whose keypoints are `xy` (B, K, 2), drawn from reference frames (B or 1, 3, H, W)."""
        kp = reference_kp if reference_kp is not None else self.detect(reference)
        if reference.shape[0] == 1 and xy.shape[0] > 1:
            n = xy.shape[0]
            reference = reference.expand(n, -1, -1, -1)
            kp = Keypoints(kp.xy.expand(n, -1, -1), kp.heatmaps.expand(n, -1, -1, -1), kp.features.expand(n, -1, -1, -1),
                           [s.expand(n, -1, -1, -1) for s in kp.skips])
        return self.reconstructor(reference, kp.features, kp.skips, kp.xy, xy, kp.pooled())

    def to_pixels(self, normalised: torch.Tensor) -> torch.Tensor:
        return (normalised + 1.0) * (self.config.image_size - 1) / 2.0

    # --- training --------------------------------------------------------------------------------
    def forward(self, I0: torch.Tensor, It: torch.Tensor, It1: torch.Tensor, u: torch.Tensor) -> Output:
        """Images (B, 3, H, W) in [0, 1] and pushes u (B, 4) normalised; returns losses and outputs."""
        c = self.config
        b = I0.shape[0]
        both = self.detect(torch.cat([I0, It], dim=0))
        kp0 = Keypoints(both.xy[:b], both.heatmaps[:b], both.features[:b], [s[:b] for s in both.skips])
        kpt = Keypoints(both.xy[b:], both.heatmaps[b:], both.features[b:], [s[b:] for s in both.skips])
        with torch.no_grad():
            kpt1 = self.detect(It1)
        rendered = self.reconstructor(I0, kp0.features, kp0.skips, kp0.xy, kpt.xy, kp0.pooled())
        prediction = self.dynamics(self.graph(kpt), u)
        zero = I0.new_zeros(())
        parts = {
            "rec": losses.reconstruction(It, rendered),
            "fwd": losses.forward_error(prediction.xy_next, kpt1.xy),
            "infer": prediction.kl,
            "ctr": losses.contrastive(prediction.nodes_next, self.graph(kpt1).nodes, c.temperature) if c.contrastive and b > 1 else zero,
            "concentration": losses.concentration(both.heatmaps, both.xy, c.image_size),
            "separation": losses.separation(both.xy, c.separation_width),
        }
        weights = {"rec": c.w_rec, "fwd": c.w_fwd, "infer": c.w_infer, "ctr": c.w_ctr,
                   "concentration": c.w_concentration, "separation": c.w_separation}
        parts["total"] = sum(weights[k] * v for k, v in parts.items())
        error = (self.to_pixels(prediction.xy_next) - self.to_pixels(kpt1.xy)).norm(dim=-1).mean().detach()
        return Output(parts, kp0, kpt, kpt1, rendered, prediction, error)

    def training_losses(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        """The trainer's entry point, shared with the baselines: losses and the keypoint forward error."""
        out = self(batch["I0"], batch["It"], batch["It1"], batch["u"])
        return out.losses, {"kp_forward_px": float(out.kp_error_px)}

    def autoencoder_step(self, I0: torch.Tensor, It: torch.Tensor) -> torch.Tensor:
        """The keypoint autoencoder alone (f_kp on I0 and It, f_rec): the cost reference of the benchmark."""
        b = I0.shape[0]
        both = self.detect(torch.cat([I0, It], dim=0))
        kp0 = Keypoints(both.xy[:b], both.heatmaps[:b], both.features[:b], [s[:b] for s in both.skips])
        rendered = self.reconstructor(I0, kp0.features, kp0.skips, kp0.xy, both.xy[b:], kp0.pooled())
        return losses.reconstruction(It, rendered) + self.config.w_concentration * losses.concentration(
            both.heatmaps, both.xy, self.config.image_size
        ) + self.config.w_separation * losses.separation(both.xy, self.config.separation_width)
