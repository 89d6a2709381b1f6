"""The paper's tables and figures from a Workspace: each writes <name>.json, <name>.md and, for
curves, <name>.png into the workspace folder, and returns its markdown.

    table1     single-step object position error (mm), 7 models x 2 views, mean +- std over seeds
    table2     distance to goal after MPC, 1-5 objects x train / ood geometry, kinet, kinet-deterministic, forw
    figure3a   distance to goal against step: kinet (GraphMPC), visin, forwinv, forw (MPC on their predictions)
    figure3b   kinet trained on the fixed table, tested on random tables, and trained on random tables
    figure6    kinet and the V-CDN-style vcdn on YCB objects, trained on 3, tested on 1-5
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from kinet_manip.runfolder import atomic_write, write_json_atomic
from kinet_manip.experiments import paper
from kinet_manip.experiments.work import Workspace

TABLE1_MODELS = ("forw", "forwinv", "in", "visin", "kinet", "kinet-deterministic", "kinet-no-ctr")
SUPERVISION = {"forw": "Img", "forwinv": "Img", "in": "GT state", "visin": "GT state + Img", "kinet": "Img",
               "kinet-deterministic": "Img", "kinet-no-ctr": "Img"}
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
    result.update(experiment=name, scale=ws.scale.name, seconds=ws.seconds_used())
    markdown += f"\nCompute here: {result['seconds']:.0f} s (its datasets, training and runs, over every sitting).\n"
    write_json_atomic(ws.out / f"{name}.json", result)
    atomic_write(ws.out / f"{name}.md", markdown)
    return markdown


def table1(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    rows: dict = {}
    for model in TABLE1_MODELS:
        rows[model] = {}
        for view in s.views:
            scores = [ws.test_score(model, view, seed) for seed in s.seeds]
            mean, std = mean_std([r["position_error_mm"] for r in scores])
            rows[model][view] = {"mean_mm": mean, "std_mm": std, "per_seed_mm": [r["position_error_mm"] for r in scores],
                                 "nothing_moves_mm": mean_std([r["nothing_moves_mm"] for r in scores])[0],
                                 "on_object": mean_std([r.get("on_object") for r in scores])[0],
                                 "coverage": mean_std([r.get("coverage") for r in scores])[0],
                                 "pushed_objects": scores[0]["pushed_objects"]}
    views = s.views
    lines = [f"Table 1: single-step object position error on pushed objects (mm, learn/metrics.py), best.pt of each run "
             f"on {_plural(s.test_episodes, 'unseen test episode')}, mean ± std over seeds {', '.join(map(str, s.seeds))}. "
             "Paper: Table 1 as printed (x1e-3, its own units).", "",
             "| model | supervision | " + " | ".join(f"{v} (mm)" for v in views) + " | " + " | ".join(f"paper {v}" for v in views) + " |",
             "|---|---|" + "---|" * (2 * len(views))]
    for model in TABLE1_MODELS:
        ours = " | ".join(_pm(rows[model][v]["mean_mm"], rows[model][v]["std_mm"]) for v in views)
        theirs = " | ".join(_paper(paper.TABLE1[model].get(v)) for v in views)
        lines.append(f"| {model} | {SUPERVISION[model]} | {ours} | {theirs} |")
    nothing = " | ".join(f"{rows['kinet'][v]['nothing_moves_mm']:.1f}" for v in views)
    lines.append(f"| nothing moves | — | {nothing} | " + " | ".join("—" for _ in views) + " |")
    kinet = "; ".join(f"{v}: on object {rows['kinet'][v]['on_object']:.2f}, coverage {rows['kinet'][v]['coverage']:.2f}"
                      for v in views if rows["kinet"][v]["on_object"] is not None and math.isfinite(rows["kinet"][v]["on_object"]))
    if kinet:
        lines += ["", f"KINet's keypoints on the test episodes: {kinet}."]
    return _write(ws, "table1", {"rows": rows, "views": list(views), "seeds": list(s.seeds)}, "\n".join(lines) + "\n")


def table2(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    cells: dict = {}
    lines = [f"Table 2: mean distance to goal (mm) after {s.mpc_steps} MPC steps, {_plural(s.mpc_episodes, 'episode')} per cell (± over "
             "episodes); every model trained on 3 blocks (train geometry), seed 0. Paper: Table 2 as printed (x1e-3, its "
             "own units, 40 or 80 steps)."]
    for view in s.views:
        cells[view] = {}
        header = " | ".join(f"{m} {g}" for m in TABLE2_MODELS for g in s.mpc_geometries)
        starts_header = " | ".join(f"start {g}" for g in s.mpc_geometries)
        lines += ["", f"**{view} view**", "", f"| objects | {starts_header} | {header} | paper kinet train | paper forw train |",
                  "|---|" + "---|" * (len(TABLE2_MODELS) * len(s.mpc_geometries) + len(s.mpc_geometries) + 2)]
        for n in s.mpc_objects:
            row, starts = [], {g: [] for g in s.mpc_geometries}
            for model in TABLE2_MODELS:
                run = ws.trained(model, view, 0)
                for g in s.mpc_geometries:
                    r = ws.mpc(run, objects=n, geometry=g, view=view)
                    cells[view].setdefault(model, {}).setdefault(g, {})[n] = {
                        "final_mm": r["final_mm"], "std_mm": r["std_distance_mm"][-1], "start_mm": r["start_mm"],
                        "success_rate": r["success_rate"], "mean_distance_mm": r["mean_distance_mm"]}
                    row.append(_pm(r["final_mm"], r["std_distance_mm"][-1], 0))
                    starts[g].append(r["start_mm"])
            refs = " | ".join(_paper(paper.table2(view, m, "train", n)) for m in ("kinet", "forw"))
            start = " | ".join(f"{np.mean(v):.0f}" for v in starts.values())
            lines.append(f"| {n} | {start} | {' | '.join(row)} | {refs} |")
    return _write(ws, "table2", {"cells": cells}, "\n".join(lines) + "\n")


def _curves(ws: Workspace, name: str, title: str, lines: dict[str, dict], caption: str) -> str:
    from kinet_manip.planning.report import plot_distance

    plot_distance({"planners": lines}, ws.out / f"{name}.png", title)
    md = [caption, "", "| line | episodes | start (mm) | final (mm) | change | success |", "|---|---|---|---|---|---|"]
    for label, r in lines.items():
        change = 1.0 - r["final_mm"] / r["start_mm"] if r["start_mm"] else 0.0
        md.append(f"| {label} | {r['episodes']} | {r['start_mm']:.0f} | {r['final_mm']:.0f} ± {r['std_distance_mm'][-1]:.0f} | "
                  f"{100 * abs(change):.0f}% {'closer' if change >= 0 else 'further'} | {100 * r['success_rate']:.0f}% |")
    keep = ("episodes", "mean_distance_mm", "std_distance_mm", "start_mm", "final_mm", "success_rate")
    return _write(ws, name, {"lines": {k: {f: v[f] for f in keep} for k, v in lines.items()}}, "\n".join(md) + f"\n\n![{name}]({name}.png)\n")


def figure3a(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    lines = {m: ws.mpc(ws.trained(m, "top", 0), episodes=s.figure_episodes, steps=s.figure_steps) for m in FIGURE3A_MODELS}
    return _curves(ws, "figure3a", "3 blocks, top view", lines,
                   "Figure 3(a): mean distance to goal against MPC step, 3 blocks, top view. kinet plans with GraphMPC; "
                   "the baselines with one-step MPC on their own predictions, from candidates anchored at the true object "
                   "positions (planning.object_scoring).")


def figure3b(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    fixed, random_trained = ws.trained("kinet", "top", 0), ws.trained("kinet", "top", 0, data="blocks-random")
    e, t = s.figure_episodes, s.figure_steps
    lines = {"fixed_train": ws.mpc(fixed, episodes=e, steps=t),
             "rand_test": ws.mpc(fixed, background="random", episodes=e, steps=t),
             "rand_train": ws.mpc(random_trained, background="random", episodes=e, steps=t)}
    return _curves(ws, "figure3b", "kinet, 3 blocks, top view: table backgrounds", lines,
                   "Figure 3(b): kinet trained on the fixed white table and planning on it (fixed_train), the same model "
                   "on random table textures (rand_test), and kinet trained and planning on random textures (rand_train).")


def figure6(ws: Workspace) -> str:
    ws.used.clear()
    s = ws.scale
    runs = {m: ws.trained(m, "top", 0, data="ycb") for m in FIGURE6_MODELS}
    lines = {f"{m}, {_plural(n, 'object')}": ws.mpc(runs[m], arena="ycb", objects=n, episodes=s.figure_episodes, steps=s.figure_steps)
             for m in FIGURE6_MODELS for n in s.mpc_objects}
    return _curves(ws, "figure6", "kinet and vcdn on YCB objects, trained on 3", lines,
                   "Figure 6: kinet and vcdn (the paper's V-CDN adaptation: the same keypoint detector, a graph of "
                   "keypoint positions alone, the push's encoding added to every node), trained on 3 YCB objects, "
                   "GraphMPC on 1-5 objects, top view (mean distance per object).")


EXPERIMENTS: dict[str, Callable[[Workspace], str]] = {
    "table1": table1, "table2": table2, "figure3a": figure3a, "figure3b": figure3b, "figure6": figure6}
