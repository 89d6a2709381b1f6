"""Shared fixtures: a YCB root and a few seeded worlds reused across tests (building one costs ~2 s)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import kinet_manip  # noqa: F401  (MUJOCO_GL=egl before mujoco loads)

REPO = Path(__file__).resolve().parents[1]
# The longest modules start first: on several workers (make test: pytest -n auto) the suite ends when
# its slowest worker does, so none should be left with a five-minute module at the end.
LONGEST_FIRST = ("test_evaluate.py", "test_train.py", "test_readme_tour.py")


def pytest_collection_modifyitems(config, items):
    items.sort(
        key=lambda item: LONGEST_FIRST.index(item.path.name) if item.path.name in LONGEST_FIRST else len(LONGEST_FIRST)
    )


@pytest.fixture(scope="session", autouse=True)
def one_thread_per_worker():
    """Each xdist worker computes on one thread, as many workers as cores (make test)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        import torch

        torch.set_num_threads(1)


@pytest.fixture(scope="session")
def ycb_root() -> Path:
    root = Path(os.environ.get("KINET_YCB_ROOT", REPO.parent / "shared" / "ycb"))
    if not (root / "003_cracker_box" / "google_16k" / "textured.obj").is_file():
        pytest.skip(f"no YCB root at {root} (set KINET_YCB_ROOT)")
    return root


@pytest.fixture(scope="session")
def blocks32(tmp_path_factory) -> Path:
    """Three 32 px episodes of 5 pushes on 3 blocks (top camera, seed 2): 15 transitions, shared by
    every module that trains on a tiny dataset. Read-only: copy it before changing anything."""
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.sim.config import WorldConfig

    folder = tmp_path_factory.mktemp("blocks32")
    config = CollectConfig(WorldConfig(cameras=("top",), image_size=32), pushes=5, seed=2)
    for i in range(3):
        write_episode(config, i, folder)
    return folder


ARMS = ("sawyer", "panda", "ur5e")  # every arm in robots/ goes through the push primitive's tests
# The fast tier pushes with the default arm; the full suite with every arm.
ARM_PARAMS = [ARMS[0], *(pytest.param(arm, marks=pytest.mark.slow) for arm in ARMS[1:])]


@pytest.fixture(scope="module", params=ARM_PARAMS)
def one_block(request):
    """A world with one training block, arm (each of ARMS) at home, block at rest."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.config import WorldConfig
    from kinet_manip.sim.world import PushWorld

    world = PushWorld(WorldConfig(objects=1, robot=request.param), seed=11)
    pusher = Pusher(world)
    pusher.reset()
    yield world, pusher
    world.close()


@pytest.fixture(scope="module", params=ARM_PARAMS)
def three_blocks(request):
    """Three blocks, both cameras at 64 px, each of ARMS at home."""
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.config import WorldConfig
    from kinet_manip.sim.world import PushWorld

    world = PushWorld(WorldConfig(objects=3, image_size=64, robot=request.param), seed=5)
    pusher = Pusher(world)
    pusher.reset()
    yield world, pusher
    world.close()


def push_through(pose: np.ndarray, heading: float, back: float, length: float):
    """A Push starting `back` m behind an object's centre along `heading`, `length` m long."""
    from kinet_manip.control.pusher import Push

    d = np.array([np.cos(heading), np.sin(heading)])
    start = pose[:2] - d * back
    return Push(start=start, end=start + d * length)
