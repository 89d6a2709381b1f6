"""The paper scale on real hardware: the commands that collect its datasets on a Ray cluster and train
each of its runs with torchrun on GPUs, into the folder layout `evaluate` reads (data/<name>,
runs/<run>), and what they cost at the rates measured on this project's machine.

    python -m kinet_manip.evaluate --scale paper --commands --out /data/kinet-paper   # writes commands.sh

Once the datasets and runs are there, `evaluate --scale paper --out /data/kinet-paper --jobs N` finds
them finished and scores and plans on N cores (the MPC runs simulate, so they need CPUs, not GPUs).
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path

from kinet_manip.experiments.scales import family
from kinet_manip.experiments.work import PLAN_OBJECTS, Workspace

# Rates of one core (one torch thread) of the development machine, from the small scale's own units
# (docs/experiments.md says which command measured each): seconds of one core per collected push (3
# blocks, both views at 64 px), training samples per second per model family (the median step of
# Table 1's 42 runs, two at a time on the two cores), and seconds per MPC step per model family (a
# decision of 256 candidates with its push: GraphMPC for the keypoint models, one-step MPC on their own
# predictions for the others; the oracle per candidate it simulates), over the small scale's 74 MPC
# units and 20 oracle units of the test split, two at a time.
CORE_S_PER_PUSH = 0.126
SAMPLES_PER_S = {"keypoints": 97.6, "video": 38.2, "state": 1433.0}
MPC_S_PER_STEP = {"keypoints": 0.15, "video": 0.55, "state": 0.17}
ORACLE_S_PER_CANDIDATE = 0.0156


@dataclass(frozen=True)
class Cost:
    """One kind of unit: how many, what each does, and core-hours at the measured rates."""

    what: str
    units: int
    each: str
    core_hours: float


def training_runs(ws: Workspace) -> list[tuple[str, str, int, str]]:
    """(model, view, seed, data) of every run the five experiments train."""
    from kinet_manip.experiments.tables import (
        FIGURE3A_MODELS,
        FIGURE6_MODELS,
        TABLE1_MODELS,
        TABLE2_MODELS,
        figure3a_data,
    )

    s = ws.scale
    runs = [(m, v, seed, "blocks") for m in TABLE1_MODELS for v in s.views for seed in s.seeds]
    runs += [(m, v, 0, "blocks-plan") for m in TABLE2_MODELS for v in s.views] + [
        (m, "top", 0, figure3a_data(m)) for m in FIGURE3A_MODELS
    ]
    runs += [("kinet", "top", 0, "blocks-random-plan")] + [(m, "top", 0, "ycb-plan") for m in FIGURE6_MODELS]
    return list(dict.fromkeys(runs))


DATASETS = ("blocks", "blocks-dev", "blocks-test", "blocks-plan", "blocks-random-plan", "ycb-plan")


def collect_command(ws: Workspace, name: str, ray_address: str, workers: int) -> str:
    c = ws.dataset_config(name)
    w = c.world
    argv = [
        "python",
        "-m",
        "kinet_manip.collect",
        "--backend",
        "ray",
        "--ray-address",
        ray_address,
        "--workers",
        str(workers),
        "--arena",
        w.arena,
        "--background",
        w.background,
        "--cameras",
        ",".join(w.cameras),
        "--image-size",
        str(w.image_size),
        "--episodes",
        str(c.episodes),
        "--objects",
        f"{c.objects[0]}-{c.objects[1]}",
        "--pushes",
        str(c.pushes),
        "--seed",
        str(c.seed),
        "--out",
        str(ws.out / "data" / name),
    ]
    if w.arena == "ycb" and w.ycb_root is not None:  # else collect reads $KINET_YCB_ROOT
        argv += ["--ycb-root", str(w.ycb_root)]
    return shlex.join(argv)


def train_command(ws: Workspace, run: tuple[str, str, int, str], gpus: int) -> str:
    model, view, seed, data = run
    c = ws.train_config(
        model, view, seed, data, ws.out / "data" / data, ws.out / "runs" / ws.run_name(model, data, view, seed)
    )
    argv = [
        "torchrun",
        "--nproc_per_node",
        str(gpus),
        "-m",
        "kinet_manip.train",
        "--data",
        str(c.data),
        "--out",
        str(c.out),
        "--model",
        model,
        "--camera",
        view,
        "--seed",
        str(seed),
        "--max-steps",
        str(c.max_steps),
        "--epochs",
        str(c.epochs),
        "--batch-size",
        str(c.batch_size),
        "--checkpoint-every",
        str(c.checkpoint_every),
        "--device",
        "cuda",
    ]
    if hasattr(c.model, "keypoints"):
        argv += ["--keypoints", str(c.model.keypoints)]
    if getattr(c.model, "push_messages", False):
        argv += ["--push-messages"]
    if c.plateau is not None:
        argv += ["--plateau", str(c.plateau)]
    return shlex.join(argv)


def commands(ws: Workspace, ray_address: str = "auto", workers: int = 64, gpus: int = 8) -> list[str]:
    """The collection commands (one Ray job each), then one torchrun command per training run; each
    resumes where it stopped when given --resume, so a preempted job reruns with it."""
    return [collect_command(ws, name, ray_address, workers) for name in DATASETS] + [
        train_command(ws, run, gpus) for run in training_runs(ws)
    ]


def cost(ws: Workspace) -> list[Cost]:
    """Core-hours of each kind of unit at the measured rates. Training on a GPU runs faster by a factor
    not measured here (the project's machines have no GPU); the CPU figure bounds it from above."""
    s = ws.scale
    pushes = sum(ws.dataset_config(n).episodes * ws.dataset_config(n).pushes for n in DATASETS)
    rows = [Cost("collection", len(DATASETS), f"{pushes:,} pushes in all", pushes * CORE_S_PER_PUSH / 3600)]
    for planning in (False, True):
        for kind in ("keypoints", "video", "state"):
            runs = [r for r in training_runs(ws) if family(r[0]) == kind and (r[3] in PLAN_OBJECTS) == planning]
            if not runs:
                continue
            cap, budget = ws.step_cap(runs[0][0], runs[0][3]), ws.budget(runs[0][0], runs[0][3])
            seconds = cap * s.batch_size / SAMPLES_PER_S[kind]
            each = f"{cap:,} steps of {s.batch_size}" if budget is None else f"at most {budget:g} minutes"
            if budget is not None:
                seconds = min(seconds, 60 * budget)
            where = "the planning collections" if planning else "Table 1's collection"
            rows.append(Cost(f"training, {kind} models, {where}", len(runs), each, len(runs) * seconds / 3600))
    from kinet_manip.experiments.tables import FIGURE3A_MODELS, FIGURE6_MODELS, TABLE2_MODELS

    def per_step(models) -> float:
        return sum(MPC_S_PER_STEP[family(m)] for m in models)

    cells = len(s.views) * len(s.mpc_geometries) * len(s.mpc_objects)
    steps = sum(s.steps_for(n) for n in s.mpc_objects) * len(s.views) * len(s.mpc_geometries) // cells
    table2 = cells * s.mpc_episodes * steps * per_step(TABLE2_MODELS)
    oracle = (
        cells * s.oracle_episodes * steps * (MPC_S_PER_STEP["keypoints"] + s.oracle_candidates * ORACLE_S_PER_CANDIDATE)
    )
    lines = [*FIGURE3A_MODELS, *("kinet",) * 3, *FIGURE6_MODELS * len(s.mpc_objects)]
    figures = s.figure_episodes * s.figure_steps * per_step(lines)
    rows += [
        Cost(
            f"Table 2 MPC ({', '.join(TABLE2_MODELS)})",
            len(TABLE2_MODELS) * cells,
            f"{s.mpc_episodes} episodes of ~{steps} steps",
            table2 / 3600,
        ),
        Cost(
            "Table 2 oracle",
            cells,
            f"{s.oracle_episodes} episodes, {s.oracle_candidates} candidates a step",
            oracle / 3600,
        ),
        Cost(
            "Figures 3 and 6 MPC", len(lines), f"{s.figure_episodes} episodes of {s.figure_steps} steps", figures / 3600
        ),
    ]
    return rows


def cost_table(rows: list[Cost]) -> str:
    lines = ["| units | how many | each | core-hours here |", "|---|---|---|---|"]
    lines += [f"| {r.what} | {r.units} | {r.each} | {r.core_hours:,.1f} |" for r in rows]
    lines.append(f"| all | | | {sum(r.core_hours for r in rows):,.1f} |")
    return "\n".join(lines)


def script(ws: Workspace, ray_address: str, workers: int, gpus: int) -> str:
    """commands.sh: every command in order, the cost table as a comment, and the evaluation to run last."""
    header = [
        "#!/bin/sh",
        f"# The {ws.scale.name} scale on a cluster (kinet_manip.experiments.cluster). Cost at the rates "
        "measured on one core of the development machine:",
        *("# " + line for line in cost_table(cost(ws)).splitlines()),
        "set -e",
    ]
    last = shlex.join(
        ["python", "-m", "kinet_manip.evaluate", "--scale", ws.scale.name, "--out", str(ws.out), "--jobs", str(workers)]
    )
    return "\n".join(header + commands(ws, ray_address, workers, gpus) + [last]) + "\n"


def write_script(ws: Workspace, path: Path, ray_address: str, workers: int, gpus: int) -> Path:
    from kinet_manip.runfolder import atomic_write

    atomic_write(path, script(ws, ray_address, workers, gpus))
    return path
