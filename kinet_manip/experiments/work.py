"""The resumable units of an evaluation: datasets, training runs, test scores and MPC runs.

Everything lives under one output folder and is skipped once done, so the same command continues
where a previous sitting stopped (a training run resumes from its last checkpoint, an MPC run from its
last finished episode, a dataset from its last finished episode):

    out/data/<name>/                    collected datasets (dataset.json + episodes)
    out/runs/<model>-<data>-<view>-s<seed>/    train runs (last.pt, best.pt, metrics.jsonl, ...)
    out/scores/<split>/<run>.json       a run's best.pt scored on the split's held-out episodes (learn/metrics.py)
    out/mpc/<run>/<split>-<scene>[-oracle]/    plan runs (episodes, summary.json, distance.png)
    out/ledger.jsonl                    seconds each unit took (one core's) in the sitting that finished it

The training runs and datasets are shared by both splits; the dev split scores on blocks-dev and plans
dev scenes, the test split on blocks-test and test scenes (SEEDS, MPC_SEEDS).

Two evaluations may share a folder when they ask for disjoint units (e.g. `--only figure6` beside
`--only table1`): every file is written atomically and the ledger is only ever appended to.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TextIO

from kinet_manip.collection.config import CollectConfig
from kinet_manip.errors import ConfigError, DatasetError
from kinet_manip.experiments.scales import Scale, family
from kinet_manip.learn.config import TrainConfig
from kinet_manip.model.registry import entry, has_setting, model_config
from kinet_manip.planning.config import PlanConfig
from kinet_manip.runfolder import write_json_atomic
from kinet_manip.sim.config import WorldConfig

IMAGE_SIZE = 64
TABLE1_KEYPOINTS = 6  # the paper's K for its block scenes (section 4.3)
SPLITS = ("dev", "test")
# Seeds apart from every collection a choice looked at: the dev split's are those earlier small-scale
# evaluations reported from (and settings were chosen beside); the test split's were never looked at
# before its numbers were reported.
SEEDS = {
    "blocks": 1,
    "blocks-dev": 2,
    "blocks-test": 9001,
    "blocks-plan": 11,
    "blocks-random-plan": 13,
    "ycb-plan": 14,
}
# The planning collections: the shipped models' recipe per kind of scene (assets/models/README.md), so that
# Table 2 and the figures plan with models made as the ones planning.md measures: objects per episode drawn
# from these ranges, scale.plan_episodes episodes, ten keypoints, the KINet family trained scale.plan_steps
# steps. Table 1 keeps the paper's set-up (3 blocks, TABLE1_KEYPOINTS).
PLAN_OBJECTS = {"blocks-plan": (3, 5), "blocks-random-plan": (3, 5), "ycb-plan": (2, 4)}
PLAN_KEYPOINTS = 10
# Settings of a shipped recipe beyond K, per (model, planning collection): the YCB model's messages read the
# push (assets/models/README.md); V-CDN keeps the paper's adaptation.
RECIPE_SETTINGS = {("kinet", "ycb-plan"): {"push_messages": True}}
MPC_SEEDS = {"dev": 100, "test": 9100}  # MPC scenes apart from every collected dataset's
LEDGER = "ledger.jsonl"


CHECKPOINT_ID = "checkpoint.json"  # in an MPC unit's folder: which best.pt planned it


def checkpoint_id(run: Path) -> str:
    """Which best.pt a result came from: its step and the start of its bytes' SHA-256."""
    import hashlib

    from kinet_manip.learn.checkpoint import load_checkpoint
    from kinet_manip.learn.trainer import BEST

    path = run / BEST
    return f"step {load_checkpoint(path)['step']}, sha256 {hashlib.sha256(path.read_bytes()).hexdigest()[:16]}"


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _idle_worker() -> None:
    """A worker of Workspace.run_all between units: the SIGINT that stops the run ends it quietly."""
    signal.signal(signal.SIGINT, lambda signum, frame: os._exit(130))


_STOPPED = False  # in a worker: a SIGINT stopped one of its units, so it starts no more


def _stop_unit(signum: int, frame: object) -> None:
    global _STOPPED
    _STOPPED = True
    raise KeyboardInterrupt  # Ctrl-C saves a run in training (Workspace.trained)


def _unit(scale: Scale, out: Path, ycb_root: Path | None, split: str, method: str, kwargs: dict) -> None:
    """One unit in a worker process of Workspace.run_all: one torch thread, its output quiet. A worker that a
    SIGINT stopped starts no further unit: the pool hands a worker its next unit before the running one ends,
    so cancelling the pending futures does not reach that one."""
    import torch

    if _STOPPED:
        raise KeyboardInterrupt
    signal.signal(signal.SIGINT, _stop_unit)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    try:
        with open(os.devnull, "w") as quiet:
            getattr(Workspace(scale, out, ycb_root, log=lambda line: None, stream=quiet, split=split), method)(**kwargs)
    finally:
        _idle_worker()


class Workspace:
    """One evaluation's output folder at one scale; each method returns its unit's result, computing it
    only when it is not there yet. split: which collections and MPC scenes score (dev: for choosing
    settings; test: for reporting)."""

    def __init__(
        self,
        scale: Scale,
        out: Path,
        ycb_root: Path | None = None,
        log: Callable[[str], None] = print,
        stream: TextIO | None = None,
        split: str = "test",
    ) -> None:
        if split not in SPLITS:
            raise ConfigError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        self.scale, self.out, self.ycb_root, self.log, self.stream = scale, Path(out), ycb_root, log, stream
        self.split = split
        self.out.mkdir(parents=True, exist_ok=True)
        self.used: set[str] = set()  # ledger keys of the units asked for since the last reset

    def result_name(self, experiment: str) -> str:
        """The file stem of an experiment's results: its name on test, <name>-dev on dev."""
        return experiment if self.split == "test" else f"{experiment}-{self.split}"

    def run_all(self, method: str, calls: list[dict]) -> None:
        """Compute the pending ones of `calls` to `method` ("trained" or "mpc"), `jobs` at a time in worker
        processes; the caller then reads each result as usual. Datasets are collected here first, so no
        two workers collect one."""
        unique = {json.dumps(c, sort_keys=True, default=str): c for c in calls}  # a run that serves several lines
        pending = [c for c in unique.values() if self._pending(method, c)]
        if method == "trained":
            for data in dict.fromkeys(c.get("data", "blocks") for c in pending):
                self.dataset(data)
        if self.scale.jobs < 2 or len(pending) < 2:
            for c in pending:
                getattr(self, method)(**c)
            return
        for c in pending:
            self.log(
                f"{'training' if method == 'trained' else 'MPC'} {self._describe(method, c)} (one of {len(pending)}, "
                f"{self.scale.jobs} at a time)"
            )
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=self.scale.jobs, mp_context=context, initializer=_idle_worker)
        futures = [pool.submit(_unit, self.scale, self.out, self.ycb_root, self.split, method, c) for c in pending]
        try:
            for future in futures:
                future.result()
        except BaseException:  # Ctrl-C, or a unit that failed: start nothing more, and let the running units save
            for future in futures:
                future.cancel()
            for process in list(getattr(pool, "_processes", {}).values()):
                if process.is_alive():
                    os.kill(process.pid, signal.SIGINT)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def _pending(self, method: str, call: dict) -> bool:
        if method == "trained":
            return not self._run_done(
                self.out
                / "runs"
                / self.run_name(call["model"], call.get("data", "blocks"), call.get("view", "top"), call.get("seed", 0))
            )
        return self._mpc_summary(*self._mpc_setup(**call)[:2]) is None

    def _describe(self, method: str, call: dict) -> str:
        if method == "trained":
            return self.run_name(
                call["model"], call.get("data", "blocks"), call.get("view", "top"), call.get("seed", 0)
            )
        return str(self._mpc_setup(**call)[0].out.relative_to(self.out / "mpc"))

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
        """Seconds the units in `used` took here, over every sitting (0 for any still unfinished). Summed
        exactly (math.fsum): `used` is a set, and a float sum in its order could round a total at x.x5
        either way from one sitting to the next."""
        ledger = self.ledger()
        return round(math.fsum(ledger.get(k, 0.0) for k in self.used), 1)

    def _record(self, key: str, seconds: float) -> None:
        with open(self.out / LEDGER, "a") as f:  # one short appended line: safe beside another evaluation
            f.write(json.dumps({"key": key, "seconds": round(seconds, 2)}) + "\n")

    # --- datasets ------------------------------------------------------------------------------------
    def dataset_config(self, name: str) -> CollectConfig:
        s = self.scale
        train = dict(episodes=s.train_episodes, pushes=s.train_pushes)
        held_out = dict(episodes=s.test_episodes, pushes=s.test_pushes)
        both = WorldConfig(cameras=s.views, image_size=IMAGE_SIZE)
        planning = dict(episodes=s.plan_episodes, pushes=s.train_pushes)
        worlds = {
            "blocks": (both, train),
            "blocks-dev": (both, held_out),
            "blocks-test": (both, held_out),
            "blocks-plan": (both, planning),
            "blocks-random-plan": (WorldConfig(background="random", cameras=("top",), image_size=IMAGE_SIZE), planning),
            "ycb-plan": (
                WorldConfig(arena="ycb", ycb_root=self.ycb_root, cameras=("top",), image_size=IMAGE_SIZE),
                planning,
            ),
        }
        world, size = worlds[name]
        return CollectConfig(world, seed=SEEDS[name], objects=PLAN_OBJECTS.get(name, (3, 3)), **size)

    def dataset(self, name: str) -> Path:
        """The folder of dataset `name` (SEEDS' keys), collected if needed."""
        from kinet_manip.collection.progress import Progress
        from kinet_manip.collection.run import collect
        from kinet_manip.data import schema as S
        from kinet_manip.data.dataset_index import load_index

        config = self.dataset_config(name)
        folder = self.out / "data" / name
        self.used.add(f"data/{name}")
        index = folder / S.DATASET_INDEX
        if index.is_file() and len(load_index(index).episodes) >= config.episodes:
            return folder
        self.log(f"collecting {name}: {config.episodes} episodes x {config.pushes} pushes")
        t0 = time.perf_counter()
        result = collect(
            config,
            folder,
            workers=min(self.scale.workers, config.episodes),
            resume=True,
            progress=Progress(config.episodes, 0, config.pushes, stream=self.stream),
        )
        if result.failed:
            raise DatasetError(
                f"collecting {folder} failed for episodes {sorted(result.failed)}: {next(iter(result.failed.values()))}"
            )
        self._record(f"data/{name}", time.perf_counter() - t0)
        return folder

    # --- training ------------------------------------------------------------------------------------
    def run_name(self, model: str, data: str, view: str, seed: int) -> str:
        return f"{model}-{data}-{view}-s{seed}"

    def _run_done(self, run: Path) -> bool:
        """A run is done once a sitting ended it by its steps, its plateau or its whole budget."""
        from kinet_manip.learn.checkpoint import load_checkpoint
        from kinet_manip.learn.trainer import LAST

        return (run / LAST).is_file() and bool(load_checkpoint(run / LAST).get("stopped"))

    @staticmethod
    def follows_recipe(model: str, data: str) -> bool:
        """Whether `model` on dataset `data` trains by the shipped recipe: the KINet family on a planning
        collection, for the recipe's steps, without budget or plateau."""
        return data in PLAN_OBJECTS and family(model) == "keypoints"

    def budget(self, model: str, data: str) -> float | None:
        """Minutes of training for `model` on dataset `data` (None: its step cap alone, as a run that
        follows the recipe)."""
        return None if self.follows_recipe(model, data) else self.scale.budget(model)

    def step_cap(self, model: str, data: str) -> int:
        """The most steps `model` trains on dataset `data`: the baselines' cap, the recipe's steps on a
        planning collection, KINet's cap otherwise."""
        if entry(model).reads_states:
            return self.scale.baseline_steps
        return self.scale.plan_steps if self.follows_recipe(model, data) else self.scale.kinet_steps

    def train_config(
        self, model: str, view: str, seed: int, data: str, folder: Path, run: Path, minutes: float | None = None
    ) -> TrainConfig:
        """The TrainConfig of a unit: K (the paper's on Table 1's collection, PLAN_KEYPOINTS on a planning one)
        and the recipe's other settings (RECIPE_SETTINGS), this scale's step cap, batch and plateau (none for
        the KINet family on a planning collection: the recipe trains its steps)."""
        keypoints = PLAN_KEYPOINTS if data in PLAN_OBJECTS else TABLE1_KEYPOINTS
        settings = {"keypoints": keypoints} if has_setting(model, "keypoints") else {}
        chosen = model_config(model, **settings, **RECIPE_SETTINGS.get((model, data), {}))
        cap = self.step_cap(model, data)
        return TrainConfig(
            data=folder,
            out=run,
            model=chosen,
            epochs=10**6,
            max_steps=cap,
            batch_size=self.scale.batch_size,
            seed=seed,
            camera=view,
            checkpoint_every=min(200, max(25, cap // 4)),
            device="auto",
            time_limit_min=minutes,
            plateau=None if self.follows_recipe(model, data) else self.scale.plateau,
        )

    def trained(self, model: str, view: str = "top", seed: int = 0, data: str = "blocks") -> Path:
        """The run folder of `model` trained on dataset `data` seen from `view`: trained (or resumed) until
        its validation levels off (scale.plateau), its budget of minutes over every sitting is spent, or
        its step cap is reached. best.pt is the checkpoint of its best validation selection score
        (KINet: the reconstruction loss; images and pushes alone)."""
        from kinet_manip.learn.checkpoint import load_checkpoint
        from kinet_manip.learn.curves import plot_curves
        from kinet_manip.learn.trainer import CURVES, LAST, METRICS, Trainer

        name = self.run_name(model, data, view, seed)
        run = self.out / "runs" / name
        self.used.update({f"runs/{name}", f"data/{data}"})  # the dataset counts even when the run is reused
        if self._run_done(run):
            return run
        budget = self.budget(model, data)
        spent = load_checkpoint(run / LAST).get("seconds", 0.0) if (run / LAST).is_file() else 0.0
        left = None if budget is None else max(budget - spent / 60, 0.01)  # a spent budget still validates and saves
        config = self.train_config(model, view, seed, data, self.dataset(data), run, left)
        cap = config.max_steps
        self.log(
            f"training {name}: "
            + (f"{left:.1f} of {budget:g} minutes, at most {cap} steps" if budget else f"{cap} steps")
        )
        t0 = time.perf_counter()
        trainer = Trainer(config, resume=(run / LAST).is_file(), stream=self.stream)
        trainer.run()  # Ctrl-C saves the step reached: the next sitting resumes there, with the budget left
        plot_curves(run / METRICS, run / CURVES)
        self._record(f"runs/{name}", time.perf_counter() - t0)
        return run

    # --- test scores ---------------------------------------------------------------------------------
    def test_score(self, model: str, view: str, seed: int) -> dict:
        """best.pt of a blocks run scored on the split's held-out episodes seen from the same view."""
        from kinet_manip.data.dataset import PushTransitions
        from kinet_manip.learn.inference import load_trained_model
        from kinet_manip.learn.validation import validate_model

        name = self.run_name(model, "blocks", view, seed)
        held_out = f"blocks-{self.split}"
        path = self.out / "scores" / self.split / f"{name}.json"
        self.used.update({f"scores/{self.split}/{name}", f"runs/{name}", "data/blocks", f"data/{held_out}"})
        run = self.trained(model, view, seed)
        if path.is_file():
            row = json.loads(path.read_text())
            if row.get("checkpoint") == checkpoint_id(run):
                return row
            self.log(f"{path} was scored with another best.pt of {name}; scoring again")
        t0 = time.perf_counter()
        loaded, _ = load_trained_model(run)
        row = validate_model(loaded, PushTransitions(self.dataset(held_out), camera=view, with_states=True))
        row = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
        row.update(model=model, view=view, seed=seed, run=str(run), split=self.split, checkpoint=checkpoint_id(run))
        row.update(self._run_facts(run))
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, row)
        self._record(f"scores/{self.split}/{name}", time.perf_counter() - t0)
        return row

    def _run_facts(self, run: Path) -> dict:
        """How far a finished run trained and why it stopped, and where its best.pt is (for the tables)."""
        from kinet_manip.learn.checkpoint import load_checkpoint
        from kinet_manip.learn.trainer import BEST, LAST

        last, best = load_checkpoint(run / LAST), load_checkpoint(run / BEST)
        return {
            "steps": last["step"],
            "stopped": last.get("stopped", ""),
            "train_minutes": round(last.get("seconds", 0.0) / 60, 2),
            "best_step": best["step"],
        }

    # --- MPC -----------------------------------------------------------------------------------------
    def _mpc_setup(
        self,
        run: Path,
        arena: str = "blocks",
        objects: int = 3,
        geometry: str = "train",
        background: str = "fixed",
        view: str = "top",
        episodes: int | None = None,
        steps: int | None = None,
        planner: str = "graphmpc",
    ) -> tuple[PlanConfig, str]:
        episodes = episodes or self.scale.mpc_episodes
        steps = steps or self.scale.mpc_steps
        scene = f"{self.split}-{arena}-{objects}-{geometry}-{background}-e{episodes}x{steps}"
        folder = f"{run.name}/{scene}" if planner == "graphmpc" else f"{run.name}/{scene}-{planner}"
        world = WorldConfig(
            arena=arena,
            objects=objects,
            geometry=geometry,
            background=background,
            cameras=(view,),
            image_size=IMAGE_SIZE,
            ycb_root=self.ycb_root if arena == "ycb" else None,
        )
        candidates = self.scale.oracle_candidates if planner == "oracle" else self.scale.candidates
        config = PlanConfig(
            checkpoint=run,
            out=self.out / "mpc" / folder,
            world=world,
            steps=steps,
            episodes=episodes,
            planners=(planner,),
            candidates=candidates,
            seed=MPC_SEEDS[self.split],
        )
        return config, planner

    @staticmethod
    def _mpc_summary(config: PlanConfig, planner: str) -> dict | None:
        """The finished summary of an MPC unit, if it was planned with these settings and this best.pt."""
        from kinet_manip.planning.run import SUMMARY

        path = config.out / SUMMARY
        if path.is_file() and _read_json(config.out / CHECKPOINT_ID).get("checkpoint") == checkpoint_id(
            config.checkpoint
        ):
            summary = json.loads(path.read_text())
            if summary.get("config") == config.to_json():
                return summary["planners"][planner]
        return None

    def mpc(self, run: Path, **scene: Any) -> dict:
        """MPC with `run`'s best.pt on the split's seeded scenes (`scene`: _mpc_setup's arena, objects,
        geometry, background, view, episodes, steps and planner): GraphMPC for KINet, one-step MPC on its own
        predictions for a baseline (planning.object_scoring), or the oracle (the ceiling; its candidates
        drawn around `run`'s keypoints like GraphMPC's). Returns the planner's summary (planning.report.summarise)."""
        from kinet_manip.learn.inference import load_trained_model
        from kinet_manip.planning.run import run_plan

        config, planner = self._mpc_setup(run, **scene)
        key = f"mpc/{config.out.relative_to(self.out / 'mpc')}"
        self.used.update({key, f"runs/{run.name}"})
        summary = self._mpc_summary(config, planner)
        if summary is not None:
            return summary
        made_by = _read_json(config.out / CHECKPOINT_ID).get("checkpoint")
        if made_by is not None and made_by != checkpoint_id(run):  # planned with an earlier best.pt: set aside
            aside = config.out.with_name(f"{config.out.name}.earlier-{time.strftime('%Y%m%d-%H%M%S')}")
            config.out.rename(aside)
            self.log(f"{config.out} was planned with another best.pt of {run.name}; kept as {aside.name}")
        self.log(f"MPC {key}")
        t0 = time.perf_counter()
        config.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(config.out / CHECKPOINT_ID, {"checkpoint": checkpoint_id(run)})
        model, _ = load_trained_model(run)
        summary = run_plan(config, model, report=lambda line: None)
        self._record(key, time.perf_counter() - t0)
        return summary["planners"][planner]
