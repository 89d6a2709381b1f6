"""Scores image-space pushes with a baseline model, for one-step MPC "directly on the distance to the
goal" (paper section 5.2):

    forw, forwinv   minus the mean squared distance of the predicted feature map to the goal image's
    in, visin       minus the mean distance of the predicted object positions to the goal positions

The baselines have no keypoints, so candidates are anchored at the objects' true image positions
(`ObjectView`, from the simulator): a help KINet's GraphMPC does without, which makes the comparison
conservative for KINet. in and visin read the same true positions as their input, as in training.
Only one-step scoring exists: visin would need a predicted image to roll a second step.
"""

from __future__ import annotations

import numpy as np
import torch

from kinet_manip.data.coords import normalised_to_pixels, pixels_to_normalised
from kinet_manip.errors import ConfigError
from kinet_manip.model.baselines import BaselineModel, Forw
from kinet_manip.planning.scoring import image_tensor


class ObjectView:
    """The objects' true pixel positions (N, 2) in one camera: now (`current()`) and in the goal scene."""

    def __init__(self, world, camera: str, goal_poses: np.ndarray) -> None:
        self.world, self.camera = world, camera
        self.goal_px = self.pixels(goal_poses)

    def pixels(self, poses: np.ndarray) -> np.ndarray:
        return self.world.cameras[self.camera].project(np.asarray(poses, dtype=float)[:, :3])

    def current(self) -> np.ndarray:
        return self.pixels(self.world.object_poses())


class ObjectScorer:
    """GraphScorer's interface (encode, keypoints_px, present, score, score_sequences, predicted_keypoints, goal)
    for a baseline; its "keypoints" are the objects' true pixel positions."""

    def __init__(self, model: BaselineModel, goal_image: np.ndarray, objects: ObjectView) -> None:
        self.model = model.eval()
        self.device = next(model.parameters()).device
        self.size = model.config.image_size
        self.objects = objects
        self._previous: np.ndarray | None = None
        self.goal = self._state(goal_image, objects.goal_px, objects.goal_px)

    def _norm(self, px: np.ndarray) -> torch.Tensor:
        return (
            torch.from_numpy(pixels_to_normalised(np.asarray(px, dtype=float), self.size, self.size))
            .float()
            .to(self.device)
        )

    @torch.no_grad()
    def _state(self, image: np.ndarray, px: np.ndarray, previous_px: np.ndarray) -> dict:
        state = {
            "It": image_tensor(image, self.device),
            "uv_t": self._norm(px)[None],
            "uv_prev": self._norm(previous_px)[None],
            "px": np.asarray(px, dtype=float),
        }
        if isinstance(self.model, Forw):
            state["features"] = self.model.encode(state["It"])
        return state

    def encode(self, image: np.ndarray) -> dict:
        """The observation `image` and the objects' positions now (velocity: since the last call)."""
        px = self.objects.current()
        state = self._state(image, px, px if self._previous is None else self._previous)
        self._previous = px
        return state

    def keypoints_px(self, state: dict) -> np.ndarray:
        return state["px"]

    def present(self, state: dict) -> np.ndarray:
        """(N,) bool: every object counts (its position is the simulator's)."""
        return np.ones(len(state["px"]), dtype=bool)

    def _batch(self, state: dict, pushes_px: np.ndarray) -> dict:
        m = len(pushes_px)
        u = (
            torch.from_numpy(pixels_to_normalised(np.asarray(pushes_px, dtype=float), self.size, self.size))
            .float()
            .to(self.device)
        )
        return {
            "It": state["It"].expand(m, -1, -1, -1),
            "uv_t": state["uv_t"].expand(m, -1, -1),
            "uv_prev": state["uv_prev"].expand(m, -1, -1),
            "u": u,
        }

    @torch.no_grad()
    def score(self, state: dict, pushes_px: np.ndarray) -> np.ndarray:
        """(M,) scores (higher is closer to the goal) of one-step pushes (M, 4) pixels, in one batch."""
        pushes_px = np.asarray(pushes_px, dtype=float)
        if isinstance(self.model, Forw):
            predicted = self.model.predict_features(state["features"], self._batch(state, pushes_px)["u"])
            return -self.model.feature_distance(predicted, self.goal["features"]).cpu().numpy()
        predicted = self.model.predict_objects(self._batch(state, pushes_px))
        return -(predicted - self.goal["uv_t"]).norm(dim=-1).mean(dim=-1).cpu().numpy()

    def score_sequences(self, state: dict, sequences_px: np.ndarray) -> np.ndarray:
        if sequences_px.shape[1] != 1:
            raise ConfigError(
                f"the {self.model.config.model!r} baseline plans one step at a time; use planner graphmpc (or random)"
            )
        return self.score(state, sequences_px[:, 0])[:, None]

    @torch.no_grad()
    def predicted_keypoints(self, state: dict, push_px: np.ndarray) -> np.ndarray:
        """(N, 2) pixels: where the model expects the objects after one push (4,) pixels."""
        predicted = self.model.predict_objects(self._batch(state, np.asarray(push_px, dtype=float)[None]))
        return normalised_to_pixels(predicted[0].cpu().numpy(), self.size, self.size)


def scorer_for(model, goal_image: np.ndarray, score: str, objects: ObjectView | None, free_space=None):
    """GraphScorer for KINet (with the bare table's FreeSpace, if given), ObjectScorer for a baseline
    (which needs the simulator's ObjectView)."""
    from kinet_manip.planning.scoring import GraphScorer

    if isinstance(model, BaselineModel):
        if objects is None:
            raise ConfigError(
                f"the {model.config.model!r} baseline plans from the objects' true positions: pass an ObjectView"
            )
        return ObjectScorer(model, goal_image, objects)
    return GraphScorer(model, goal_image, score, free_space)
