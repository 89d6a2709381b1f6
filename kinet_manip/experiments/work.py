"""The resumable units of an evaluation: datasets, training runs, test scores and MPC runs.

Everything lives under one output folder and is skipped once done, so the same command continues
where a previous sitting stopped (a training run resumes from its last checkpoint, an MPC run from its
last finished episode, a dataset from its last finished episode):

    out/data/<name>/                    collected datasets (dataset.json + episodes)
    out/runs/<model>-<data>-<view>-s<seed>/    train runs (last.pt, best.pt, metrics.jsonl, ...)
    out/scores/<run>.json               a run's best.pt scored on the test episodes (learn/metrics.py)
    out/mpc/<run>/<scene>/              plan runs (episodes, summary.json, distance.png)
    out/ledger.jsonl                    seconds each unit took in the sitting that finished it

Two evaluations may share a folder when they ask for disjoint units (e.g. `--only figure6` beside
`--only table1`): every file is written atomically and the ledger is only ever appended to.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from kinet_manip.collection.config import CollectConfig
from kinet_manip.learn.config import TrainConfig
from kinet_manip.model.config import BASELINE_MODELS, model_config
from kinet_manip.planning.config import PlanConfig
from kinet_manip.sim.config import WorldConfig
from kinet_manip.runfolder import write_json_atomic
from kinet_manip.errors import DatasetError
from kinet_manip.experiments.scales import Scale

IMAGE_SIZE = 64
KEYPOINTS = {"blocks": 6, "ycb": 9}  # the paper's K (section 4.3)
MPC_SEED = 100  # MPC scenes are drawn apart from every collected dataset's seeds
LEDGER = "ledger.jsonl"


class Workspace:
    """One evaluation's output folder at one scale; each method returns its unit's result, computing it
    only when it is not there yet."""

    def __init__(self, scale: Scale, out: Path, ycb_root: Path | None = None, log: Callable[[str], None] = print,
                 stream: TextIO | None = None) -> None:
        self.scale, self.out, self.ycb_root, self.log, self.stream = scale, Path(out), ycb_root, log, stream
        self.out.mkdir(parents=True, exist_ok=True)
        self.used: set[str] = set()  # ledger keys of the units asked for since the last reset

    # --- bookkeeping ---------------------------------------------------------------------------------
    def ledger(self) -> dict[str, float]:
        """Seconds per unit key, summed over sittings (a line cut short by a crash is skipped)."""
        path = self.out / LEDGER
        totals: dict[str, float] = {}
        for line in path.read_text().splitlines() if path.is_file() else []:
            try:
                row = json.loads(line)
                totals[row["key"]] = totals.get(row["key"], 0.0) + float(row["seconds"])
            except (ValueError, KeyError, TypeError):
                continue
        return totals

    def seconds_used(self) -> float:
        """Seconds the units in `used` took here, over every sitting (0 for any still unfinished)."""
        ledger = self.ledger()
        return round(sum(ledger.get(k, 0.0) for k in self.used), 1)

    def _record(self, key: str, seconds: float) -> None:
        with open(self.out / LEDGER, "a") as f:  # one short appended line: safe beside another evaluation
            f.write(json.dumps({"key": key, "seconds": round(seconds, 2)}) + "\n")

    # --- datasets ------------------------------------------------------------------------------------
    def dataset_config(self, name: str) -> CollectConfig:
        s = self.scale
        train = dict(episodes=s.train_episodes, pushes=s.train_pushes)
        configs = {
            "blocks": CollectConfig(WorldConfig(cameras=s.views, image_size=IMAGE_SIZE), seed=1, **train),
            "blocks-test": CollectConfig(WorldConfig(cameras=s.views, image_size=IMAGE_SIZE), seed=2, episodes=s.test_episodes,
                                         pushes=s.test_pushes),
            "blocks-random": CollectConfig(WorldConfig(background="random", cameras=("top",), image_size=IMAGE_SIZE), seed=3, **train),
            "ycb": CollectConfig(WorldConfig(arena="ycb", ycb_root=self.ycb_root, cameras=("top",), image_size=IMAGE_SIZE), seed=4, **train),
        }
        return configs[name]

    def dataset(self, name: str) -> Path:
        """The folder of dataset `name` ("blocks", "blocks-test", "blocks-random", "ycb"), collected if needed."""
        from kinet_manip.collection.progress import Progress
        from kinet_manip.collection.run import collect
        from kinet_manip.data.dataset_index import load_index
        from kinet_manip.data import schema as S

        config = self.dataset_config(name)
        folder = self.out / "data" / name
        self.used.add(f"data/{name}")
        index = folder / S.DATASET_INDEX
        if index.is_file() and len(load_index(index).episodes) >= config.episodes:
            return folder
        self.log(f"collecting {name}: {config.episodes} episodes x {config.pushes} pushes")
        t0 = time.perf_counter()
        result = collect(config, folder, workers=min(self.scale.workers, config.episodes), resume=True,
                         progress=Progress(config.episodes, 0, config.pushes, stream=self.stream))
        if result.failed:
            raise DatasetError(f"collecting {folder} failed for episodes {sorted(result.failed)}: {next(iter(result.failed.values()))}")
        self._record(f"data/{name}", time.perf_counter() - t0)
        return folder

    # --- training ------------------------------------------------------------------------------------
    def run_name(self, model: str, data: str, view: str, seed: int) -> str:
        return f"{model}-{data}-{view}-s{seed}"

    def trained(self, model: str, view: str = "top", seed: int = 0, data: str = "blocks") -> Path:
        """The run folder of `model` trained on dataset `data` seen from `view`, trained (or resumed) to
        this scale's steps if it is not there yet."""
        from kinet_manip.learn.checkpoint import load_checkpoint
        from kinet_manip.learn.curves import plot_curves
        from kinet_manip.learn.trainer import CURVES, LAST, METRICS, Trainer

        name = self.run_name(model, data, view, seed)
        run = self.out / "runs" / name
        self.used.update({f"runs/{name}", f"data/{data}"})  # the dataset counts even when the run is reused
        arena = "ycb" if data == "ycb" else "blocks"
        chosen = model_config(model, **({} if model in BASELINE_MODELS else {"keypoints": KEYPOINTS[arena]}))
        steps = self.scale.baseline_steps if chosen.baseline else self.scale.kinet_steps
        if (run / LAST).is_file() and load_checkpoint(run / LAST)["step"] >= steps:
            return run
        folder = self.dataset(data)
        config = TrainConfig(data=folder, out=run, model=chosen, epochs=10**6, max_steps=steps, batch_size=self.scale.batch_size,
                             seed=seed, camera=view, checkpoint_every=max(25, steps // 4), device="auto")
        self.log(f"training {name}: {steps} steps")
        t0 = time.perf_counter()
        Trainer(config, resume=(run / LAST).is_file(), stream=self.stream).run()
        plot_curves(run / METRICS, run / CURVES)
        self._record(f"runs/{name}", time.perf_counter() - t0)
        return run

    # --- test scores ---------------------------------------------------------------------------------
    def test_score(self, model: str, view: str, seed: int) -> dict:
        """best.pt of a blocks run scored on the test episodes seen from the same view."""
        from kinet_manip.data.dataset import PushTransitions
        from kinet_manip.learn.evaluate import evaluate_model
        from kinet_manip.learn.inference import load_any

        name = self.run_name(model, "blocks", view, seed)
        path = self.out / "scores" / f"{name}.json"
        self.used.update({f"scores/{name}", f"runs/{name}", "data/blocks", "data/blocks-test"})
        if path.is_file():
            return json.loads(path.read_text())
        run = self.trained(model, view, seed)
        t0 = time.perf_counter()
        loaded, _ = load_any(run)
        row = evaluate_model(loaded, PushTransitions(self.dataset("blocks-test"), camera=view, with_states=True))
        row = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
        row.update(model=model, view=view, seed=seed, run=str(run))
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, row)
        self._record(f"scores/{name}", time.perf_counter() - t0)
        return row

    # --- MPC -----------------------------------------------------------------------------------------
    def mpc(self, run: Path, arena: str = "blocks", objects: int = 3, geometry: str = "train", background: str = "fixed",
            view: str = "top", episodes: int | None = None, steps: int | None = None) -> dict:
        """One-step MPC (GraphMPC for KINet, object-based for a baseline: planning.object_scoring) with
        `run`'s best.pt on seeded scenes; returns the planner's summary (planning.report.summarise)."""
        from kinet_manip.learn.inference import load_any
        from kinet_manip.planning.run import SUMMARY, run_plan

        episodes = episodes or self.scale.mpc_episodes
        steps = steps or self.scale.mpc_steps
        scene = f"{arena}-{objects}-{geometry}-{background}-e{episodes}x{steps}"
        out = self.out / "mpc" / run.name / scene
        world = WorldConfig(arena=arena, objects=objects, geometry=geometry, background=background, cameras=(view,), image_size=IMAGE_SIZE,
                            ycb_root=self.ycb_root if arena == "ycb" else None)
        config = PlanConfig(checkpoint=run, out=out, world=world, steps=steps, episodes=episodes, planners=("graphmpc",),
                            candidates=self.scale.candidates, seed=MPC_SEED)
        summary_path = out / SUMMARY
        self.used.update({f"mpc/{run.name}/{scene}", f"runs/{run.name}"})
        if summary_path.is_file():
            summary = json.loads(summary_path.read_text())
            if summary.get("config") == config.to_json():
                return summary["planners"]["graphmpc"]
        self.log(f"MPC {run.name} on {scene}")
        t0 = time.perf_counter()
        model, _ = load_any(run)
        summary = run_plan(config, model, report=lambda line: None)
        self._record(f"mpc/{run.name}/{scene}", time.perf_counter() - t0)
        return summary["planners"]["graphmpc"]
