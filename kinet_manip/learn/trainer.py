"""The training loop: episode split, batches, validation, metrics.jsonl, checkpoints, exact resume.

Resume is exact on CPU: model, optimizer, scheduler and every RNG are restored, each epoch's order is a
permutation drawn from (seed, epoch) alone, and the batch loader has its own generator so that
creating it draws nothing from torch's global RNG (which the edge sampling uses).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TextIO

import numpy as np
import torch
from torch.utils.data import DataLoader

from kinet_manip.cli import Terminated, termination_requested
from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.data.episodes import episode_files
from kinet_manip.errors import CheckpointError, ConfigError, DatasetError, NonFiniteTraining
from kinet_manip.learn import distributed
from kinet_manip.learn.checkpoint import (
    config_differences,
    data_fingerprint,
    load_checkpoint,
    make_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from kinet_manip.learn.config import TrainConfig
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.validation import selection_score, validate_model
from kinet_manip.model.config import ModelConfig
from kinet_manip.model.registry import build_model, fixed_objects
from kinet_manip.progress import ProgressDisplay
from kinet_manip.runfolder import RunLock, atomic_write, is_empty, naming_full_disk, refuse_if_busy, write_json_atomic

LAST = "last.pt"
BEST = "best.pt"
METRICS = "metrics.jsonl"
RUN_CONFIG = "config.json"
CURVES = "curves.png"
# Fields that may change on --resume: how long to train, where, and how often to save.
RESUMABLE = ("epochs", "max_steps", "device", "checkpoint_every", "out", "time_limit_min", "plateau")
NON_FINITE_LIMIT = 5  # steps in a row with a non-finite loss or gradient (none applied) that stop a run
PLATEAU_GAIN = 0.01  # what counts as a gain for --plateau: 1% of the score it betters
MAX_VAL_SAMPLES = 256


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and torch.cuda.is_available():
        return torch.device(f"cuda:{local_rank}")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda: no CUDA device is available here (use cpu or auto)")
    return torch.device(name)


def resolve_precision(precision: str, device: torch.device, baseline: bool) -> str:
    """TrainConfig.precision's "auto" made concrete for this device and model (its docstring says how)."""
    if precision != "auto":
        return precision
    if baseline:
        return "float32"
    if device.type == "cuda":
        native = torch.cuda.get_device_capability(device)[0] >= 8
    else:
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    return "bfloat16" if native else "float32"


def split_episodes(files: list[Path], val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """Held-out episodes chosen by seed; at least one on each side when there are two or more."""
    files = sorted(files)
    n_val = int(round(len(files) * val_fraction)) if len(files) > 1 else 0
    if val_fraction > 0 and len(files) > 1:
        n_val = min(max(1, n_val), len(files) - 1)
    order = np.random.default_rng([seed, 7]).permutation(len(files))
    val = sorted(files[i] for i in order[:n_val])
    return [f for f in files if f not in val], val


def epoch_order(lengths: list[int], seed: int, epoch: int, batch_size: int, window: int = 1) -> list[list[int]]:
    """The batches of an epoch over episodes of `lengths` transitions (stored one episode after the
    other, as PushTransitions holds them), from (seed, epoch) alone: each episode is cut into runs of
    `window` consecutive transitions at an offset drawn per episode (the remainder is left for that
    epoch), the runs are shuffled, and batch_size / window runs make a batch; the last partial batch
    is dropped. window 1 is a plain permutation of the transitions."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    runs, start = [], 0
    for n in lengths:
        spare = n % window
        offset = int(torch.randint(spare + 1, (1,), generator=g)) if spare else 0
        runs += [list(range(start + s, start + s + window)) for s in range(offset, n - window + 1, window)]
        start += n
    order = torch.randperm(len(runs), generator=g).tolist()
    per_batch = batch_size // window
    return [
        [i for r in order[b : b + per_batch] for i in runs[r]] for b in range(0, len(order) - per_batch + 1, per_batch)
    ]


# The model settings that shape its parameters: an --init checkpoint must agree on these.
ARCHITECTURE = (
    "model",
    "image_size",
    "keypoints",
    "feature_channels",
    "map_size",
    "decoder",
    "node_dim",
    "hidden",
    "channels",
    "crop_px",
)


def _architecture_of(model: ModelConfig) -> dict:
    return {k: v for k, v in model.to_json().items() if k in ARCHITECTURE}


def architecture(path: Path) -> dict:
    """The ARCHITECTURE settings of the model in checkpoint `path`: what `--init` adopts unless told."""
    return _architecture_of(load_trained_model(path)[0].config)


def initial_weights(path: Path, model: ModelConfig) -> dict[str, torch.Tensor]:
    """The state dict of the model in checkpoint `path` (a .pt file or a run folder), for a run whose model
    is `model`; CheckpointError names each architecture setting on which the two differ."""
    trained, _ = load_trained_model(path)
    wanted, found = _architecture_of(model), _architecture_of(trained.config)
    diffs = [
        f"{k} {found.get(k)!r} there, {v!r} in this run"
        for k, v in wanted.items()
        if config_differences({k: found.get(k)}, {k: v})
    ]
    if diffs:
        raise CheckpointError(f"--init {path}: a model of another architecture: {'; '.join(diffs)}")
    return trained.state_dict()


def _step_of(line: str) -> float:
    """The step of a metrics row; a line cut short by a crash counts as past every checkpoint."""
    try:
        return json.loads(line)["step"]
    except (ValueError, KeyError, TypeError):
        return math.inf


def lr_factor(config: TrainConfig):
    """LambdaLR's factor at a step: a linear warmup over warmup_steps, then 1."""
    steps = config.warmup_steps

    def factor(step: int) -> float:
        return min(1.0, (step + 1) / steps) if steps else 1.0

    return factor


@dataclass
class RunState:
    step: int = 0
    epoch: int = 0
    best_score: float = -math.inf  # the best validation `selection_score` so far (best.pt's)
    plateau_score: float = -math.inf  # the score of the last gain of more than PLATEAU_GAIN
    stale: int = 0  # validations since that gain
    seconds: float = 0.0  # wall time of the training loop, summed over sittings
    stopped: str = ""  # why the last sitting ended: "steps", "plateau" or "time"; "" while it trains


class Trainer:
    """Builds data, model and optimizer from a TrainConfig; `run()` trains and returns the last validation.
    With `resume`, it continues from last.pt in the run folder (`checkpoint`: that file as its caller read it)."""

    def __init__(
        self, config: TrainConfig, resume: bool = False, stream: TextIO | None = None, checkpoint: dict | None = None
    ) -> None:
        self.stream = stream or sys.stderr
        self.dist = distributed.from_environment(config.device, config.batch_size)
        files = episode_files(config.data, folder=True, require=True, what="--data")
        out = Path(config.out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} is a file, not a run folder")
        refuse_if_busy(out)
        if not resume and out.exists() and not is_empty(out):
            raise ConfigError(
                f"--out {out} already holds a run; pass --resume to continue it, or choose another folder"
            )
        self.files = files
        self.fingerprint = data_fingerprint(files)
        train_files, val_files = split_episodes(files, config.val_fraction, config.seed)
        baseline = config.model.baseline
        self.train_set = PushTransitions(
            train_files, camera=config.camera, with_states=baseline, skip_bad=config.skip_bad
        )
        self.val_set = (
            PushTransitions(val_files, camera=config.camera, with_states=True, skip_bad=config.skip_bad)
            if val_files
            else None
        )
        self.skipped = [*self.train_set.skipped, *(self.val_set.skipped if self.val_set else [])]
        width, height = self.train_set.image_size
        if fixed_objects(config.model.model):
            counts = sorted({*self.train_set.object_counts, *(self.val_set.object_counts if self.val_set else [])})
            if len(counts) > 1:
                raise DatasetError(
                    f"--model {config.model.model} is built for one object count; --data {config.data} has episodes "
                    f"with {', '.join(map(str, counts))} objects (train it on a fixed-count dataset)"
                )
        if width != height:
            raise DatasetError(f"--data {config.data}: frames are {width}x{height}; KINet needs square frames")
        if resume:
            checkpoint = checkpoint if checkpoint is not None else load_checkpoint(out / LAST)
            saved = {"precision": "float32", **checkpoint["config"]}  # runs from before the option trained in float32
            if config.precision == "auto":
                config = replace(config, precision=saved["precision"])
            if saved["model"]["image_size"] != width:
                raise CheckpointError(
                    f"{out / LAST}: trained on {saved['model']['image_size']} px frames, "
                    f"--data {config.data} has {width} px"
                )
            config = replace(config, model=replace(config.model, image_size=width))
            diffs = config_differences(saved, config.to_json(), ignore=RESUMABLE)
            if diffs:
                raise CheckpointError(f"--resume: {out / LAST} was trained with other settings: {'; '.join(diffs)}")
            if checkpoint["data_fingerprint"] != self.fingerprint:
                raise CheckpointError(
                    f"--resume: the episodes in {config.data} are not the ones {out / LAST} was trained on"
                )
        else:
            checkpoint = None
            config = replace(config, model=replace(config.model, image_size=width))
        self.device = resolve_device(config.device, self.dist.local_rank)
        config = replace(config, precision=resolve_precision(config.precision, self.device, baseline))
        self.config = config
        self.out = out
        torch.manual_seed(config.seed)
        self.model = build_model(config.model).to(self.device)
        self.step_module = distributed.wrap(self.model, self.dist, self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lr_factor(config))
        self.state = RunState()
        if checkpoint is None and config.init is not None:
            self.model.load_state_dict(initial_weights(config.init, config.model))
        elif checkpoint is not None:
            self.model.load_state_dict(checkpoint["model"])
            self.optimizer.load_state_dict(checkpoint["optimizer"])
            self.scheduler.load_state_dict(checkpoint["scheduler"])
            # a checkpoint from before selection by score holds best_coverage, a number on another scale: its
            # best.pt is bettered by the first validation of the resumed run
            self.state = RunState(
                checkpoint["step"],
                checkpoint["epoch"],
                checkpoint.get("best_score", -math.inf),
                checkpoint.get("plateau_score", -math.inf),
                checkpoint.get("stale", 0),
                checkpoint.get("seconds", 0.0),
                checkpoint.get("stopped", ""),
            )
            set_rng_state(checkpoint["rng"])
        self.steps_per_epoch = len(
            epoch_order(self.train_set.lengths, config.seed, 0, config.batch_size, config.window)
        )
        if self.steps_per_epoch < 1:
            raise DatasetError(
                f"--data {config.data}: {len(self.train_set)} training transitions, "
                f"fewer than one batch of {config.batch_size} in runs of {config.window} pushes"
            )
        self.total_steps = config.epochs * self.steps_per_epoch if config.max_steps is None else config.max_steps
        self._sitting_start = time.monotonic()
        self._non_finite = 0  # steps in a row skipped for a non-finite loss or gradient
        self.saved_step: int | None = self.state.step if checkpoint is not None else None  # last.pt's step
        self.dist.barrier()  # every process checked the run folder before process 0 writes into it

    # --- bookkeeping ------------------------------------------------------------------------------
    def _prepare_run_folder(self) -> None:
        if not self.dist.main:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            self.out / RUN_CONFIG,
            {
                "train": self.config.to_json(),
                "data_fingerprint": self.fingerprint,
                "train_episodes": [p.name for p in self.train_set.episodes],
                "val_episodes": [p.name for p in self.val_set.episodes] if self.val_set else [],
            },
        )
        metrics = self.out / METRICS
        if metrics.exists():  # drop rows written after the checkpoint we resume from
            keep = [line for line in metrics.read_text().splitlines() if _step_of(line) <= self.state.step]
            atomic_write(metrics, "".join(line + "\n" for line in keep))

    def _log(self, row: dict) -> None:
        if not self.dist.main:
            return
        with naming_full_disk(self.out / METRICS), open(self.out / METRICS, "a") as f:
            f.write(json.dumps(row) + "\n")

    def save(self, name: str = LAST) -> Path:
        """Process 0 writes `name`; every process returns once it is on disk."""
        path = self.out / name
        if self.dist.main:
            self._write_checkpoint(path)
            if name == LAST:
                self.saved_step = self.state.step
        self.dist.barrier()
        return path

    def _write_checkpoint(self, path: Path) -> Path:
        if not all(bool(torch.isfinite(p).all()) for p in self.model.parameters()):
            raise NonFiniteTraining(f"step {self.state.step}: the weights are not finite; {path} was not written")
        state = make_state(
            model=self.model.state_dict(),
            optimizer=self.optimizer.state_dict(),
            scheduler=self.scheduler.state_dict(),
            rng=rng_state(),
            step=self.state.step,
            epoch=self.state.epoch,
            best_score=self.state.best_score,
            plateau_score=self.state.plateau_score,
            stale=self.state.stale,
            seconds=self.state.seconds + time.monotonic() - self._sitting_start,
            stopped=self.state.stopped,
            config=self.config.to_json(),
            data_fingerprint=self.fingerprint,
        )
        return save_checkpoint(path, state)

    def _batch(self, items: dict) -> dict[str, torch.Tensor]:
        return {k: v.to(self.device) for k, v in items.items() if isinstance(v, torch.Tensor)}

    # --- training ---------------------------------------------------------------------------------
    def run(self) -> dict:
        """Train to total_steps (resuming from the restored step); returns the last validation row.
        Ctrl-C or SIGTERM (KeyboardInterrupt) saves last.pt at the step reached, then propagates. The run
        folder is locked meanwhile (process 0's), the save included: a second trainer on it gets
        RunFolderBusy, and one that waits for the folder finds the step saved."""
        lock = RunLock(self.out, "python -m kinet_manip.train") if self.dist.main else None
        if lock is not None:
            lock.acquire()
        try:
            return self._run()
        except KeyboardInterrupt:
            self.save()
            raise
        finally:
            if lock is not None:
                lock.release()

    def _run(self) -> dict:
        self._prepare_run_folder()
        cfg = self.config
        last_val: dict = {}
        loader_generator = torch.Generator()
        deadline = time.monotonic() + 60 * cfg.time_limit_min if cfg.time_limit_min else math.inf
        self.state.stopped = ""
        self._sitting_start = time.monotonic()
        progress = _Progress(self.total_steps, self.stream, deadline, enabled=self.dist.main)
        while self.state.step < self.total_steps:
            epoch = self.state.step // self.steps_per_epoch
            self.state.epoch = epoch
            batches = epoch_order(self.train_set.lengths, cfg.seed, epoch, cfg.batch_size, cfg.window)[
                self.state.step % self.steps_per_epoch :
            ]
            batches = [self.dist.shard(b) for b in batches]
            loader = DataLoader(
                self.train_set, batch_sampler=batches, generator=loader_generator, collate_fn=collate_transitions
            )
            t0 = time.perf_counter()
            for items in loader:
                row = self._train_step(self._batch(items))
                self.state.step += 1
                row.update(
                    split="train",
                    step=self.state.step,
                    epoch=epoch,
                    samples_per_s=cfg.batch_size / (time.perf_counter() - t0),
                    effective_batch=cfg.batch_size,
                )
                self._log(row)
                progress.update(self.state.step, row)
                if self.dist.active and self.dist.any(termination_requested()):
                    raise Terminated  # every process at the same step, none inside a collective
                t0 = time.perf_counter()
                if self.state.step % cfg.checkpoint_every == 0:
                    self.save()
                if self.state.step >= self.total_steps:
                    break
                if self.dist.any(time.monotonic() > deadline):
                    self.total_steps, self.state.stopped = self.state.step, "time"
                    break
            if self.state.step % self.steps_per_epoch == 0 or self.state.step >= self.total_steps:
                last_val = self.validate() if self.dist.main else {}
                self._log(last_val)
                if self.dist.main:
                    progress.note(last_val)
                score = selection_score(last_val, self.config.model) if self.dist.main else -math.inf
                score = self.dist.from_main(score)
                if score > self.state.best_score:
                    self.state.best_score = score
                    self.save(BEST)
                if self._levelled_off(score):
                    self.total_steps, self.state.stopped = self.state.step, "plateau"
                if self.state.step >= self.total_steps:
                    self.state.stopped = self.state.stopped or "steps"
                self.save()
        progress.close()
        return last_val

    def _levelled_off(self, score: float) -> bool:
        """Counts this validation for --plateau; True once `plateau` in a row brought no gain."""
        reference = self.state.plateau_score
        threshold = (
            reference if reference == -math.inf else reference + PLATEAU_GAIN * abs(reference)
        )  # -inf + inf is nan
        if score > threshold:
            self.state.plateau_score, self.state.stale = score, 0
        else:
            self.state.stale += 1
        return self.config.plateau is not None and self.state.stale >= self.config.plateau

    def _train_step(self, batch: dict[str, torch.Tensor]) -> dict:
        self.model.train()
        if self.dist.active:  # each process's edge samples from (seed, step, rank): exact on resume
            torch.manual_seed(self.config.seed * 1_000_003 + self.state.step * 1_009 + self.dist.rank)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.precision == "bfloat16"):
            losses, extras = self.step_module(batch)
        self.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        norms = {}
        for part, limit in (("image", self.config.clip_image), ("graph", self.config.clip_graph)):
            params = self.model.image_parameters() if part == "image" else self.model.graph_parameters()
            norms[part] = float(torch.nn.utils.clip_grad_norm_(params, limit if limit is not None else math.inf))
        row = {k: float(v.detach()) for k, v in losses.items()}
        bad = not all(math.isfinite(v) for v in (row["total"], *norms.values()))
        if self.dist.any(bad):  # every process skips the step, so the replicas stay equal
            self.optimizer.zero_grad(set_to_none=True)
            self._non_finite += 1
            if self._non_finite >= NON_FINITE_LIMIT:
                terms = ", ".join(f"{k} {v:.4g}" for k, v in row.items())
                raise NonFiniteTraining(
                    f"step {self.state.step + 1}: the loss or its gradients were not finite {self._non_finite} "
                    f"steps in a row, none applied ({terms}; gradient norms image {norms['image']:.4g}, graph "
                    f"{norms['graph']:.4g}); last.pt and best.pt hold finite weights from before"
                )
        else:
            self._non_finite = 0
            self.optimizer.step()
            self.scheduler.step()  # the schedule counts applied steps
        row.update(extras, skipped=float(bad))
        if self.dist.active:
            row = self.dist.mean(row)
        row["lr"] = self.scheduler.get_last_lr()[0]
        row["grad_norm_image"], row["grad_norm_graph"] = norms["image"], norms["graph"]
        return row

    def validate(self) -> dict:
        """Every loss and the keypoint forward error on held-out episodes, plus the section 7 metrics."""
        row: dict = {"split": "val", "step": self.state.step, "epoch": self.state.epoch}
        if self.val_set is not None:
            row.update(validate_model(self.model, self.val_set, self.config.batch_size, MAX_VAL_SAMPLES))
        return row


class _Progress:
    """Training's text (step, losses, samples/s, ETA) on the package's progress display: a bar on a
    terminal, a plain line every 50 steps otherwise; nothing on ranks other than 0 (enabled False)."""

    def __init__(self, total: int, stream: TextIO, deadline: float = math.inf, enabled: bool = True) -> None:
        self.total, self.deadline = total, deadline
        self.display = ProgressDisplay(total, stream, every=50, enabled=enabled)
        self.start = time.perf_counter()
        self.first_step: int | None = None

    def update(self, step: int, row: dict) -> None:
        if self.first_step is None:
            self.first_step = step - 1
        done = step - self.first_step
        rate = done / max(1e-9, time.perf_counter() - self.start)
        eta = min((self.total - step) / rate if rate > 0 else math.inf, self.deadline - time.monotonic())
        losses = " ".join(
            f"{k} {row[k]:.4g}" for k in ("rec", "spread", "fwd", "ctr", "feature", "inverse", "position") if k in row
        )
        px = " ".join(
            f"{name} {row[k]:.2f}px"
            for k, name in (("kp_forward_px", "kp"), ("object_forward_px", "objects"))
            if k in row
        )
        text = (
            f"step {step}/{self.total} loss {row['total']:.4f} {losses} {px} {row['samples_per_s']:.0f} samples/s "
            f"ETA {eta / 60:.1f} min"
        )
        self.display.update(step, text)

    def note(self, row: dict) -> None:
        keys = (
            "total",
            "rec",
            "kp_forward_px",
            "object_forward_px",
            "on_object",
            "coverage",
            "position_error_mm",
            "nothing_moves_mm",
        )
        text = "val " + " ".join(f"{k} {row[k]:.4g}" for k in keys if isinstance(row.get(k), float))
        self.display.note(f"step {row['step']}: {text}")

    def close(self) -> None:
        self.display.close()
