"""What the probes that read finished `plan` runs share: each GraphMPC episode of a run folder with its
config, its log, its scorer and the free-space check the planner had (evaluation reads only; nothing here
plans)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.data.reader import Episode, open_episode
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.planning.config import PlanConfig
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.scoring import GraphScorer


@dataclass
class PlannedEpisode:
    """One GraphMPC episode of a run: `summary` is its entry in the run's summary.json; `world` is the
    episode's scene, open while the episode is read (its poses may be set, e.g. to the goal's)."""

    config: PlanConfig
    summary: dict
    log: Episode
    scorer: GraphScorer
    free_space: FreeSpace
    world: object


def planned_episodes(run: Path, model=None) -> Iterator[PlannedEpisode]:
    """The GraphMPC episodes of the run folder `run` (config.json, summary.json), scored with `model`
    (None: the run's own checkpoint), the free-space check built from each scene's bare table."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.world import PushWorld

    config = PlanConfig.from_json(json.loads((run / "config.json").read_text()))
    model = model or load_trained_model(config.checkpoint, kinet_only=True)[0]
    camera = config.camera
    for episode in json.loads((run / "summary.json").read_text())["planners"]["graphmpc"]["per_episode"]:
        log = open_episode(episode["path"])
        with PushWorld(config.world, seed=episode["seed"]) as world:
            free_space = FreeSpace(world.table_image(camera), world.cameras[camera], Pusher(world).footprint())
            scorer = GraphScorer(model, log.planning.goal_image, "keypoints", free_space)
            yield PlannedEpisode(config, episode, log, scorer, free_space, world)


def object_at(segmentation: np.ndarray, px: np.ndarray, reach: int = 2) -> np.ndarray:
    """(K,) the object index (1-based; 0 none) under each pixel (K, 2) u, v, or the most common one within
    `reach` pixels when it sits on the table."""
    h, w = segmentation.shape
    out = np.zeros(len(px), dtype=int)
    for i, (u, v) in enumerate(np.round(px).astype(int)):
        patch = segmentation[max(0, v - reach) : v + reach + 1, max(0, u - reach) : u + reach + 1]
        patch = patch[(patch > 0) & (patch < 255)]
        uc, vc = min(max(u, 0), w - 1), min(max(v, 0), h - 1)
        centre = segmentation[vc, uc]
        out[i] = centre if 0 < centre < 255 else (np.bincount(patch).argmax() if patch.size else 0)
    return out
