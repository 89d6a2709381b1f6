"""How big each experiment is at each `--scale`. tiny: the test suite's end-to-end run (minutes);
small: the README's numbers (about two hours here, in resumable parts); paper: the paper's episode
counts (section 4.3: 8K episodes of 3 objects, 90 pushes; 1K MPC episodes of 40 steps), for a GPU."""

from __future__ import annotations

from dataclasses import dataclass

from kinet_manip.errors import ConfigError


@dataclass(frozen=True)
class Scale:
    """train/test episodes and pushes: the collected datasets (3 objects, both views in one dataset).
    kinet_steps, baseline_steps: optimiser steps per training run (baselines learn their few thousand
    parameters faster; in and visin are given the state). seeds: Table 1's training seeds.
    mpc_objects, mpc_geometries: Table 2's rows and columns; mpc_episodes x mpc_steps per cell,
    candidates per decision. figure_episodes: MPC episodes per line of Figures 3 and 6."""

    name: str
    train_episodes: int
    train_pushes: int
    test_episodes: int
    test_pushes: int
    kinet_steps: int
    baseline_steps: int
    batch_size: int
    seeds: tuple[int, ...]
    views: tuple[str, ...]
    mpc_objects: tuple[int, ...]
    mpc_geometries: tuple[str, ...]
    mpc_episodes: int
    mpc_steps: int
    figure_episodes: int
    figure_steps: int
    candidates: int
    workers: int

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}


SCALES = {
    "tiny": Scale("tiny", train_episodes=3, train_pushes=4, test_episodes=1, test_pushes=4, kinet_steps=3, baseline_steps=3,
                  batch_size=4, seeds=(0, 1), views=("top", "angled"), mpc_objects=(1, 2), mpc_geometries=("train", "ood"),
                  mpc_episodes=1, mpc_steps=2, figure_episodes=1, figure_steps=2, candidates=32, workers=1),
    "small": Scale("small", train_episodes=40, train_pushes=30, test_episodes=6, test_pushes=30, kinet_steps=400,
                   baseline_steps=200, batch_size=32, seeds=(0, 1, 2), views=("top", "angled"), mpc_objects=(1, 2, 3, 4, 5),
                   mpc_geometries=("train", "ood"), mpc_episodes=2, mpc_steps=15, figure_episodes=4, figure_steps=20,
                   candidates=256, workers=2),
    "paper": Scale("paper", train_episodes=8000, train_pushes=90, test_episodes=800, test_pushes=90, kinet_steps=200_000,
                   baseline_steps=100_000, batch_size=32, seeds=(0, 1, 2), views=("top", "angled"), mpc_objects=(1, 2, 3, 4, 5),
                   mpc_geometries=("train", "ood"), mpc_episodes=100, mpc_steps=40, figure_episodes=1000, figure_steps=40,
                   candidates=256, workers=16),
}


def scale_named(name: str) -> Scale:
    if name not in SCALES:
        raise ConfigError(f"scale must be one of {', '.join(SCALES)}, got {name!r}")
    return SCALES[name]
