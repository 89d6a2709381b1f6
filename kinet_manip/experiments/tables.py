"""The paper's tables and figures from a Workspace: each writes <name>.json, <name>.md and, for
curves, <name>.png into the workspace folder, and returns its markdown.

    table1     single-step object position error (mm), 7 models x 2 views, mean +- std over seeds
    table2     distance to goal after MPC, 1-5 objects x train / ood geometry, kinet, kinet-deterministic, forw
    figure3a   distance to goal against step: kinet (GraphMPC), visin, forwinv, forw (MPC on their predictions)
    figure3b   kinet trained on the fixed table, tested on random tables, and trained on random tables
    figure6    kinet and the V-CDN-style vcdn on YCB objects, trained on 2-4, tested on 1-5

Table 1 trains on the paper's 3-block collection; Table 2 and the figures plan with models trained on the
planning collections (experiments.work.PLAN_OBJECTS: the shipped models' recipe per kind of scene).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from kinet_manip.experiments import paper
from kinet_manip.experiments.work import PLAN_KEYPOINTS, PLAN_OBJECTS, Workspace
from kinet_manip.model.registry import entry
from kinet_manip.runfolder import atomic_write, write_json_atomic

TABLE1_MODELS = ("forw", "forwinv", "in", "visin", "kinet", "kinet-deterministic", "kinet-no-ctr")
TABLE2_MODELS = ("kinet", "kinet-deterministic", "forw")
FIGURE3A_MODELS = ("kinet", "visin", "forwinv", "forw")
FIGURE6_MODELS = ("kinet", "vcdn")


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value); nan for none."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _pm(mean: float, std: float, digits: int = 1) -> str:
    return "—" if not math.isfinite(mean) else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _paper(cell: tuple[float, float] | None) -> str:
    return "—" if cell is None else f"{cell[0]:.3f} ± {cell[1]:.3f}"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _json_safe(value):
    """nan and inf become null, so the file is strict JSON."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write(ws: Workspace, name: str, result: dict, markdown: str) -> str:
    result = _json_safe(result)
    result.update(experiment=name, scale=ws.scale.name, split=ws.split, seconds=ws.seconds_used())
    stem = ws.result_name(name)
    split_use = (
        "held-out collections and scenes no setting was chosen on" if ws.split == "test" else "for choosing settings"
    )
    markdown += (
        f"\nSplit: {ws.split} ({split_use}). "
        f"Compute here: {result['seconds']:.0f} s of one core (its datasets, training and runs, over every sitting).\n"
    )
    write_json_atomic(ws.out / f"{stem}.json", result)
    atomic_write(ws.out / f"{stem}.md", markdown.replace(f"]({name}.png)", f"]({stem}.png)"))
    return markdown


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}" if math.isfinite(a) and math.isfinite(b) and b > 0 else "—"


def table1(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    ws.run_all(
        "trained", [dict(model=m, view=v, seed=seed) for m in TABLE1_MODELS for v in s.views for seed in s.seeds]
    )
    rows: dict = {}
    for model in TABLE1_MODELS:
        rows[model] = {}
        for view in s.views:
            scores = [ws.test_score(model, view, seed) for seed in s.seeds]
            mean, std = mean_std([r["position_error_mm"] for r in scores])
            rows[model][view] = {
                "mean_mm": mean,
                "std_mm": std,
                "per_seed_mm": [r["position_error_mm"] for r in scores],
                "nothing_moves_mm": mean_std([r["nothing_moves_mm"] for r in scores])[0],
                "on_object": mean_std([r.get("on_object") for r in scores])[0],
                "coverage": mean_std([r.get("coverage") for r in scores])[0],
                "pushed_objects": scores[0]["pushed_objects"],
                "steps": [r.get("steps") for r in scores],
                "stopped": [r.get("stopped") for r in scores],
                "train_minutes": [r.get("train_minutes") for r in scores],
                "best_step": [r.get("best_step") for r in scores],
            }
    views = s.views
    held_out = f"blocks-{ws.split}"
    lines = [
        f"Table 1: single-step object position error on pushed objects (mm, learn/metrics.py), best.pt of each run "
        f"on {_plural(s.test_episodes, 'held-out episode')} ({held_out}), "
        f"mean ± std over seeds {', '.join(map(str, s.seeds))}. "
        "Paper: Table 1 as printed (x1e-3, its own units).",
        "",
        "| model | supervision | "
        + " | ".join(f"{v} (mm)" for v in views)
        + " | "
        + " | ".join(f"paper {v}" for v in views)
        + " | steps trained (stopped by) |",
        "|---|---|" + "---|" * (2 * len(views) + 1),
    ]
    for model in TABLE1_MODELS:
        ours = " | ".join(_pm(rows[model][v]["mean_mm"], rows[model][v]["std_mm"]) for v in views)
        theirs = " | ".join(_paper(paper.TABLE1[model].get(v)) for v in views)
        runs = [
            (st, why)
            for v in views
            for st, why in zip(rows[model][v]["steps"], rows[model][v]["stopped"])
            if st is not None
        ]
        trained = (
            f"{min(st for st, _ in runs):,}-{max(st for st, _ in runs):,} "
            f"({', '.join(sorted({w or '?' for _, w in runs}))})"
            if runs
            else "—"
        )
        lines.append(f"| {model} | {entry(model).supervision} | {ours} | {theirs} | {trained} |")
    nothing = " | ".join(f"{rows['kinet'][v]['nothing_moves_mm']:.1f}" for v in views)
    lines.append(f"| nothing moves | — | {nothing} | " + " | ".join("—" for _ in views) + " | — |")
    kinet = "; ".join(
        f"{v}: on object {rows['kinet'][v]['on_object']:.2f}, coverage {rows['kinet'][v]['coverage']:.2f}"
        for v in views
        if rows["kinet"][v]["on_object"] is not None and math.isfinite(rows["kinet"][v]["on_object"])
    )
    if kinet:
        lines += ["", f"KINet's keypoints on the held-out episodes: {kinet}."]
    ratios = "; ".join(
        f"{v}: kinet / forw {_ratio(rows['kinet'][v]['mean_mm'], rows['forw'][v]['mean_mm'])}, "
        f"kinet / forwinv {_ratio(rows['kinet'][v]['mean_mm'], rows['forwinv'][v]['mean_mm'])}, "
        f"kinet / visin {_ratio(rows['kinet'][v]['mean_mm'], rows['visin'][v]['mean_mm'])}"
        for v in views
    )
    lines += ["", f"Ratios of mean errors: {ratios}."]
    return _write(ws, "table1", {"rows": rows, "views": list(views), "seeds": list(s.seeds)}, "\n".join(lines) + "\n")


def _first(summary: dict, episodes: int) -> tuple[float, float]:
    """Mean start and final distance (mm) over a summary's first `episodes` episodes."""
    curves = [e["mean_distance_mm"] for e in summary["per_episode"][:episodes]]
    return float(np.mean([c[0] for c in curves])), float(np.mean([c[-1] for c in curves]))


def table2(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    data = "blocks-plan"
    ws.run_all("trained", [dict(model=m, view=v, seed=0, data=data) for v in s.views for m in TABLE2_MODELS])
    grid = [(v, g, n) for v in s.views for g in s.mpc_geometries for n in s.mpc_objects]
    runs = {(m, v): ws.trained(m, v, 0, data) for v in s.views for m in TABLE2_MODELS}
    lo, hi = PLAN_OBJECTS[data]

    def call(model: str, view: str, geometry: str, objects: int, planner: str = "graphmpc") -> dict:
        return dict(
            run=runs[(model, view)],
            objects=objects,
            geometry=geometry,
            view=view,
            steps=s.steps_for(objects),
            planner=planner,
            episodes=s.oracle_episodes if planner == "oracle" else s.mpc_episodes,
        )

    calls = [call(m, *cell) for cell in grid for m in TABLE2_MODELS] + [
        call("kinet", *cell, planner="oracle") for cell in grid
    ]
    ws.run_all("mpc", sorted(calls, key=lambda c: -c["steps"] * c["episodes"] * (4 if c["planner"] == "oracle" else 1)))
    cells: dict = {}
    k = s.oracle_episodes
    lines = [
        f"Table 2: mean distance to goal (mm) after MPC, {_plural(s.mpc_episodes, 'scene')} per cell (± over scenes), "
        f"{s.mpc_steps} steps ({s.long_steps} from {s.long_from} objects on); every model trained on the planning "
        f"collection ({lo} to {hi} blocks of the train shapes, {s.plan_episodes} episodes; the KINet variants "
        f"{s.plan_steps} steps with {PLAN_KEYPOINTS} keypoints), seed 0, in the view it plans in. The oracle (the "
        f"ceiling: it simulates each of {s.oracle_candidates} candidates) plans the first {_plural(k, 'scene')} of "
        "each cell, beside kinet on the same ones. Paper: Table 2 as printed (x1e-3, its own units)."
    ]
    wins: dict = {}
    for view in s.views:
        cells[view] = {}
        lines += [
            "",
            f"**{view} view**",
            "",
            "| objects | geometry | steps | start | "
            + " | ".join(TABLE2_MODELS)
            + f" | oracle, first {k} | kinet, first {k} "
            "| paper kinet | paper forw |",
            "|---|---|---|---|" + "---|" * (len(TABLE2_MODELS) + 4),
        ]
        for g in s.mpc_geometries:
            for n in s.mpc_objects:
                row = {m: ws.mpc(**call(m, view, g, n)) for m in TABLE2_MODELS}
                oracle = ws.mpc(**call("kinet", view, g, n, "oracle"))
                kinet_first = _first(row["kinet"], k)
                cell = {
                    m: {
                        "final_mm": r["final_mm"],
                        "std_mm": r["std_distance_mm"][-1],
                        "start_mm": r["start_mm"],
                        "success_rate": r["success_rate"],
                        "mean_distance_mm": r["mean_distance_mm"],
                    }
                    for m, r in row.items()
                }
                cell["oracle"] = {
                    "final_mm": oracle["final_mm"],
                    "start_mm": oracle["start_mm"],
                    "success_rate": oracle["success_rate"],
                    "episodes": oracle["episodes"],
                    "kinet_final_mm_same_scenes": kinet_first[1],
                }
                cells[view].setdefault(g, {})[n] = cell
                for m in TABLE2_MODELS[1:]:
                    wins.setdefault((view, m), []).append(row["kinet"]["final_mm"] < row[m]["final_mm"])
                ours = " | ".join(
                    f"{_pm(r['final_mm'], r['std_distance_mm'][-1], 0)} ({100 * r['success_rate']:.0f}%)"
                    for r in row.values()
                )
                refs = " | ".join(_paper(paper.table2(view, m, g, n)) for m in ("kinet", "forw"))
                lines.append(
                    f"| {n} | {g} | {s.steps_for(n)} | {row['kinet']['start_mm']:.0f} | {ours} | "
                    f"{oracle['final_mm']:.0f} "
                    f"({100 * oracle['success_rate']:.0f}%) | {kinet_first[1]:.0f} | {refs} |"
                )
    lines += [
        "",
        "In parentheses: scenes ending with every object within 2 cm of its goal. kinet ends closer to the goal than "
        + "; ".join(f"{m} in {sum(w)} of {len(w)} {v}-view cells" for (v, m), w in wins.items())
        + ".",
    ]
    return _write(
        ws,
        "table2",
        {"cells": cells, "wins": {f"{v}/{m}": sum(w) for (v, m), w in wins.items()}},
        "\n".join(lines) + "\n",
    )


def _curves(ws: Workspace, name: str, title: str, lines: dict[str, dict], caption: str) -> str:
    from kinet_manip.planning.report import plot_distance

    plot_distance({"planners": lines}, ws.out / f"{ws.result_name(name)}.png", title)
    md = [caption, "", "| line | episodes | start (mm) | final (mm) | change | success |", "|---|---|---|---|---|---|"]
    for label, r in lines.items():
        change = 1.0 - r["final_mm"] / r["start_mm"] if r["start_mm"] else 0.0
        md.append(
            f"| {label} | {r['episodes']} | {r['start_mm']:.0f} | "
            f"{r['final_mm']:.0f} ± {r['std_distance_mm'][-1]:.0f} | "
            f"{100 * abs(change):.0f}% {'closer' if change >= 0 else 'further'} | {100 * r['success_rate']:.0f}% |"
        )
    keep = ("episodes", "mean_distance_mm", "std_distance_mm", "start_mm", "final_mm", "success_rate")
    return _write(
        ws,
        name,
        {"lines": {k: {f: v[f] for f in keep} for k, v in lines.items()}},
        "\n".join(md) + f"\n\n![{name}]({name}.png)\n",
    )


def _lines(ws: Workspace, lines: dict[str, tuple[tuple[str, str, int, str], dict]]) -> dict[str, dict]:
    """Each label's MPC summary from its (model, view, seed, data) run and MPC settings: the runs trained,
    then the MPC units planned, `jobs` at a time."""
    s = ws.scale
    ws.run_all("trained", [dict(model=m, view=v, seed=seed, data=d) for (m, v, seed, d), _ in lines.values()])
    calls = {
        label: dict(run=ws.trained(m, v, seed, d), view=v, episodes=s.figure_episodes, steps=s.figure_steps, **mpc)
        for label, ((m, v, seed, d), mpc) in lines.items()
    }
    ws.run_all("mpc", list(calls.values()))
    return {label: ws.mpc(**c) for label, c in calls.items()}


def figure3a_data(model: str) -> str:
    """The collection Figure 3(a)'s `model` trains on: the planning one, or Table 1's 3-block one for a model
    built for one object count (visin)."""
    from kinet_manip.model.registry import fixed_objects

    return "blocks" if fixed_objects(model) else "blocks-plan"


def figure3a(ws: Workspace) -> str:
    ws.used.clear()
    lines = _lines(ws, {m: ((m, "top", 0, figure3a_data(m)), {}) for m in FIGURE3A_MODELS})
    return _curves(
        ws,
        "figure3a",
        "3 blocks, top view",
        lines,
        "Figure 3(a): mean distance to goal against MPC step, 3 blocks, top view; every model trained on the "
        "planning collection but visin, which reads a fixed object count: Table 1's 3-block run. kinet plans with "
        "GraphMPC; "
        "the baselines with one-step MPC on their own predictions, from candidates anchored at the true object "
        "positions (planning.object_scoring).",
    )


def figure3b(ws: Workspace) -> str:
    ws.used.clear()
    fixed, random_trained = ("kinet", "top", 0, "blocks-plan"), ("kinet", "top", 0, "blocks-random-plan")
    lines = _lines(
        ws,
        {
            "fixed_train": (fixed, {}),
            "rand_test": (fixed, {"background": "random"}),
            "rand_train": (random_trained, {"background": "random"}),
        },
    )
    return _curves(
        ws,
        "figure3b",
        "kinet, 3 blocks, top view: table backgrounds",
        lines,
        "Figure 3(b): kinet trained on the fixed white table and planning on it (fixed_train), the same model "
        "on random table textures (rand_test), and kinet trained and planning on random textures (rand_train).",
    )


def figure6(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    lines = _lines(
        ws,
        {
            f"{m}, {_plural(n, 'object')}": ((m, "top", 0, "ycb-plan"), {"arena": "ycb", "objects": n})
            for m in FIGURE6_MODELS
            for n in s.mpc_objects
        },
    )
    return _curves(
        ws,
        "figure6",
        "kinet and vcdn on YCB objects, trained on 2 to 4",
        lines,
        "Figure 6: kinet and vcdn (the paper's V-CDN adaptation: the same keypoint detector, a graph of "
        "keypoint positions alone, the push's encoding added to every node), trained on 2 to 4 YCB objects, "
        "GraphMPC on 1-5 objects, top view (mean distance per object).",
    )


EXPERIMENTS: dict[str, Callable[[Workspace], str]] = {
    "table1": table1,
    "table2": table2,
    "figure3a": figure3a,
    "figure3b": figure3b,
    "figure6": figure6,
}
