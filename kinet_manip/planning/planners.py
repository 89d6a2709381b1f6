"""The planners: GraphMPC (the paper's one-step search), CEM over push sequences, random, oracle.

Every planner draws its candidates from the same PushSampler, anchored at the model's keypoints of
the current image, and returns them ranked best first: the closed loop executes the first one the
arm can do (a push the primitive rejects, e.g. one landing on an object, falls to the next).

    planner = make_planner("graphmpc", model, goal_image, PlannerSettings(candidates=256))
    decision = planner.decide(image, rng)       # decision.candidates[0] is the push to try first
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kinet_manip.planning.config import PLANNER_NAMES
from kinet_manip.errors import ConfigError, PushRejected
from kinet_manip.learn.metrics import goal_distances
from kinet_manip.model.kinet import KINet
from kinet_manip.planning.candidates import PushSampler
from kinet_manip.planning.object_scoring import ObjectView, scorer_for


@dataclass(frozen=True)
class PlannerSettings:
    """candidates: pushes scored per decision (CEM: its population); the oracle simulates each one,
    so it defaults to fewer. score: how the model planners compare a predicted graph with the goal's
    (config.PLAN_SCORES). horizon, iterations, elite_fraction: CEM's search (horizon 1 is one-step)."""

    candidates: int = 256
    score: str = "keypoints"
    horizon: int = 3
    iterations: int = 3
    elite_fraction: float = 0.1
    sampler: PushSampler = field(default_factory=PushSampler)

    def __post_init__(self) -> None:
        for name in ("candidates", "horizon", "iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if not 0.0 < self.elite_fraction <= 1.0:
            raise ConfigError(f"elite_fraction must be in (0, 1], got {self.elite_fraction!r}")


@dataclass
class Decision:
    """One planning step. Pixels are (u, v) of the planning camera; scores: higher is better."""

    candidates: np.ndarray  # (M, 4) pushes, best first
    scores: np.ndarray  # (M,) their scores (oracle: minus the mean object distance to goal, m)
    keypoints: np.ndarray  # (K, 2) the model's keypoints of the current image
    goal_keypoints: np.ndarray  # (K, 2) and of the goal image
    predicted: np.ndarray  # (K, 2) the model's keypoints after the best candidate
    seconds: float = 0.0
    history: list[float] = field(default_factory=list)  # CEM: mean elite score per iteration


def _ranked(candidates: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(-scores, kind="stable")
    return candidates[order], scores[order]


class Planner:
    """Base: holds the model's view of the goal and the shared sampler."""

    name = "base"

    def __init__(self, model: KINet, goal_image: np.ndarray, settings: PlannerSettings,
                 valid: Callable[[np.ndarray], np.ndarray] | None = None, objects: ObjectView | None = None) -> None:
        self.settings = settings
        self.valid = valid
        self.scorer = scorer_for(model, goal_image, settings.score, objects)
        self.goal_keypoints = self.scorer.keypoints_px(self.scorer.goal)

    def decide(self, image: np.ndarray, rng: np.random.Generator) -> Decision:
        t0 = time.perf_counter()
        graph = self.scorer.encode(image)
        keypoints = self.scorer.keypoints_px(graph)
        candidates = self.settings.sampler.sample(rng, keypoints, self.settings.candidates, self.valid)
        candidates, scores, history = self._rank(graph, candidates, rng)
        predicted = self.scorer.predicted_keypoints(graph, candidates[0])
        return Decision(candidates, scores, keypoints, self.goal_keypoints, predicted, time.perf_counter() - t0, history)

    def _rank(self, graph, candidates: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[float]]:
        raise NotImplementedError


class GraphMPC(Planner):
    """The paper's planner: every candidate predicted in one batch, ranked by S(G^_t+1, G_goal)."""

    name = "graphmpc"

    def _rank(self, graph, candidates, rng):
        return (*_ranked(candidates, self.scorer.score(graph, candidates)), [])


class CEMPlanner(Planner):
    """Cross-entropy search over push sequences of `horizon` steps, scored by the graph after the last
    push. Elites are kept from one iteration to the next, so the mean elite score never falls."""

    name = "cem"

    def _rank(self, graph, candidates, rng):
        s = self.settings
        n, horizon = len(candidates), s.horizon
        elites = max(1, int(round(s.elite_fraction * n)))
        anchors = self.scorer.keypoints_px(graph)
        population = np.concatenate(
            [candidates[:, None]] + [s.sampler.sample(rng, anchors, n, self.valid)[:, None] for _ in range(horizon - 1)], axis=1
        )
        scores = self.scorer.score_sequences(graph, population)
        history = []
        for it in range(s.iterations):
            best = np.argsort(-scores, kind="stable")[:elites]
            history.append(float(scores[best].mean()))
            if it == s.iterations - 1:
                break
            mean, std = population[best].mean(axis=0), population[best].std(axis=0) + 0.5
            fresh = s.sampler.clip(mean + std * rng.standard_normal((n - elites, horizon, 4)))
            fresh_scores = self.scorer.score_sequences(graph, fresh) if len(fresh) else np.zeros(0)
            population = np.concatenate([population[best], fresh])
            scores = np.concatenate([scores[best], fresh_scores])
        first, ranked_scores = _ranked(population[:, 0], scores)
        return first, ranked_scores, history


class RandomPlanner(Planner):
    """The floor: the sampler's candidates in random order."""

    name = "random"

    def _rank(self, graph, candidates, rng):
        return candidates[rng.permutation(len(candidates))], np.zeros(len(candidates)), []


class OraclePlanner(Planner):
    """The ceiling: tries each candidate in the simulator itself (state saved and restored) and ranks
    them by the true mean object distance to the goal afterwards. Evaluation only."""

    name = "oracle"

    def __init__(self, model: KINet, goal_image: np.ndarray, settings: PlannerSettings, pusher, camera: str,
                 goal_poses: np.ndarray, valid: Callable[[np.ndarray], np.ndarray] | None = None,
                 objects: ObjectView | None = None) -> None:
        super().__init__(model, goal_image, settings, valid, objects)
        self.pusher, self.camera = pusher, camera
        self.goal_poses = np.asarray(goal_poses)

    def _rank(self, graph, candidates, rng):
        world = self.pusher.world
        snapshot = world.snapshot()
        scores = np.full(len(candidates), -np.inf)
        for i, c in enumerate(candidates):
            try:
                plan = self.pusher.plan(self.pusher.push_from_pixels(self.camera, c[:2], c[2:]))  # plans never move the world
            except PushRejected:
                continue
            try:
                self.pusher.execute(plan)
                scores[i] = -float(goal_distances(world.object_poses(), self.goal_poses).mean())
            finally:
                world.restore(snapshot)
        return (*_ranked(candidates, scores), [])


def make_planner(name: str, model: KINet, goal_image: np.ndarray, settings: PlannerSettings, *, pusher=None,
                 camera: str | None = None, goal_poses: np.ndarray | None = None,
                 valid: Callable[[np.ndarray], np.ndarray] | None = None, objects: ObjectView | None = None) -> Planner:
    """A planner by name; the oracle also needs the pusher (its world), the camera and the goal poses.
    valid filters the candidates of every planner alike (PushSampler.sample). objects: the true object
    positions, which a baseline model plans from (planning.object_scoring)."""
    if name == "oracle":
        if pusher is None or camera is None or goal_poses is None:
            raise ConfigError("planner 'oracle' needs the simulator: pass pusher, camera and goal_poses")
        return OraclePlanner(model, goal_image, settings, pusher, camera, goal_poses, valid, objects)
    kinds = {"graphmpc": GraphMPC, "cem": CEMPlanner, "random": RandomPlanner}
    if name not in kinds:
        raise ConfigError(f"planner must be one of {', '.join(PLANNER_NAMES)}, got {name!r}")
    return kinds[name](model, goal_image, settings, valid, objects)
