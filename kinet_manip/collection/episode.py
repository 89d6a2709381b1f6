"""One random-push episode, from its seed to the messages of the episode contract.

The episode's seed, object count, world and push sequence derive from (run seed, index) alone, so the
same episode comes out of any worker, in any order, before or after a resume.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from kinet_manip.collection.config import CollectConfig
from kinet_manip.data.schema import TOUCHED, episode_name, seconds_to_ns

MAX_ATTEMPTS_PER_PUSH = 5  # rejected draws are logged and redrawn, up to this many per executed push


class EpisodeSink(Protocol):
    """Where an episode's messages go: data.writer.EpisodeWriter, or NullSink to measure without writing."""

    def calibration(self, t_ns: int, camera: str, calib: dict) -> None: ...
    def image(self, t_ns: int, camera: str, rgb: np.ndarray, segmentation: np.ndarray) -> None: ...
    def static_frames(self, t_ns: int, cameras: dict, robot_base: tuple) -> None: ...
    def objects(self, t_ns: int, poses: np.ndarray) -> None: ...
    def control(
        self,
        t_ns: Sequence[int],
        ee_pos: np.ndarray,
        ee_quat_wxyz: np.ndarray,
        ee_target: np.ndarray,
        joint_names: Sequence[str],
        joint_position: np.ndarray,
        joint_velocity: np.ndarray,
        joint_target: np.ndarray,
        object_poses: np.ndarray,
    ) -> None: ...
    def push(self, t_ns: int, record: dict) -> None: ...
    def __enter__(self): ...
    def __exit__(self, exc_type, exc, tb) -> None: ...


class NullSink:
    """Accepts every message and keeps none (the no-logging side of the overhead benchmark)."""

    def __getattr__(self, name: str) -> Callable[..., None]:
        return lambda *args, **kwargs: None

    def __enter__(self) -> NullSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        return None


@dataclass(frozen=True)
class EpisodeStats:
    index: int
    seed: int
    objects: int
    attempts: int
    executed: int
    sim_seconds: float
    wall_seconds: float
    path: str | None = None

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def episode_seed(run_seed: int, index: int) -> int:
    """A 63-bit seed for episode `index` of run `run_seed` (independent streams per index)."""
    return int(
        np.random.SeedSequence([run_seed, index]).generate_state(2, dtype=np.uint32).view(np.uint64)[0] >> np.uint64(1)
    )


def episode_object_count(config: CollectConfig, seed: int) -> int:
    lo, hi = config.objects
    return int(np.random.default_rng([seed, 1]).integers(lo, hi + 1))


def _versions() -> dict:
    from importlib.metadata import version

    import mujoco
    import robosuite

    import kinet_manip

    return {
        "kinet_manip": kinet_manip.__version__,
        "robosuite": robosuite.__version__,
        "mujoco": mujoco.__version__,
        "mink": version("mink"),
    }


def _mat_to_wxyz(mats: np.ndarray) -> np.ndarray:
    import mujoco

    flat = np.ascontiguousarray(mats, dtype=float).reshape(-1, 9)
    out = np.empty((len(flat), 4))
    for k in range(len(flat)):
        mujoco.mju_mat2Quat(out[k], flat[k])
    return out


def import_episode_code() -> None:
    """Import what an episode runs on (robosuite, MuJoCo, mink, the writer), 1-2 s of a process's start;
    episodes import it on first use, so that `import kinet_manip.collection.run` stays light."""
    import kinet_manip.control.policy  # noqa: F401
    import kinet_manip.control.pusher  # noqa: F401
    import kinet_manip.data.writer  # noqa: F401
    import kinet_manip.sim.world  # noqa: F401


def record_episode(config: CollectConfig, index: int, open_sink: Callable[[dict], EpisodeSink]) -> EpisodeStats:
    """Build episode `index`'s world, run its random pushes and send every message to the sink
    that `open_sink(metadata)` returns (entered as a context manager, so a failure discards it)."""
    from kinet_manip.control.policy import RandomPushPolicy
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.errors import PushRejected
    from kinet_manip.sim.world import PushWorld

    t_wall = time.perf_counter()
    seed = episode_seed(config.seed, index)
    n_obj = episode_object_count(config, seed)
    push_camera = config.world.cameras[0]
    with PushWorld(config.episode_world(n_obj), seed=seed) as world:
        pusher = Pusher(world)
        pusher.reset()
        metadata = episode_metadata(world, index, seed, config.seed, config.world.cameras, push_camera)
        policy = RandomPushPolicy()
        rng = np.random.default_rng([seed, 2])
        joint_names = list(world.arm_joints)
        t0 = world.time
        cam = world.cameras[push_camera]
        attempts = executed = 0
        with open_sink(metadata) as sink:
            log_start(sink, world)
            while executed < config.pushes and attempts < MAX_ATTEMPTS_PER_PUSH * config.pushes:
                push = policy.sample(rng, world.objects, world.object_poses())
                t_push = seconds_to_ns(world.time - t0)
                record = push_record(attempts, push_camera, cam, push)
                attempts += 1
                try:
                    plan = pusher.plan(push)
                except PushRejected as exc:
                    sink.push(t_push, record | {"executed": False, "reason": exc.reason})
                    continue
                _, t_ns = execute_logged(sink, pusher, plan, t0, joint_names, (t_push, record))
                log_boundary(sink, world, t_ns)
                executed += 1
        sim_seconds = world.time - t0
    return EpisodeStats(index, seed, n_obj, attempts, executed, sim_seconds, time.perf_counter() - t_wall)


def episode_metadata(world, index: int, seed: int, run_seed: int, cameras: Sequence[str], push_camera: str) -> dict:
    """An episode's metadata header (schema.py's contract): which episode of which run, with its seed,
    the world's arena, shapes, table and cameras, and world_metadata."""
    return {
        "index": index,
        "seed": seed,
        "run_seed": run_seed,
        "arena": world.config.arena,
        "geometry": world.config.geometry,
        "background": world.config.background,
        "cameras": list(cameras),
        "push_camera": push_camera,
        "image_size": world.config.image_size,
    } | world_metadata(world)


def world_metadata(world) -> dict:
    """The episode metadata that describes the world itself: objects, table, controller, versions."""
    return {
        "table_texture": str(world.table_texture),
        "objects": [spec.describe() for spec in world.objects],
        "control_freq": world.config.control_freq,
        "robot": world.robot_spec.name,
        "robosuite_robot": world.robot_spec.robosuite,
        "kp": world.robot_spec.kp,
        "versions": _versions(),
    }


def push_record(attempt: int, camera: str, model, push) -> dict:
    """A /push record (schema.PUSH_SCHEMA) for `push`, its pixels projected through camera `model`;
    marked executed until the caller learns otherwise."""
    from kinet_manip.data.table import TABLE_TOP_Z

    ends = np.array([np.r_[push.start, TABLE_TOP_Z], np.r_[push.end, TABLE_TOP_Z]])
    px = model.project(ends)
    return {
        "index": attempt,
        "camera": camera,
        "start_px": px[0].tolist(),
        "end_px": px[1].tolist(),
        "start_world": ends[0].tolist(),
        "end_world": ends[1].tolist(),
        "executed": True,
        "reason": None,
    }


def log_start(sink: EpisodeSink, world) -> dict[str, np.ndarray]:
    """The messages at t = 0: every camera's calibration, the static frames and the first boundary
    (whose images it returns)."""
    for name, model in world.cameras.items():
        sink.calibration(0, name, model.calibration())
    base = world.model.body("robot0_base").id
    sink.static_frames(
        0,
        {name: (m.position, m.quat_xyzw) for name, m in world.cameras.items()},
        (world.data.xpos[base].copy(), world.data.xquat[base].copy()),
    )
    return log_boundary(sink, world, 0)


def execute_logged(
    sink: EpisodeSink, pusher, plan, t0: float, joint_names: Sequence[str], push: tuple[int, dict] | None = None
):
    """Execute a checked push plan and log it at control rate; returns the PushResult and the log time
    (ns since t0, the episode's start in simulation seconds) for the boundary that follows.

    push: (log time, /push record) of the attempt, logged before the control messages; a push the
    arm cut short on touching an object (a planner's pusher) gets the reason schema.TOUCHED."""
    t_start = pusher.world.time
    result = pusher.execute(plan)
    if push is not None:
        t_push, record = push
        sink.push(t_push, record if result.touched is None else record | {"reason": TOUCHED})
    t_ns = [seconds_to_ns(t_start + t - t0) for t in result.times]
    executed = result.plan  # what ran: a touch replaces the plan's rest with a lift and a return home
    # the last step's object poses are the boundary's, logged with its images
    sink.control(
        t_ns,
        result.ee_pos,
        _mat_to_wxyz(result.ee_mat),
        executed.ee_targets,
        joint_names,
        result.joint_q,
        result.joint_qd,
        executed.arm_targets,
        result.object_poses[: len(t_ns) - 1],
    )
    return result, (t_ns[-1] if t_ns else 0)


def log_boundary(sink: EpisodeSink, world, t_ns: int) -> dict[str, np.ndarray]:
    """Object poses and every camera's image and segmentation at a push boundary; returns the images."""
    sink.objects(t_ns, world.object_poses())
    images = {name: world.render(name) for name in world.cameras}
    for name, rgb in images.items():
        sink.image(t_ns, name, rgb, world.segmentation(name, show_robot=False))
    return images


def write_episode(config: CollectConfig, index: int, out_dir: Path) -> EpisodeStats:
    """Record episode `index` into `out_dir/episode_<index>.mcap` (via a .partial file)."""
    from kinet_manip.data.writer import EpisodeWriter

    out_dir = Path(out_dir)
    stats = record_episode(config, index, lambda metadata: EpisodeWriter(out_dir, index, metadata))
    return EpisodeStats(**(stats.to_json() | {"path": str(out_dir / episode_name(index))}))
