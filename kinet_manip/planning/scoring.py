"""Scores image-space pushes with a trained KINet: predicted graphs against the goal graph.

The planner ranks pushes by how close the graph it predicts comes to the goal's: by S(G^, G_goal),
the similarity the contrastive loss trains (model/losses.graph_similarity), or by the distance of
corresponding keypoints. Both compare keypoint k with the goal keypoint it is matched to: an
assignment (Hungarian, on appearance and position; the keypoint score also on the colour each
keypoint sits on) between the current keypoints and the goal's, since nothing makes the detector
give an object the same index in two images. Every candidate of a step is predicted in one batched
forward pass; sequences roll the prediction forward, re-encoding each predicted node from its
predicted position and the current visual feature.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch.nn import functional as F

from kinet_manip.data.coords import normalised_to_pixels, pixels_to_normalised
from kinet_manip.errors import ConfigError
from kinet_manip.model.graph import Graph
from kinet_manip.model.kinet import KINet
from kinet_manip.model.losses import graph_similarity
from kinet_manip.planning.config import PLAN_SCORES
from kinet_manip.planning.free_space import FreeSpace

# The matching's cost per unit of normalised distance, beside a cosine distance in [0, 2]: appearance
# decides, position breaks ties (research/goal_matching.py).
POSITION_WEIGHT = 0.02
# ... and per unit of RGB distance (in [0, 1] per channel) between the colours the two keypoints sit on
# (FreeSpace.colours): the pooled features of shapes the model never saw do not tell objects apart, their
# colour does (research/score_anatomy.py).
COLOUR_WEIGHT = 1.0


def _assign(
    graph: Graph, goal: Graph, rows: np.ndarray, columns: np.ndarray, extra: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The assignment between keypoints `rows` of `graph` and `columns` of `goal` (one graph each) that
    minimises the summed cosine distance of the pooled features plus POSITION_WEIGHT times the position
    distance (normalised units), plus `extra` (len(rows), len(columns)) when given; returns the paired
    (rows, columns)."""
    visual = 1.0 - F.normalize(graph.visual[0, rows], dim=-1) @ F.normalize(goal.visual[0, columns], dim=-1).T
    distance = torch.cdist(graph.xy[0, rows], goal.xy[0, columns])
    cost = (visual + POSITION_WEIGHT * distance).cpu().numpy()
    r, c = linear_sum_assignment(cost if extra is None else cost + extra)
    return rows[r], columns[c]


def match(graph: Graph, goal: Graph) -> np.ndarray:
    """(K,) the goal keypoint matched to each keypoint of `graph` (one graph each), by `_assign`'s cost,
    so that appearance decides and position breaks ties between look-alikes."""
    every = np.arange(graph.xy.shape[1])
    return _assign(graph, goal, every, np.arange(goal.xy.shape[1]))[1]


def pairs(
    graph: Graph,
    goal: Graph,
    present: np.ndarray,
    goal_present: np.ndarray,
    colours: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns): keypoint rows[i] of `graph` is paired with goal keypoint columns[i], by `match`'s
    cost plus, given `colours` ((K, 3) for the graph's keypoints and the goal's), the distance of the
    colours they sit on, among the keypoints that lie on something the image shows (`present`, (K,) bool,
    and `goal_present` in the goal image). Spare keypoints, on bare table, are left out: nothing a push
    does moves them, and a planner that chases one stalls. With none present on a side, all keypoints pair."""
    rows, columns = np.flatnonzero(present), np.flatnonzero(goal_present)
    if not len(rows) or not len(columns):
        rows, columns = np.arange(graph.xy.shape[1]), np.arange(goal.xy.shape[1])
    extra = None
    if colours is not None:
        here, there = colours
        extra = COLOUR_WEIGHT * np.linalg.norm(here[rows][:, None] - there[columns][None], axis=-1)
    return _assign(graph, goal, rows, columns, extra)


def _at_least(xy: torch.Tensor, xy_next: torch.Tensor, knocks: torch.Tensor) -> torch.Tensor:
    """(M, K, 2) the predicted keypoints `xy_next`, each moved by `knocks` (M, K, 2) from `xy` (1, K, 2)
    instead where that knock is longer than the predicted displacement."""
    longer = knocks.norm(dim=-1) > (xy_next - xy).norm(dim=-1)
    return torch.where(longer[..., None], xy + knocks, xy_next)


def image_tensor(image: np.ndarray, device: torch.device) -> torch.Tensor:
    """(H, W, 3) uint8 to (1, 3, H, W) float in [0, 1]; a read-only image (one decoded from MCAP) is copied."""
    pixels = torch.from_numpy(np.require(image, requirements=("C", "W")))
    return pixels.permute(2, 0, 1)[None].float().div(255).to(device)


class GraphScorer:
    """A model and a goal: encodes observations and scores candidate pushes (higher is closer).

    score "graph" (config.PLAN_SCORES): S(G^, G_goal), the paper's similarity of node embeddings, which
    the contrastive loss trains to tell a graph from the other time steps of its episode. "keypoints":
    minus the mean distance between each predicted keypoint and its matched goal keypoint
    (normalised units). Either way the goal's keypoints are matched to the current ones (`match`).
    free_space: the bare table (planning/free_space.py); with it, `encode` also records which keypoints
    of the image lie on something it shows, and the keypoint score pairs only those (`pairs`)."""

    def __init__(
        self, model: KINet, goal_image: np.ndarray, score: str = "keypoints", free_space: FreeSpace | None = None
    ) -> None:
        if score not in PLAN_SCORES:
            raise ConfigError(f"score must be one of {', '.join(PLAN_SCORES)}, got {score!r}")
        self.score_kind = score
        self.model = model.eval()
        self.device = next(model.parameters()).device
        self.size = model.config.image_size
        self.free_space = free_space
        self._present: tuple[Graph, np.ndarray, np.ndarray] | None = None
        self.goal = self.encode(goal_image)
        self.goal_present = self.present(self.goal)
        self.goal_colours = self.colours(self.goal)

    @torch.no_grad()
    def encode(self, image: np.ndarray) -> Graph:
        graph = self.model.encode(image_tensor(image, self.device))
        if self.free_space is not None:
            px = self.keypoints_px(graph)
            self._present = (graph, self.free_space.on_objects(image, px), self.free_space.colours(image, px))
        return graph

    def present(self, graph: Graph) -> np.ndarray:
        """(K,) bool: which keypoints of a graph this scorer encoded lie on something its image shows
        (all of them without a FreeSpace, or for a graph it did not encode last)."""
        if self._present is not None and self._present[0] is graph:
            return self._present[1]
        return np.ones(graph.xy.shape[1], dtype=bool)

    def colours(self, graph: Graph) -> np.ndarray | None:
        """(K, 3) the colours a graph's keypoints sit on (FreeSpace.colours), for the graph this scorer
        encoded last; None without a FreeSpace or for another graph."""
        if self._present is not None and self._present[0] is graph:
            return self._present[2]
        return None

    def _pairs(self, graph: Graph) -> tuple[torch.Tensor, torch.Tensor]:
        here, there = self.colours(graph), self.goal_colours
        colours = (here, there) if here is not None and there is not None else None
        rows, columns = pairs(graph, self.goal, self.present(graph), self.goal_present, colours)
        return torch.from_numpy(rows).to(self.device), torch.from_numpy(columns).to(self.device)

    def keypoints_px(self, graph: Graph) -> np.ndarray:
        """(K, 2) pixels of a single graph's keypoints."""
        return normalised_to_pixels(graph.xy[0].cpu().numpy(), self.size, self.size)

    def _pushes(self, pushes_px: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(pixels_to_normalised(pushes_px, self.size, self.size)).float().to(self.device)

    @torch.no_grad()
    def goal_distance(self, graph: Graph) -> float:
        """How far one observed graph is from the goal's: the mean distance (normalised units) of its
        keypoints to the goal keypoints they are paired with (`pairs`); 0 when it is the goal."""
        rows, columns = self._pairs(graph)
        return float((graph.xy[0, rows] - self.goal.xy[0, columns]).norm(dim=-1).mean())

    @torch.no_grad()
    def score(self, graph: Graph, pushes_px: np.ndarray, knocks_px: np.ndarray | None = None) -> np.ndarray:
        """(M,) scores of one-step pushes (M, 4) pixels from `graph`, in one batch; knocks_px (M, K, 2): a
        least displacement of each keypoint under each push (planning/knocks.py), where the model
        predicts less."""
        return self.score_sequences(graph, np.asarray(pushes_px, dtype=float)[:, None, :], knocks_px)[:, 0]

    @torch.no_grad()
    def score_sequences(
        self, graph: Graph, sequences_px: np.ndarray, knocks_px: np.ndarray | None = None
    ) -> np.ndarray:
        """(M, H) scores of push sequences (M, H, 4) pixels from one graph: column h scores the graph
        after push h against the goal: the keypoint score over the pairs of `pairs`, S over every
        keypoint and the goal keypoint matched to it. knocks_px (M, K, 2): each keypoint moves at least
        that far under the first push (`_at_least`; the keypoint score)."""
        if graph.xy.shape[0] != 1:
            raise ValueError(f"score_sequences takes one graph, got {graph.xy.shape[0]}")
        if self.score_kind == "keypoints":
            rows, paired = self._pairs(graph)
            goal_xy = self.goal.xy[:, paired]
        else:
            goal_nodes = self.goal.nodes[:, torch.from_numpy(match(graph, self.goal)).to(self.device)]
        m, horizon, _ = sequences_px.shape
        pushes = self._pushes(sequences_px.reshape(m * horizon, 4)).view(m, horizon, 4)
        floor = None  # the first push's knocks in normalised units (a pixel is 2 / (size - 1) of them)
        if knocks_px is not None:
            floor = torch.from_numpy(np.asarray(knocks_px) * 2.0 / (self.size - 1)).float().to(self.device)
        current = graph  # one graph for the first push of every sequence: its messages computed once
        scores = []
        for h in range(horizon):
            prediction = self.model.predict(current, pushes[:, h])
            xy_next = prediction.xy_next
            if h == 0 and floor is not None:
                xy_next = _at_least(current.xy, xy_next, floor)
            if self.score_kind == "keypoints":
                scores.append(-(xy_next[:, rows] - goal_xy).norm(dim=-1).mean(dim=-1))
            else:
                scores.append(graph_similarity(prediction.nodes_next, goal_nodes, self.model.config.temperature)[:, 0])
            if h + 1 < horizon:
                current = self.model.node_encoder(prediction.xy_next, graph.visual.expand(m, *graph.visual.shape[1:]))
        return torch.stack(scores, dim=1).cpu().numpy()

    @torch.no_grad()
    def predicted_keypoints(self, graph: Graph, push_px: np.ndarray) -> np.ndarray:
        """(K, 2) pixels: where the model expects the keypoints after one push (4,) pixels."""
        prediction = self.model.predict(graph, self._pushes(np.asarray(push_px, dtype=float)[None]))
        return normalised_to_pixels(prediction.xy_next[0].cpu().numpy(), self.size, self.size)
