"""Closed-loop results: per-planner distance-to-goal curves, a JSON summary and the Figure 3 style plot.

summary = summarise({"graphmpc": outcomes, "random": others})
plot_distance(summary, out / "distance.png")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kinet_manip.data.schema import TOUCHED
from kinet_manip.learn.metrics import GOAL_TOLERANCE_M, goal_distances
from kinet_manip.planning.closed_loop import EpisodeOutcome


def summarise(outcomes: dict[str, list[EpisodeOutcome]]) -> dict:
    """Per planner: mean object distance to goal after each step (mm), its spread over episodes, the
    share it removed, success (every object within 2 cm), mean planning time per decision, and every
    episode's own record (per step: each object's distance, the executed push, timings)."""
    out: dict = {"success_radius_m": GOAL_TOLERANCE_M, "planners": {}}
    for name, episodes in outcomes.items():
        if not episodes:
            continue
        curves = np.stack([e.distances.mean(axis=1) for e in episodes]) * 1e3  # (E, T + 1) mm
        start, final = curves[:, 0], curves[:, -1]
        plan = [t for e in episodes for t in e.timing.get("plan", [])]
        out["planners"][name] = {
            "episodes": len(episodes),
            "steps": curves.shape[1] - 1,
            "mean_distance_mm": curves.mean(axis=0).round(3).tolist(),
            "std_distance_mm": curves.std(axis=0).round(3).tolist(),
            "start_mm": round(float(start.mean()), 3),
            "final_mm": round(float(final.mean()), 3),
            "reduction": round(reduction(float(start.mean()), float(final.mean())), 4),
            "success_rate": round(float(np.mean([e.success for e in episodes])), 4),
            "no_push_steps": int(sum(p is None for e in episodes for p in e.pushes)),
            "touched_steps": int(sum(len(e.touched) for e in episodes)),
            "plan_ms_mean": round(1e3 * float(np.mean(plan)), 3) if plan else None,
            "episode_files": [e.path for e in episodes],
            "per_episode": [e.to_json() for e in episodes],
        }
    return out


def reduction(start: float, final: float) -> float:
    """The share of the distance to goal removed (negative when it grew)."""
    return 1.0 - final / start if start > 0 else 0.0


def change_text(start_mm: float, final_mm: float) -> str:
    """'57% closer' or '12% further': how the mean distance to goal changed."""
    share = reduction(start_mm, final_mm)
    return f"{100 * share:.0f}% closer" if share >= 0 else f"{-100 * share:.0f}% further"


def plot_distance(summary: dict, out_png: Path, title: str = "") -> Path:
    """Mean distance to goal against step, one line per planner with a +-1 std band; written atomically."""
    from matplotlib.ticker import MaxNLocator

    from kinet_manip.figures import new_figure, save_png

    fig = new_figure(6.0, 4.0)
    ax = fig.subplots()
    for i, (name, s) in enumerate(summary["planners"].items()):
        mean, std = np.array(s["mean_distance_mm"]), np.array(s["std_distance_mm"])
        steps = np.arange(len(mean))
        ax.plot(steps, mean, color=f"C{i}", label=f"{name} ({s['episodes']} episodes)")
        ax.fill_between(steps, mean - std, mean + std, color=f"C{i}", alpha=0.2, linewidth=0)
    ax.set_xlabel("step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("mean distance to goal (mm)")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title)
    return save_png(fig, out_png)


def outcome_from_episode(ep) -> EpisodeOutcome:
    """Rebuild an EpisodeOutcome from a finished planning episode file (data.reader.Episode), e.g. on --resume."""
    log = ep.planning
    before = [np.asarray(s["distances_before"], dtype=float) for s in log.steps]
    final = goal_distances(ep.boundary_poses[-1], log.goal_poses)
    pushes = [
        None if s["chosen"] is None else [round(float(v), 3) for v in s["candidates"][s["chosen"]]] for s in log.steps
    ]
    timing = {"plan": [float(s["plan_seconds"]) for s in log.steps]}
    executed_steps = [
        k for k, s in enumerate(log.steps) if s["chosen"] is not None
    ]  # the executed pushes' steps, in order
    reasons = [r for r, done in zip(ep.pushes.reasons, ep.pushes.executed) if done]
    touched = [k for k, r in zip(executed_steps, reasons) if r == TOUCHED]
    meta = ep.metadata
    return EpisodeOutcome(
        meta["planning"]["planner"],
        int(meta["index"]),
        int(meta["seed"]),
        np.array([*before, final]),
        pushes,
        touched,
        timing,
        str(ep.path),
    )
