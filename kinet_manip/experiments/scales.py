"""How big each experiment is at each `--scale`. tiny: the test suite's end-to-end run (minutes);
small: the README's numbers (hours here, in resumable sittings, two units at a time); paper: the
paper's episode counts (section 4.3: 8K episodes of 3 objects, 90 pushes; 1K MPC episodes of 40
steps), for a cluster (docs/experiments.md)."""

from __future__ import annotations

from dataclasses import dataclass

from kinet_manip.errors import ConfigError


@dataclass(frozen=True)
class Scale:
    """train/test episodes and pushes: the collected datasets (3 objects, both views in one dataset);
    the dev collection is the size of the test one, from other seeds.
    minutes: the training budget of each model family (the registry's ModelEntry.family), minutes of one
    thread over every sitting; None trains the step caps alone. plateau: a run also stops once this many
    validations in a row bettered its selection score by under 1% (train --plateau); None trains to the
    budget.
    kinet_steps, baseline_steps: step caps (KINet and V-CDN; the baselines). plan_episodes: episodes of
    each planning collection (experiments.work.PLAN_OBJECTS: the shipped models' recipe per kind of scene,
    which Table 2 and the figures plan with), where the KINet family trains exactly plan_steps steps (the
    recipe's) and the baselines as on Table 1's collection. seeds: Table 1's training
    seeds. mpc_objects, mpc_geometries: Table 2's rows and columns; mpc_episodes scenes per cell,
    mpc_steps pushes each, long_steps from long_from objects on. oracle_episodes of those scenes are
    planned by the oracle too, with oracle_candidates. figure_episodes x figure_steps per line of
    Figures 3 and 6. jobs: training runs and MPC units at a time (one torch thread each); workers:
    collection workers."""

    name: str
    train_episodes: int
    train_pushes: int
    test_episodes: int
    test_pushes: int
    minutes: dict[str, float] | None
    plateau: int | None
    kinet_steps: int
    baseline_steps: int
    plan_episodes: int
    plan_steps: int
    batch_size: int
    seeds: tuple[int, ...]
    views: tuple[str, ...]
    mpc_objects: tuple[int, ...]
    mpc_geometries: tuple[str, ...]
    mpc_episodes: int
    mpc_steps: int
    long_steps: int
    long_from: int
    oracle_episodes: int
    oracle_candidates: int
    figure_episodes: int
    figure_steps: int
    candidates: int
    jobs: int
    workers: int

    def budget(self, model: str) -> float | None:
        """Minutes of training for `model` (None: the step cap alone)."""
        return None if self.minutes is None else self.minutes[family(model)]

    def steps_for(self, objects: int) -> int:
        """Pushes per Table 2 episode with `objects` objects (the paper: 40, and 80 for its larger scenes)."""
        return self.long_steps if objects >= self.long_from else self.mpc_steps

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}


def family(model: str) -> str:
    """The budget family of `model` (the registry's): the image-based models of the paper (forw, forwinv)
    train a 634k-parameter video model at a third of KINet's rate; in and visin read the state and level
    off in a minute."""
    from kinet_manip.model.registry import entry

    return entry(model).family


SCALES = {
    "tiny": Scale(
        "tiny",
        train_episodes=3,
        train_pushes=4,
        test_episodes=1,
        test_pushes=4,
        minutes=None,
        plateau=None,
        kinet_steps=3,
        baseline_steps=3,
        plan_episodes=3,
        plan_steps=3,
        batch_size=4,
        seeds=(0, 1),
        views=("top", "angled"),
        mpc_objects=(1, 2),
        mpc_geometries=("train", "ood"),
        mpc_episodes=1,
        mpc_steps=2,
        long_steps=3,
        long_from=2,
        oracle_episodes=1,
        oracle_candidates=4,
        figure_episodes=1,
        figure_steps=2,
        candidates=32,
        jobs=1,
        workers=1,
    ),
    "small": Scale(
        "small",
        train_episodes=60,
        train_pushes=30,
        test_episodes=6,
        test_pushes=30,
        minutes={"keypoints": 8.0, "video": 5.0, "state": 2.0},
        plateau=6,
        kinet_steps=20_000,
        baseline_steps=20_000,
        plan_episodes=300,
        plan_steps=2_400,
        batch_size=32,
        seeds=(0, 1, 2),
        views=("top", "angled"),
        mpc_objects=(1, 2, 3, 4, 5),
        mpc_geometries=("train", "ood"),
        mpc_episodes=12,
        mpc_steps=40,
        long_steps=80,
        long_from=4,
        oracle_episodes=4,
        oracle_candidates=64,
        figure_episodes=12,
        figure_steps=40,
        candidates=256,
        jobs=2,
        workers=2,
    ),
    "paper": Scale(
        "paper",
        train_episodes=8000,
        train_pushes=90,
        test_episodes=800,
        test_pushes=90,
        minutes=None,
        plateau=None,
        kinet_steps=200_000,
        baseline_steps=100_000,
        plan_episodes=8000,
        plan_steps=200_000,
        batch_size=32,
        seeds=(0, 1, 2),
        views=("top", "angled"),
        mpc_objects=(1, 2, 3, 4, 5),
        mpc_geometries=("train", "ood"),
        mpc_episodes=100,
        mpc_steps=40,
        long_steps=80,
        long_from=4,
        oracle_episodes=100,
        oracle_candidates=256,
        figure_episodes=1000,
        figure_steps=40,
        candidates=256,
        jobs=64,
        workers=64,
    ),
}


def scale_named(name: str) -> Scale:
    if name not in SCALES:
        raise ConfigError(f"scale must be one of {', '.join(SCALES)}, got {name!r}")
    return SCALES[name]
