"""The generalisation suite: every scene kind of the paper's Table 2, Figure 3(b) and Figure 6, planned on
the same scenes with the shipped model that fits each, into one table and one figure.

    python -m kinet_manip.plan --suite generalisation --out logs/plan/suite
    python -m kinet_manip.plan --suite generalisation --out logs/plan/suite --planner graphmpc,oracle
        # continues the folder
    python -m kinet_manip.plan --suite generalisation --out logs/plan/suite --table   # the table of what it holds

    out/<condition>/seed<s>/       one `plan` run folder per condition and plan seed (resumable)
    out/generalisation.json        per condition: distances, share removed, successes, each planner
    out/generalisation.md          the table, each condition beside its target
    out/generalisation.png         mean distance to goal against step, one line per condition

Scenes: plan seeds 0 and 1, six episodes each (twelve per condition); 40 steps, 80 for 4 and 5 objects
as the paper's Table 2. A condition without a model of its own kind is planned zero-shot with the blocks
model and says so; one whose camera has no shipped model is listed as not run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinet_manip.errors import CheckpointError, ConfigError, KinetError
from kinet_manip.planning.config import PLANNER_NAMES, PlanConfig
from kinet_manip.planning.report import change_text, reduction
from kinet_manip.runfolder import atomic_write, write_json_atomic
from kinet_manip.settings import distinct
from kinet_manip.sim.config import WorldConfig

PROG = "python -m kinet_manip.plan --suite generalisation"
SUITES = ("generalisation",)
SEEDS = (0, 1)
EPISODES = 6
ORACLE_CUT = 0.8  # GraphMPC's share of the distance removed, against the oracle's on the same scenes


@dataclass(frozen=True)
class Condition:
    """One row of the table: a scene kind, its steps, its model's kind and its targets (None: reported only).

    world: WorldConfig fields; model: the (arena, background, camera) of the shipped model to plan with."""

    name: str
    label: str
    world: dict = field(default_factory=dict)
    steps: int = 40
    model: tuple[str, str, str] | None = None
    closer: float | None = None  # at least this share of the distance removed
    solved: int | None = None  # at least this many of the twelve scenes with every object within 2 cm

    def world_config(self, ycb_root: Path | None) -> WorldConfig:
        world = {"cameras": ("top",)} | self.world
        return WorldConfig(**world, ycb_root=ycb_root if world.get("arena") == "ycb" else None)

    def model_kind(self) -> tuple[str, str, str]:
        w = self.world
        return self.model or (w.get("arena", "blocks"), w.get("background", "fixed"), w.get("cameras", ("top",))[0])


CONDITIONS = (
    Condition("blocks-3", "3 blocks", {"objects": 3}, closer=0.85, solved=9),
    Condition("blocks-1", "1 block", {"objects": 1}, closer=0.80),
    Condition("blocks-2", "2 blocks", {"objects": 2}, closer=0.80),
    Condition("blocks-4", "4 blocks, 80 steps", {"objects": 4}, steps=80, closer=0.80),
    Condition("blocks-5", "5 blocks, 80 steps", {"objects": 5}, steps=80, closer=0.70, solved=4),
    Condition("shapes-3", "held-out shapes, 3 objects", {"objects": 3, "geometry": "ood"}, closer=0.70),
    Condition("random-3", "random tables, 3 blocks", {"objects": 3, "background": "random"}, closer=0.70),
    Condition(
        "random-3-plain-model",
        "random tables, 3 blocks, plain-table model",
        {"objects": 3, "background": "random"},
        model=("blocks", "fixed", "top"),
    ),
    Condition("ycb-1", "1 YCB object", {"arena": "ycb", "objects": 1}),
    Condition("ycb-2", "2 YCB objects", {"arena": "ycb", "objects": 2}),
    Condition("ycb-3", "3 YCB objects", {"arena": "ycb", "objects": 3}, closer=0.60),
    Condition("ycb-4", "4 YCB objects, 80 steps", {"arena": "ycb", "objects": 4}, steps=80),
    Condition("ycb-5", "5 YCB objects, 80 steps", {"arena": "ycb", "objects": 5}, steps=80),
    Condition("angled-3", "the angled view, 3 blocks", {"objects": 3, "cameras": ("angled",)}, closer=0.60),
)


def condition_row(name: str, label: str, runs: list[dict], model: str, fits: bool) -> dict:
    """One condition's results over its runs (summary.json of each seed): per planner the mean distance
    curve, the share removed and the successes, and GraphMPC's cut as a share of the oracle's."""
    row: dict = {"condition": name, "label": label, "model": model, "fits": fits, "planners": {}}
    planners = [p for p in runs[0]["planners"] if all(p in run["planners"] for run in runs)] if runs else []
    for planner in planners:
        episodes = [e for run in runs for e in run["planners"][planner]["per_episode"]]
        curves = np.stack([e["mean_distance_mm"] for e in episodes])  # (E, T + 1)
        start, final = float(curves[:, 0].mean()), float(curves[:, -1].mean())
        row["planners"][planner] = {
            "episodes": len(episodes),
            "start_mm": round(start, 2),
            "final_mm": round(final, 2),
            "closer": round(reduction(start, final), 4),
            "solved": int(sum(e["success"] for e in episodes)),
            "mean_distance_mm": curves.mean(axis=0).round(3).tolist(),
            "touched_steps": int(sum(len(e.get("touched", [])) for e in episodes)),
        }
    if "graphmpc" in row["planners"] and "oracle" in row["planners"]:
        oracle = row["planners"]["oracle"]["closer"]
        row["oracle_cut"] = round(row["planners"]["graphmpc"]["closer"] / oracle, 3) if oracle > 0 else None
    elif "graphmpc" in row["planners"]:
        # no oracle can remove more than all of the distance, so its share is at least GraphMPC's cut
        row["oracle_cut_at_least"] = round(row["planners"]["graphmpc"]["closer"], 3)
    return row


def markdown(rows: list[dict], skipped: dict[str, str]) -> str:
    """The table: one line per condition, GraphMPC beside its target and (when run) the oracle."""
    by_name = {c.name: c for c in CONDITIONS}
    lines = [
        (
            "| condition | model | GraphMPC closer | target | within 2 cm | oracle closer | "
            "GraphMPC / oracle | touched steps |"
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        c = by_name[row["condition"]]
        g = row["planners"].get("graphmpc")
        o = row["planners"].get("oracle")
        target = (f">= {100 * c.closer:.0f}%" if c.closer is not None else "reported") + (
            f", >= {c.solved} solved" if c.solved else ""
        )
        if g and c.closer is not None:
            met = g["closer"] >= c.closer and g["solved"] >= (c.solved or 0)
            target += f": {'met' if met else 'missed'}"
            if not met and g["closer"] < c.closer:  # cut down, not rounded: 69.96% reads as 69.9%, not 70%
                target += f" ({math.floor(1000 * g['closer']) / 10:.1f}%)"
        closer = change_text(g["start_mm"], g["final_mm"]) if g else "not run"
        solved = f"{g['solved']} / {g['episodes']}" if g else ""
        oracle = f"{change_text(o['start_mm'], o['final_mm'])}, {o['solved']} / {o['episodes']}" if o else "not run"
        cut, bound = row.get("oracle_cut"), row.get("oracle_cut_at_least")
        if cut is not None:
            cut = f"{cut:.3f} ({'met' if cut >= ORACLE_CUT else 'below'} the target {ORACLE_CUT})"
        elif bound is not None and bound >= ORACLE_CUT:
            cut = f"at least {bound:.3f}, whatever the oracle does (met the target {ORACLE_CUT})"
        else:
            cut = ""
        model = row["model"] + ("" if row["fits"] else " (zero-shot)")
        lines.append(
            f"| {row['label']} | {model} | {closer} | {target} | {solved} | {oracle} | {cut} | "
            f"{g['touched_steps'] if g else ''} |"
        )
    for name, why in skipped.items():
        lines.append(f"| {by_name[name].label} | none | not run: {why} | | | | | |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], out_png: Path) -> Path:
    """Mean distance to goal against step, GraphMPC, one line per condition."""
    from matplotlib.ticker import MaxNLocator

    from kinet_manip.figures import new_figure, save_png

    fig = new_figure(7.5, 4.5)
    ax = fig.subplots()
    for i, row in enumerate(rows):
        g = row["planners"].get("graphmpc")
        if g is None:
            continue
        curve = np.array(g["mean_distance_mm"])
        ax.plot(np.arange(len(curve)), curve, color=f"C{i % 10}", linestyle="-" if i < 10 else "--", label=row["label"])
    ax.set_xlabel("step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("mean distance to goal (mm)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", ncol=2)
    ax.set_title("GraphMPC, twelve scenes per condition")
    return save_png(fig, out_png)


def finished_row(out: Path, c: Condition, seeds: tuple[int, ...]) -> dict | None:
    """Condition c's row from the runs `out` holds (each seed's summary.json), planning nothing; None
    unless every seed has one. The model is the one the runs used; it fits if it is c's shipped model."""
    from kinet_manip.export import shipped_for
    from kinet_manip.planning.run import SUMMARY

    summaries = [out / c.name / f"seed{seed}" / SUMMARY for seed in seeds]
    if not all(f.is_file() for f in summaries):
        return None
    runs = [json.loads(f.read_text()) for f in summaries]
    used = Path(runs[0]["config"]["checkpoint"]).name
    try:
        path, fits = shipped_for(*c.model_kind())
    except CheckpointError:
        return condition_row(c.name, c.label, runs, used, False)
    return condition_row(c.name, c.label, runs, used, fits and path.name == used)


def run_suite(
    out: Path,
    planners: tuple[str, ...],
    names: tuple[str, ...],
    ycb_root: Path | None,
    seeds: tuple[int, ...] = SEEDS,
    episodes: int = EPISODES,
    candidates: int | None = None,
    steps: int | None = None,
    report=print,
    plan: bool = True,
) -> dict:
    """Plan every named condition (resuming finished episodes) and write the table, the figure and the JSON.
    steps: every condition's steps instead of its own (a quick look; the table's targets assume their own).
    plan False: plan nothing; the table holds each condition whose every seed has a finished run in `out`
    (its summary.json), with the planners all its seeds ran (the oracle, say, only where it was run)."""
    from kinet_manip.export import shipped_for
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.planning.run import prepare_output, run_plan

    models: dict[Path, object] = {}
    rows, skipped = [], {}
    for c in (c for c in CONDITIONS if c.name in names):
        if not plan:
            row = finished_row(out, c, seeds)
            if row is None:
                skipped[c.name] = f"not planned in {out} for every seed"
            else:
                rows.append(row)
            continue
        if c.world.get("arena") == "ycb" and ycb_root is None:
            skipped[c.name] = "no YCB root (--ycb-root or $KINET_YCB_ROOT)"
            continue
        try:
            path, fits = shipped_for(*c.model_kind())
        except CheckpointError as exc:
            skipped[c.name] = str(exc).split(";")[0]
            continue
        if path not in models:
            models[path] = load_trained_model(path)[0]
        runs = []
        for seed in seeds:
            config = PlanConfig(
                checkpoint=path,
                out=out / c.name / f"seed{seed}",
                world=c.world_config(ycb_root),
                steps=steps or c.steps,
                episodes=episodes,
                planners=planners,
                candidates=candidates,
                seed=seed,
            )
            prepare_output(config, resume=True)
            report(f"{c.name}, plan seed {seed}: {episodes} episodes x {c.steps} steps with {path.name}")
            runs.append(run_plan(config, models[path], report))
        row = condition_row(c.name, c.label, runs, path.name, fits)
        rows.append(row)
        g = row["planners"]["graphmpc"] if "graphmpc" in row["planners"] else None
        if g:
            report(
                f"{c.label}: {change_text(g['start_mm'], g['final_mm'])}, {g['solved']} / {g['episodes']} within 2 cm"
            )
    result = {"seeds": list(seeds), "episodes_per_seed": episodes, "conditions": rows, "not_run": skipped}
    write_json_atomic(out / "generalisation.json", result)
    atomic_write(out / "generalisation.md", markdown(rows, skipped).encode())
    if rows:
        plot(rows, out / "generalisation.png")
    return result


def parse(argv: list[str]) -> argparse.Namespace:
    """`plan --suite`'s options."""
    from kinet_manip.cli import Parser

    p = Parser.for_command(PROG, __doc__)
    p.add_argument("--suite", choices=SUITES, required=True)
    p.add_argument("--out", type=Path, required=True, help="the suite's folder; a used one is continued")
    p.add_argument(
        "--planner", default="graphmpc", help=f"comma-separated, from {', '.join(PLANNER_NAMES)} (default graphmpc)"
    )
    p.add_argument(
        "--conditions",
        default=",".join(c.name for c in CONDITIONS),
        help="comma-separated, from " + ", ".join(c.name for c in CONDITIONS) + " (default all)",
    )
    p.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="plan seeds, comma-separated (default 0,1)")
    p.add_argument("--episodes", type=int, default=EPISODES, help=f"episodes per plan seed (default {EPISODES})")
    p.add_argument(
        "--candidates", type=int, default=None, help="pushes per decision, every planner the oracle too (default 256)"
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="steps of every condition, for a quick look (default: each its own, 40 or 80)",
    )
    p.add_argument(
        "--ycb-root", type=Path, default=None, help="YCB objects for the ycb conditions (default $KINET_YCB_ROOT)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument(
        "--table",
        action="store_true",
        help="plan nothing: write the table and figure of the runs --out already holds, each planner where it ran",
    )
    return p.parse_args(argv)


def main(argv: list[str]) -> int:
    from kinet_manip.cli import command_line, fail, interrupt_code, ycb_root_option

    args = parse(argv)
    import torch

    torch.set_flush_denormal(True)
    torch.set_num_threads(args.threads)
    try:
        planners = distinct("planner", tuple(args.planner.split(",")), PLANNER_NAMES)
        names = distinct("condition", tuple(args.conditions.split(",")), tuple(c.name for c in CONDITIONS))
        try:
            seeds = tuple(int(s) for s in args.seeds.split(","))
        except ValueError:
            raise ConfigError(f"--seeds must be whole numbers separated by commas, got {args.seeds!r}") from None
        for flag, value in (("--episodes", args.episodes), ("--steps", args.steps), ("--candidates", args.candidates)):
            if value is not None and value < 1:
                raise ConfigError(f"{flag} must be a positive integer, got {value}")
        root = args.ycb_root if args.ycb_root is not None else os.environ.get("KINET_YCB_ROOT")
        ycb_root = None
        if root is not None and any(c.world.get("arena") == "ycb" for c in CONDITIONS if c.name in names):
            ycb_root = ycb_root_option("ycb", Path(root))
        if args.table and not args.out.is_dir():
            raise ConfigError(f"--table: {args.out} is not a suite folder")
        result = run_suite(
            args.out,
            planners,
            names,
            ycb_root,
            seeds,
            args.episodes,
            args.candidates,
            args.steps,
            lambda line: print(line, flush=True),
            plan=not args.table,
        )
    except KeyboardInterrupt as exc:
        again = command_line("python -m kinet_manip.plan", argv)
        print(f"\ninterrupted; finished episodes are kept in {args.out}. Continue with: {again}", file=sys.stderr)
        return interrupt_code(exc)
    except KinetError as exc:
        return fail(PROG, exc)
    print(markdown(result["conditions"], result["not_run"]), end="")
    print(f"table {args.out / 'generalisation.md'}, figure {args.out / 'generalisation.png'}")
    return 0
