"""KINet: keypoints (f_kp), Transporter's bottleneck (f_rec), the keypoint graph and the probabilistic IN.

    model = KINet(KINetConfig())
    out = model(It, It1, u, episode, t)    # training: out.losses["total"], out.kp_error_px, ...
    g = model.encode(images)               # planning: images (B, 3, H, W) -> Graph
    p = model.predict(g, pushes)           # one graph and M pushes (M, 4), or B graphs and B pushes
    img = model.render(It, p.xy_next)      # the frame those keypoints describe, drawn from It

Only the image losses (L_rec and the spread term on the heatmaps) train f_kp and
f_rec. The graph modules see detached keypoints and features (the paper: detector errors are not
backpropagated into the reasoning modules, nor the other way).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from kinet_manip.model import losses
from kinet_manip.model.config import KINetConfig
from kinet_manip.model.graph import Graph, NodeEncoder
from kinet_manip.model.interaction import InteractionNetwork, Prediction
from kinet_manip.model.keypoints import KeypointDetector, Keypoints, gaussian_maps
from kinet_manip.model.reconstruction import Decoder, carry, transport

LOSS_NAMES = ("total", "rec", "spread", "cover", "fwd", "rollout", "infer", "ctr")


def distinct_frames(It: torch.Tensor, It1: torch.Tensor, successor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The frames of [It; It1] (2B, 3, H, W) with each repeated one kept once, and where each of the 2B
    comes from in them (2B,). A batch of runs of consecutive pushes holds each inner frame twice: I_t+1
    of sample i is I_t of its successor (`successor`, losses.successors), when their pixels agree."""
    b = len(It)
    source = torch.arange(2 * b, device=It.device)
    has = (successor >= 0).nonzero().squeeze(1)
    same = (It1[has] == It[successor[has]]).flatten(1).all(dim=1)
    source[b + has[same]] = successor[has[same]]
    kept, index = torch.unique(source, return_inverse=True)
    return torch.cat([It, It1])[kept], index


def _transition_ids(
    b: int, device: torch.device, episode: torch.Tensor | None, t: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Each sample's episode and push index as long tensors on `device`; None: every sample its own
    episode at t = 0 (no successors, no shared frames)."""
    episode = torch.arange(b, device=device) if episode is None else episode.to(device).long()
    t = torch.zeros(b, dtype=torch.long, device=device) if t is None else t.to(device).long()
    return episode, t


@dataclass
class Output:
    losses: dict[str, torch.Tensor]
    kpt: Keypoints
    kpt1: Keypoints
    rendered: torch.Tensor  # (B, 3, H, W), the bottleneck's drawing of its target frame
    prediction: Prediction
    kp_error_px: torch.Tensor  # scalar: mean ||x^_t+1 - f_kp(I_t+1)|| in pixels


class KINet(nn.Module):
    def __init__(self, config: KINetConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.detector = KeypointDetector(c.keypoints, c.feature_channels, c.image_size, c.map_cells)
        self.reconstructor = Decoder(c.feature_channels, c.image_size, c.map_cells, c.decoder)
        self.node_encoder = NodeEncoder(c.feature_channels, c.hidden, c.node_dim, use_visual=c.visual_nodes)
        self.dynamics = InteractionNetwork(
            c.node_dim,
            c.hidden,
            probabilistic=c.probabilistic,
            push_embedding=c.push_embedding,
            push_messages=c.push_messages,
        )

    def image_parameters(self) -> list[nn.Parameter]:
        """f_kp and f_rec: what L_rec trains."""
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

    def detect_transitions(self, It: torch.Tensor, It1: torch.Tensor, successor: torch.Tensor) -> Keypoints:
        """f_kp of [It; It1] (2B), each frame detected once (distinct_frames): in a batch of runs of
        consecutive pushes, 40 frames of 64 instead of all 64."""
        frames, index = distinct_frames(It, It1, successor)
        return self.detect(frames)[index]

    def encode(self, images: torch.Tensor) -> Graph:
        return self.graph(self.detect(images))

    def predict(self, graph: Graph, pushes: torch.Tensor) -> Prediction:
        """Next graphs for pushes (M, 4) normalised: one graph serves every push (batched candidate
        evaluation, its messages computed once); otherwise the batch sizes must agree."""
        if graph.xy.shape[0] != pushes.shape[0] and graph.xy.shape[0] != 1:
            raise ValueError(f"{graph.xy.shape[0]} graphs for {pushes.shape[0]} pushes")
        return self.dynamics(graph, pushes)

    def maps(self, xy: torch.Tensor) -> torch.Tensor:
        """The Gaussian maps (B, K, h, w) of keypoints on the feature grid."""
        size = self.config.map_cells
        return gaussian_maps(xy, size, size, self.config.sigma, self.config.image_size)

    def render(self, reference: torch.Tensor, xy: torch.Tensor, reference_kp: Keypoints | None = None) -> torch.Tensor:
        """The frame whose keypoints are `xy` (B, K, 2), drawn from reference frames (B or 1, 3, H, W)
        by carrying each keypoint's reference features to its new place (reconstruction.carry)."""
        kp = reference_kp if reference_kp is not None else self.detect(reference)
        if kp.xy.shape[0] == 1 and xy.shape[0] > 1:
            kp = kp.expand(xy.shape[0])
        return self.reconstructor(carry(kp.features, kp.xy, xy, self.config.sigma, self.config.image_size))

    def draw(self, source: Keypoints, target: Keypoints) -> torch.Tensor:
        """The training bottleneck's drawing of the target frame (reconstruction.transport)."""
        return self.reconstructor(
            transport(source.features, target.features, self.maps(source.xy), self.maps(target.xy))
        )

    def to_pixels(self, normalised: torch.Tensor) -> torch.Tensor:
        return (normalised + 1.0) * (self.config.image_size - 1) / 2.0

    # --- training --------------------------------------------------------------------------------
    def forward(
        self,
        It: torch.Tensor,
        It1: torch.Tensor,
        u: torch.Tensor,
        episode: torch.Tensor | None = None,
        t: torch.Tensor | None = None,
    ) -> Output:
        """Images (B, 3, H, W) in [0, 1], pushes u (B, 4) normalised, and which episode and push index
        each sample is (B,) (None: every sample its own episode at t = 0); returns losses and outputs.
        L_rec draws I_t+1 from I_t (Transporter's pairs: only what the push moved differs). L_ctr takes
        its negatives from the batch's other frames (config.negatives); L_rollout feeds predictions
        back along the transitions of one episode that follow each other in the batch."""
        c = self.config
        b = It.shape[0]
        episode, t = _transition_ids(b, It.device, episode, t)
        successor = losses.successors(episode, t)
        both = self.detect_transitions(It, It1, successor)
        kpt, kpt1 = both[:b], both[b:]
        rendered = self.draw(kpt, kpt1)
        zero = It.new_zeros(())
        parts = {
            "rec": losses.reconstruction(It1, rendered),
            "spread": losses.spread(both.spread, c.sigma),
            "cover": (
                losses.cover(losses.change_map(It, It1, c.map_cells), torch.cat([kpt.xy, kpt1.xy], dim=1), c.image_size)
                if c.w_cover
                else zero
            ),
        }
        # The graph in float32 whatever precision the image part ran in (the trainer's --precision):
        # keypoint moves of a tenth of a pixel are what L_fwd and the planner's scores are made of.
        with torch.autocast(It.device.type, enabled=False):
            graph = self.graph(kpt)
            prediction = self.dynamics(graph, u)
            if c.contrastive:
                positive, allowed = losses.candidates(episode, t, c.negatives)
                ctr = losses.contrastive(
                    prediction.nodes_next, self.graph(both).nodes, positive, allowed, c.temperature
                )
            parts.update(
                {
                    "fwd": losses.forward_error(prediction.xy_next, kpt1.xy),
                    "rollout": self.rollout_error(graph, prediction, u, kpt1.xy.detach(), successor),
                    "infer": prediction.kl,
                    "ctr": ctr if c.contrastive else zero,
                }
            )
        weights = {
            "rec": c.w_rec,
            "spread": c.w_spread,
            "cover": c.w_cover,
            "fwd": c.w_fwd,
            "rollout": c.w_rollout,
            "infer": c.w_infer,
            "ctr": c.w_ctr,
        }
        parts["total"] = sum(weights[k] * v for k, v in parts.items())
        error = (self.to_pixels(prediction.xy_next) - self.to_pixels(kpt1.xy.detach())).norm(dim=-1).mean().detach()
        return Output(parts, kpt, kpt1, rendered, prediction, error)

    def rollout_error(
        self, graph: Graph, prediction: Prediction, u: torch.Tensor, target_xy: torch.Tensor, successor: torch.Tensor
    ) -> torch.Tensor:
        """L_rollout: from each sample, its prediction fed back (node_encoder on the predicted positions
        and the start frame's features, as the planner rolls a sequence) through the pushes of the
        transitions that follow it in the batch; the mean over steps 2, 3, ... of each step's
        forward error against the detected keypoints. Zero when no sample has a successor."""
        terms = []
        index = torch.arange(len(successor), device=successor.device)
        xy, visual = prediction.xy_next, graph.visual
        while True:
            keep = successor[index] >= 0
            if not bool(keep.any()):
                break
            index, xy, visual = successor[index[keep]], xy[keep], visual[keep]
            xy = self.dynamics(self.node_encoder(xy, visual), u[index]).xy_next
            terms.append(losses.forward_error(xy, target_xy[index]))
        return torch.stack(terms).mean() if terms else u.new_zeros(())

    def training_losses(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
        """The trainer's entry point, shared with the baselines: losses and the keypoint forward error."""
        out = self(batch["It"], batch["It1"], batch["u"], batch.get("episode"), batch.get("t"))
        return out.losses, {"kp_forward_px": float(out.kp_error_px)}

    def autoencoder_step(
        self,
        source: torch.Tensor,
        target: torch.Tensor,
        episode: torch.Tensor | None = None,
        t: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The keypoint autoencoder alone (f_kp on each distinct frame, the bottleneck, the decoder): the
        cost reference of bench/train_throughput.py. episode and t as in forward."""
        b = source.shape[0]
        episode, t = _transition_ids(b, source.device, episode, t)
        both = self.detect_transitions(source, target, losses.successors(episode, t))
        return losses.reconstruction(target, self.draw(both[:b], both[b:]))
