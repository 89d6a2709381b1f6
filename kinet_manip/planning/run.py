"""A whole `python -m kinet_manip.plan` run: output folder, resume, every planner on the same episodes,
then summary.json and distance.png.

    out/config.json               the PlanConfig
    out/<planner>/episode_*.mcap  closed-loop episodes (episode contract + planning topics), dataset.json
    out/<planner>/episode_*.png   goal, start and final image of each episode, side by side
    out/summary.json              per planner: distance curve, its spread, reduction, success, planning time
    out/distance.png              mean distance to goal against step, one line per planner (paper Figure 3)

A finished episode is never redone: --resume reads it back from its file, so a crash costs at most the
episode in progress (its .partial file is removed). The summary also holds every other planner whose
episodes an earlier run of the folder finished, so planners can be planned one run at a time (the
oracle, say, long after GraphMPC) and still be compared on the same scenes.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from kinet_manip.collection.config import CollectConfig
from kinet_manip.data import schema as S
from kinet_manip.data.dataset_index import DatasetIndex, write_index
from kinet_manip.errors import DatasetError, EpisodeError
from kinet_manip.model.kinet import KINet
from kinet_manip.planning.closed_loop import EpisodeOutcome, write_episode
from kinet_manip.planning.config import PLANNER_NAMES, PlanConfig
from kinet_manip.planning.report import change_text, outcome_from_episode, plot_distance, summarise
from kinet_manip.runfolder import RunLock, is_empty, refuse_if_busy, write_json_atomic
from kinet_manip.settings import differences
from kinet_manip.viz.sheets import save_sheet, sheet

CONFIG = "config.json"
SUMMARY = "summary.json"
PLOT = "distance.png"


def prepare_output(config: PlanConfig, resume: bool) -> None:
    """Refuse a file, a non-empty folder without --resume, or a resume with other settings; writes nothing."""
    out = config.out
    if out.exists() and not out.is_dir():
        raise DatasetError(f"--out {out} is a file, not a folder")
    refuse_if_busy(out)
    if not out.exists() or is_empty(out):
        return
    if not resume:
        raise DatasetError(f"--out {out} is not empty; pass --resume to continue that run, or choose another folder")
    try:
        previous = PlanConfig.from_json(json.loads((out / CONFIG).read_text())).to_json()
    except (OSError, ValueError, TypeError):
        raise DatasetError(
            f"--resume: {out} holds no readable {CONFIG}, so it is not a run this command wrote"
        ) from None
    differ = differences(previous, config.to_json(), ignore=("episodes", "planners", "out"))
    if differ:
        detail = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in differ.items())
        raise DatasetError(f"--resume: {out} was planned with other settings ({detail})")


def _dataset_config(config: PlanConfig) -> CollectConfig:
    """The dataset.json view of a planner's folder, so `replay --check` verifies it like a collected one."""
    w = config.world
    return CollectConfig(
        world=w, objects=(w.objects, w.objects), episodes=config.episodes, pushes=config.steps, seed=config.seed
    )


def _finished(folder: Path, index: int) -> EpisodeOutcome | None:
    """The outcome of episode `index` if its file exists; DatasetError if it cannot be read (it is left
    alone: files are renamed into place only when complete, so damage came from elsewhere)."""
    from kinet_manip.data.reader import open_episode

    path = folder / S.episode_name(index)
    if not path.is_file():
        return None
    try:
        return outcome_from_episode(open_episode(path, images=False))
    except (EpisodeError, KeyError, TypeError) as exc:
        raise DatasetError(f"--resume: {path} cannot be read back ({exc}); move it away to redo that episode") from None


def run_plan(config: PlanConfig, model: KINet, report: Callable[[str], None] = print) -> dict:
    """Run every planner over episodes 0 .. episodes - 1 (skipping finished ones); returns the summary."""
    from kinet_manip.data.reader import read_raw

    with RunLock(config.out, "python -m kinet_manip.plan"):  # a second plan on this folder stops here
        out = config.out
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / CONFIG, config.to_json())
        outcomes: dict[str, list[EpisodeOutcome]] = {}
        for planner in config.planners:
            folder = out / planner
            folder.mkdir(exist_ok=True)
            for partial in folder.glob(S.PARTIAL_GLOB):
                partial.unlink()
            index = DatasetIndex(config=_dataset_config(config), episodes={})
            outcomes[planner] = []
            for i in range(config.episodes):
                outcome = _finished(folder, i)
                if outcome is None:
                    outcome = write_episode(config, model, planner, i, folder)
                    mean = outcome.distances.mean(axis=1) * 1e3
                    labels = ["goal", f"start {mean[0]:.0f} mm", f"after {len(outcome.pushes)} steps {mean[-1]:.0f} mm"]
                    save_sheet(
                        sheet([outcome.images[k] for k in ("goal", "start", "final")], labels),
                        folder / f"{Path(outcome.path).stem}.png",
                    )
                    done = "done"
                else:
                    done = "found finished"
                index.add_file(Path(outcome.path), read_raw(outcome.path))
                write_index(folder, index)
                outcomes[planner].append(outcome)
                mean = outcome.distances.mean(axis=1) * 1e3
                report(
                    f"{planner} episode {i + 1}/{config.episodes} {done}: {mean[0]:.0f} -> {mean[-1]:.0f} mm "
                    f"({change_text(mean[0], mean[-1])}), {len(outcome.pushes)} steps"
                )
        for planner in PLANNER_NAMES:  # planned into this folder by an earlier run: the same scenes and settings
            if planner not in outcomes and (out / planner).is_dir():
                found = [_finished(out / planner, i) for i in range(config.episodes)]
                if all(outcome is not None for outcome in found):
                    outcomes[planner] = found
        summary = summarise(outcomes)
        summary["config"] = config.to_json()
        write_json_atomic(out / SUMMARY, summary)
        plot_distance(
            summary,
            out / PLOT,
            f"{config.world.objects} {config.world.arena}, {config.world.geometry} geometry, {config.camera} view",
        )
        return summary
