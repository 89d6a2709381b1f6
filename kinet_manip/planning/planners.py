"""The planners: GraphMPC (the paper's one-step search), CEM over push sequences, random, oracle.

Every planner draws its candidates from the same PushSampler, anchored at the model's keypoints of
the current image, and returns them ranked best first: the closed loop executes the first one the
arm can do (a push the primitive rejects, e.g. one the arm cannot reach, falls to the next). With a
FreeSpace (planning/free_space.py) every candidate starts where the image shows bare table.

    planner = make_planner("graphmpc", model, goal_image, PlannerSettings(candidates=256))
    decision = planner.decide(image, rng)       # decision.candidates[0] is the push to try first
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kinet_manip.errors import ConfigError, PushRejected
from kinet_manip.learn.metrics import goal_distances
from kinet_manip.model.kinet import KINet
from kinet_manip.planning.candidates import PushSampler
from kinet_manip.planning.config import PLANNER_NAMES
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.knocks import Knocks
from kinet_manip.planning.object_scoring import ObjectScorer, ObjectView, scorer_for
from kinet_manip.planning.settled import CLEARANCE_PX, TOLERANCE_PX, settled

DISTINCT_PX = 2.0  # CEM's first pushes start at least this far apart (px at 64 px; the closed gripper is about 2):
# the closed loop falls to the next candidate when the arm refuses one, and a copy would be refused alike
MIN_CLEAR_SHARE = 0.25  # fewer distinct pushes than this share of the candidates keep clear of settled objects:
# the pushes left to do pass through them (an object whose way to its goal runs past a settled one)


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
    sequences: np.ndarray | None = None  # CEM: (M, horizon, 4) the sequences behind `candidates`, best first


@dataclass
class Ranking:
    """What a planner's search returns: candidates best first, their scores, and CEM's extras."""

    candidates: np.ndarray
    scores: np.ndarray
    history: list[float] = field(default_factory=list)
    sequences: np.ndarray | None = None


def _distinct(points: np.ndarray, tolerance: float) -> np.ndarray:
    """Indices of `points` (M, D), in order, without those whose every coordinate lies within
    `tolerance` of an earlier kept one."""
    kept: list[int] = []
    for i, point in enumerate(points):
        if not kept or np.abs(points[kept] - point).max(axis=1).min() > tolerance:
            kept.append(i)
    return np.array(kept, dtype=int)


def _also(
    valid: Callable[[np.ndarray], np.ndarray] | None, more: Callable[[np.ndarray], np.ndarray]
) -> Callable[[np.ndarray], np.ndarray]:
    """A push check that holds where `valid` (if any) and `more` both hold."""
    if valid is None:
        return more
    return lambda pushes: np.asarray(valid(pushes), dtype=bool) & more(pushes)


def _ranked(candidates: np.ndarray, scores: np.ndarray) -> Ranking:
    order = np.argsort(-scores, kind="stable")
    return Ranking(candidates[order], scores[order])


class Planner:
    """Base: holds the model's view of the goal and the shared sampler. reads_ground_truth: whether it
    decides from the simulator's object state (the oracle; a baseline's true object positions).
    leaves_settled: with a FreeSpace, objects the image shows at their goal are not pushed, and the
    planner holds when every object is (planning/settled.py). foresees_knocks: with a FreeSpace and a
    keypoint model, its scores see the objects a push's pushed object runs into move at least as far as
    the image's geometry says (planning/knocks.py)."""

    name = "base"
    leaves_settled = True
    foresees_knocks = False

    def __init__(
        self,
        model: KINet,
        goal_image: np.ndarray,
        settings: PlannerSettings,
        valid: Callable[[np.ndarray], np.ndarray] | None = None,
        objects: ObjectView | None = None,
        free_space: FreeSpace | None = None,
    ) -> None:
        self.settings = settings
        self.valid = valid
        self.free_space = free_space
        self.scorer = scorer_for(model, goal_image, settings.score, objects, free_space)
        self.goal_keypoints = self.scorer.keypoints_px(self.scorer.goal)
        self.reads_ground_truth = isinstance(self.scorer, ObjectScorer)
        self.goal_regions = free_space.regions(goal_image) if free_space is not None and self.leaves_settled else None

    def decide(self, image: np.ndarray, rng: np.random.Generator) -> Decision:
        t0 = time.perf_counter()
        graph = self.scorer.encode(image)
        keypoints = self.scorer.keypoints_px(graph)
        valid = self.valid if self.free_space is None else self.free_space.check(image, self.valid)
        explore = None if self.free_space is None else self.free_space.object_pixels(image)
        n, sample = self.settings.candidates, self.settings.sampler.sample
        candidates = None
        foresees = self.foresees_knocks and not self.reads_ground_truth  # a baseline's objects are not keypoints
        reads_regions = self.goal_regions is not None or foresees
        regions = self.free_space.regions(image) if self.free_space is not None and reads_regions else None
        if self.goal_regions is not None:
            scale = self.settings.sampler.scale
            at_goal = settled(regions, self.goal_regions, TOLERANCE_PX * scale)
            if at_goal.every:  # nothing left to do: push nothing
                none = np.zeros((0, 4))
                return Decision(none, np.zeros(0), keypoints, self.goal_keypoints, keypoints, time.perf_counter() - t0)
            if at_goal.mask.any():
                clear = _also(valid, lambda pushes: at_goal.keeps_clear(pushes, CLEARANCE_PX * scale))
                candidates = sample(rng, self.anchors(graph), n, clear, explore)
                if len(np.unique(candidates, axis=0)) < MIN_CLEAR_SHARE * n:
                    candidates = None  # hemmed in by settled objects: they may be pushed
                else:
                    valid = clear
        if candidates is None:
            candidates = sample(rng, self.anchors(graph), n, valid, explore)
        knocks = Knocks(regions) if regions is not None and foresees else None
        ranking = self._rank(graph, candidates, rng, valid, knocks)
        predicted = self.scorer.predicted_keypoints(graph, ranking.candidates[0])
        return Decision(
            ranking.candidates,
            ranking.scores,
            keypoints,
            self.goal_keypoints,
            predicted,
            time.perf_counter() - t0,
            ranking.history,
            ranking.sequences,
        )

    def anchors(self, graph) -> np.ndarray:
        """(A, 2) pixels the candidates run through: the keypoints that lie on something the image shows
        (scorer.present), all of them if none does."""
        keypoints = self.scorer.keypoints_px(graph)
        present = keypoints[self.scorer.present(graph)]
        return present if len(present) else keypoints

    def _rank(
        self,
        graph,
        candidates: np.ndarray,
        rng: np.random.Generator,
        valid: Callable[[np.ndarray], np.ndarray] | None,
        knocks: Knocks | None = None,
    ) -> Ranking:
        """Candidates best first; `valid` is this decision's check of a push (region and free start),
        `knocks` the current image's (planners that foresee knocks, given a FreeSpace)."""
        raise NotImplementedError

    def touched(self, image: np.ndarray, push: np.ndarray) -> None:
        """The arm met an object on its way down at the start of `push` (4,) pixels, chosen from `image`:
        with a FreeSpace no later push starts there while the image around it stays the same."""
        if self.free_space is not None:
            self.free_space.remember_touch(image, push)

    def close(self) -> None:
        """Free what the planner holds beside the model (the oracle: its simulator)."""


class GraphMPC(Planner):
    """The paper's planner: every candidate predicted in one batch, ranked by S(G^_t+1, G_goal)."""

    name = "graphmpc"
    foresees_knocks = True

    def _rank(self, graph, candidates, rng, valid, knocks=None):
        if knocks is None:
            return _ranked(candidates, self.scorer.score(graph, candidates))
        floor = knocks.keypoint_knocks(candidates, self.scorer.keypoints_px(graph))
        return _ranked(candidates, self.scorer.score(graph, candidates, floor))


class CEMPlanner(Planner):
    """Cross-entropy search over push sequences of `horizon` steps. A sequence is worth the mean, over
    its pushes, of the best score reached so far (`value`): a push that undoes progress could have been
    one that changes nothing, so a sequence is worth at least its first push, and one that gets close
    early beats one that gets there late. Scored by the last push alone, the barely searched later
    pushes decided which first push won (docs/planning.md). Elites are kept from one iteration to the
    next, so the mean elite score never falls."""

    name = "cem"

    @staticmethod
    def value(stages: np.ndarray) -> np.ndarray:
        """(M,) a sequence's worth from its scores after each push (M, H): the mean, over its pushes, of
        the best score reached so far."""
        return np.maximum.accumulate(stages, axis=1).mean(axis=1)

    def _rank(self, graph, candidates, rng, valid, knocks=None):
        s = self.settings
        n, horizon = len(candidates), s.horizon
        elites = max(1, int(round(s.elite_fraction * n)))
        anchors = self.anchors(graph)
        population = np.concatenate(
            [candidates[:, None]]
            + [s.sampler.sample(rng, anchors, n, self.valid)[:, None] for _ in range(horizon - 1)],
            axis=1,
        )
        values = self.value(self.scorer.score_sequences(graph, population))
        first_population, first_values = population, values
        history = []
        for it in range(s.iterations):
            best = np.argsort(-values, kind="stable")[:elites]
            history.append(float(values[best].mean()))
            if it == s.iterations - 1:
                break
            mean, std = population[best].mean(axis=0), population[best].std(axis=0) + 0.5
            fresh = s.sampler.clip(mean + std * rng.standard_normal((n - elites, horizon, 4)))
            fresh_values = self.value(self.scorer.score_sequences(graph, fresh)) if len(fresh) else np.zeros(0)
            if valid is not None and len(fresh):  # a first push the arm cannot make is never chosen
                fresh_values[~np.asarray(valid(fresh[:, 0]), dtype=bool)] = -np.inf
            population = np.concatenate([population[best], fresh])
            values = np.concatenate([values[best], fresh_values])
        # The fallbacks: the refits crowd around one push, and when the arm refuses it (a start on an
        # object) it refuses its neighbours too; the first population's other pushes start elsewhere.
        population = np.concatenate([population, first_population])
        values = np.concatenate([values, first_values])
        order = np.argsort(-values, kind="stable")
        order = order[_distinct(population[order, 0, :2], DISTINCT_PX * s.sampler.scale)]
        return Ranking(population[order, 0], values[order], history, population[order])


class RandomPlanner(Planner):
    """The floor: the sampler's candidates in random order."""

    name = "random"
    leaves_settled = False

    def _rank(self, graph, candidates, rng, valid, knocks=None):
        return Ranking(candidates[rng.permutation(len(candidates))], np.zeros(len(candidates)))


class OraclePlanner(Planner):
    """The ceiling: simulates every candidate from the current state and ranks them by the true mean object
    distance to the goal afterwards. Evaluation only: it reads the objects' poses.

    It scores as many candidates as GraphMPC (256 by default) by replaying each push's descent, line and
    lift with the gripper's low parts alone (sim/finger_world.py: the same table and objects, the arm's
    fingers as a kinematic body), since the arm's transfers move no object and simulating the whole arm
    costs about 80 ms a candidate. The closed loop then executes the best it can plan with the real arm."""

    name = "oracle"
    leaves_settled = False  # it holds on its own, when no candidate brings the objects closer

    def __init__(
        self,
        model: KINet,
        goal_image: np.ndarray,
        settings: PlannerSettings,
        pusher,
        camera: str,
        goal_poses: np.ndarray,
        valid: Callable[[np.ndarray], np.ndarray] | None = None,
        objects: ObjectView | None = None,
        free_space: FreeSpace | None = None,
    ) -> None:
        from kinet_manip.sim.finger_world import FingerWorld
        from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND

        super().__init__(model, goal_image, settings, valid, objects, free_space)
        self.reads_ground_truth = True
        self.pusher, self.camera = pusher, camera
        self.goal_poses = np.asarray(goal_poses)
        world = pusher.world
        self.finger = FingerWorld(
            world,
            pusher.push_height,
            pusher.spec.push_speed,
            OBJECT_HEIGHT_BOUND[world.config.arena] - pusher.push_height,
        )

    def _rank(self, graph, candidates, rng, valid, knocks=None):
        poses = self.pusher.world.object_poses()
        scores = np.full(len(candidates), -np.inf)
        for i, c in enumerate(candidates):
            try:
                start, end = self.pusher.check(self.pusher.push_from_pixels(self.camera, c[:2], c[2:]))
            except PushRejected:
                continue
            after = self.finger.simulate(poses, start, end)
            scores[i] = -float(goal_distances(after, self.goal_poses).mean())
        return _ranked(candidates, scores)

    def close(self) -> None:
        self.finger.close()


def make_planner(
    name: str,
    model: KINet,
    goal_image: np.ndarray,
    settings: PlannerSettings,
    *,
    pusher=None,
    camera: str | None = None,
    goal_poses: np.ndarray | None = None,
    valid: Callable[[np.ndarray], np.ndarray] | None = None,
    objects: ObjectView | None = None,
    free_space: FreeSpace | None = None,
) -> Planner:
    """A planner by name; the oracle also needs the pusher (its world), the camera and the goal poses.
    valid and free_space filter the candidates of every planner alike (PushSampler.sample). objects: the
    true object positions, which a baseline model plans from (planning.object_scoring)."""
    if name == "oracle":
        if pusher is None or camera is None or goal_poses is None:
            raise ConfigError("planner 'oracle' needs the simulator: pass pusher, camera and goal_poses")
        return OraclePlanner(model, goal_image, settings, pusher, camera, goal_poses, valid, objects, free_space)
    kinds = {"graphmpc": GraphMPC, "cem": CEMPlanner, "random": RandomPlanner}
    if name not in kinds:
        raise ConfigError(f"planner must be one of {', '.join(PLANNER_NAMES)}, got {name!r}")
    return kinds[name](model, goal_image, settings, valid, objects, free_space)
