"""One closed-loop rearrangement episode: a goal scene shown as an image, a start scene, and T steps
of plan -> push primitive (pixels -> table plane -> mink IK) -> execute -> observe.

Episode i's scenes depend only on (seed, i), so every planner faces the same goals and starts. The
episode is written under the MCAP episode contract plus the planning topics (schema.GOAL_IMAGE_TOPIC,
GOAL_OBJECTS_TOPIC, PLAN_STEP_TOPIC), so `replay` reads it like a collected one.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinet_manip.collection.episode import (
    EpisodeSink,
    episode_metadata,
    episode_seed,
    execute_logged,
    log_boundary,
    log_start,
    push_record,
)
from kinet_manip.data.schema import UNSCORED, seconds_to_ns
from kinet_manip.errors import PushRejected
from kinet_manip.learn.metrics import GOAL_TOLERANCE_M, goal_distances
from kinet_manip.model.kinet import KINet
from kinet_manip.planning.config import PlanConfig
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.object_scoring import ObjectView
from kinet_manip.planning.planners import PlannerSettings, make_planner

MAX_TRIES = 32  # candidates tried per step, best first, before the step is given up


@dataclass
class EpisodeOutcome:
    """What one episode did. distances[s] is after s steps (row 0: the start)."""

    planner: str
    index: int
    seed: int
    distances: np.ndarray  # (T + 1, N) m
    pushes: list[list[float] | None]  # the executed push per step, (u0, v0, u1, v1) pixels; None if none could run
    touched: list[int] = field(default_factory=list)  # steps whose push met an object on the way down (cut short)
    timing: dict[str, list[float]] = field(default_factory=dict)  # seconds per step: plan, ik, sim, render
    path: str | None = None
    images: dict[str, np.ndarray] = field(
        default_factory=dict
    )  # "goal", "start", "final" frames of the camera (not read back)

    @property
    def success(self) -> bool:
        """Every object within GOAL_TOLERANCE_M of its goal at the end (learn/metrics.py)."""
        return bool(np.all(self.distances[-1] <= GOAL_TOLERANCE_M))

    def to_json(self) -> dict:
        return {
            "planner": self.planner,
            "index": self.index,
            "seed": self.seed,
            "path": self.path,
            "mean_distance_mm": (self.distances.mean(axis=1) * 1e3).round(3).tolist(),
            "distances_mm": (self.distances * 1e3).round(3).tolist(),
            "pushes": self.pushes,
            "touched": self.touched,
            "success": self.success,
            "timing": {k: [round(v, 5) for v in vs] for k, vs in self.timing.items()},
        }


def first_feasible(pusher, camera: str, candidates: np.ndarray):
    """Try candidates (M, 4) pixels best first, at most MAX_TRIES, until the push primitive plans one (a
    planner's pusher checks only the table, the arm itself and its reach). Returns (its index or None,
    its PushPlan or None, how many were tried, [(Push, reason)] refused)."""
    rejected = []
    for i, c in enumerate(candidates[:MAX_TRIES]):
        try:
            push = pusher.push_from_pixels(camera, c[:2], c[2:])
        except PushRejected:
            continue  # a pixel off the table has no world point to log
        try:
            return i, pusher.plan(push), i + 1, rejected
        except PushRejected as exc:
            rejected.append((push, exc.reason))
    return None, None, min(len(candidates), MAX_TRIES), rejected


def run_episode(
    config: PlanConfig,
    model: KINet,
    planner_name: str,
    index: int,
    open_sink: Callable[[dict], EpisodeSink],
    withhold: bool = True,
) -> EpisodeOutcome:
    """Run episode `index` with one planner; every message goes to the sink `open_sink(metadata)` returns.

    withhold: the planner's decisions and push checks run inside `PushWorld.withheld()`, where reading the
    objects' poses or geometry raises (False only to show that nothing it decides changes with it)."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    seed = episode_seed(config.seed, index)
    camera = config.camera
    with PushWorld(config.world, seed=seed) as world:
        pusher = Pusher(world, knows_objects=False)
        pusher.reset()  # the goal scene
        goal_poses, goal_image = world.object_poses(), world.render(camera)
        free_space = FreeSpace(world.table_image(camera), world.cameras[camera], pusher.footprint())
        world.place_objects()  # the start scene; the planner sees only the goal image
        world.settle(pusher.home_q, 0.3)
        settings = PlannerSettings(
            candidates=config.candidates_for(planner_name),
            score=config.score,
            horizon=config.horizon,
            iterations=config.iterations,
        )
        valid = settings.sampler.in_workspace(world.cameras[camera])
        planner = make_planner(
            planner_name,
            model,
            goal_image,
            settings,
            pusher=pusher,
            camera=camera,
            goal_poses=goal_poses,
            valid=valid,
            objects=ObjectView(world, camera, goal_poses),
            free_space=free_space,
        )
        # What the planner decides from: images, its arm, the table. Ground truth is the oracle's (the
        # ceiling) and the baselines' (they take object positions as input, as the paper gives them).
        sensing = world.withheld if withhold and not planner.reads_ground_truth else contextlib.nullcontext
        rng = np.random.default_rng([seed, 3])
        metadata = episode_metadata(world, index, seed, config.seed, [camera], camera) | {
            "planning": {
                "planner": planner_name,
                "checkpoint": str(config.checkpoint),
                "steps": config.steps,
                "candidates": settings.candidates,
                "score": settings.score,
                "horizon": settings.horizon,
                "iterations": settings.iterations,
            },
        }
        joint_names = list(world.arm_joints)
        cam_model = world.cameras[camera]
        distances = [goal_distances(world.object_poses(), goal_poses)]
        pushes: list[list[float] | None] = []
        timing: dict[str, list[float]] = {"plan": [], "ik": [], "sim": [], "render": []}
        touched: list[int] = []
        t0 = world.time
        attempts = 0
        with contextlib.closing(planner), open_sink(metadata) as sink:
            image = start_image = log_start(sink, world)[camera]
            sink.goal(0, camera, goal_image, goal_poses)
            for step in range(config.steps):
                t_ns = seconds_to_ns(world.time - t0)
                with sensing():
                    decision = planner.decide(image, rng)
                    t_ik = time.perf_counter()
                    chosen, plan, tried, rejected = first_feasible(pusher, camera, decision.candidates)
                    ik_seconds = time.perf_counter() - t_ik
                sink.plan_step(
                    t_ns,
                    {
                        "step": step,
                        "planner": planner_name,
                        "camera": camera,
                        "candidates": decision.candidates.round(3).tolist(),
                        "scores": [float(s) if np.isfinite(s) else UNSCORED for s in decision.scores],
                        "chosen": chosen,
                        "tried": tried,
                        "keypoints": decision.keypoints.round(3).tolist(),
                        "goal_keypoints": decision.goal_keypoints.round(3).tolist(),
                        "predicted_keypoints": decision.predicted.round(3).tolist(),
                        "plan_seconds": decision.seconds,
                        "distances_before": distances[-1].tolist(),
                        "history": decision.history,
                    },
                )
                for push, reason in rejected:
                    sink.push(
                        t_ns, push_record(attempts, camera, cam_model, push) | {"executed": False, "reason": reason}
                    )
                    attempts += 1
                timing["plan"].append(decision.seconds)
                timing["ik"].append(ik_seconds)
                if plan is None:
                    pushes.append(None)
                    timing["sim"].append(0.0)
                    timing["render"].append(0.0)
                    distances.append(distances[-1])
                    continue
                result, t_end = execute_logged(
                    sink, pusher, plan, t0, joint_names, (t_ns, push_record(attempts, camera, cam_model, plan.push))
                )
                attempts += 1
                if result.touched is not None:
                    touched.append(step)
                    planner.touched(image, decision.candidates[chosen])
                t_render = time.perf_counter()
                image = log_boundary(sink, world, t_end)[camera]
                timing["render"].append(time.perf_counter() - t_render)
                timing["sim"].append(result.wall_time)
                pushes.append([round(float(v), 3) for v in decision.candidates[chosen]])
                distances.append(goal_distances(world.object_poses(), goal_poses))
    return EpisodeOutcome(
        planner_name,
        index,
        seed,
        np.array(distances),
        pushes,
        touched,
        timing,
        images={"goal": goal_image, "start": start_image, "final": image},
    )


def write_episode(config: PlanConfig, model: KINet, planner_name: str, index: int, out_dir: Path) -> EpisodeOutcome:
    """Run episode `index` into out_dir/episode_<index>.mcap (through a .partial file)."""
    from kinet_manip.data.schema import episode_name
    from kinet_manip.data.writer import EpisodeWriter

    out_dir = Path(out_dir)
    outcome = run_episode(config, model, planner_name, index, lambda metadata: EpisodeWriter(out_dir, index, metadata))
    outcome.path = str(out_dir / episode_name(index))
    return outcome
