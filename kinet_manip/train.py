"""Train KINet (images and pushes only) or a baseline of the paper (--model forw|forwinv|in|visin)
from a collect dataset.

    python -m kinet_manip.train --data logs/collect/blocks-... --out logs/runs/first
    python -m kinet_manip.train --out logs/runs/first --resume               # continue, exactly
    python -m kinet_manip.train --out logs/runs/first --resume --epochs 40   # continue to 40 epochs

The run folder gets last.pt and best.pt (lowest validation L_rec; for a baseline, lowest object position
error), metrics.jsonl (every step's losses, and every epoch's validation), config.json and curves.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import warnings
from collections.abc import Iterable
from pathlib import Path

from kinet_manip.cli import (
    Parser,
    disk_full_exit,
    fail,
    given_options,
    interrupt_code,
    python_command,
    terminate_as_interrupt,
)
from kinet_manip.errors import CheckpointError, ConfigError, KinetError, NonFiniteTraining
from kinet_manip.learn.config import TrainConfig
from kinet_manip.model import registry
from kinet_manip.model.config import ModelConfig
from kinet_manip.settings import add_options, chosen, field_docs, flags, from_json, internal_reason

PROG = "python -m kinet_manip.train"
DIVERGED = 1  # the exit code of a run stopped by non-finite steps (docs/training.md)
RUN = (
    "epochs",
    "max_steps",
    "batch_size",
    "window",
    "lr",
    "warmup_steps",
    "device",
    "seed",
    "camera",
    "skip_bad",
    "val_fraction",
    "checkpoint_every",
    "time_limit_min",
    "plateau",
    "clip_image",
    "clip_graph",
    "precision",
    "init",
)


def own(kind: type[ModelConfig]) -> tuple[str, ...]:
    """The settings of config class `kind` beyond every model's (ModelConfig's), each an option."""
    shared = {f.name for f in dataclasses.fields(ModelConfig)}
    return tuple(f.name for f in dataclasses.fields(kind) if f.name not in shared and internal_reason(f) is None)


SHARED = tuple(f.name for f in dataclasses.fields(ModelConfig) if internal_reason(f) is None)


def options() -> dict[str, str]:
    """{field: flag} of every option, for naming them in error messages."""
    found = flags(TrainConfig, ("data", "out", *RUN)) | flags(ModelConfig, SHARED)
    for kind in registry.config_classes():
        found |= flags(kind, own(kind))
    return found


def parser() -> argparse.ArgumentParser:
    p = Parser.for_command(PROG, __doc__)
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help=f"{field_docs(TrainConfig)['data']} (with --resume: the run's own unless given)",
    )
    add_options(p, TrainConfig, ("out",))
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last.pt, bit for bit on CPU"
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: all cores)")
    add_options(p.add_argument_group("training"), TrainConfig, RUN)
    add_options(
        p.add_argument_group("every model (each default with the reason it has that value)"),
        ModelConfig,
        SHARED,
        ModelConfig(),
    )
    model = next(a for a in p._actions if a.dest == "model")
    model.help = (
        "; ".join(
            f"{e.name}: {e.summary}" + (" (trained with object ground truth)" if e.reads_states else "")
            for e in registry.entries().values()
        )
        + f" (default {ModelConfig().model})"
    )
    added = set(SHARED)
    for kind in registry.config_classes():  # a field two config classes share is one option
        title = (kind.__doc__ or kind.__name__).strip().splitlines()[0].rstrip(".")
        models = ", ".join(registry.names(kind))
        fresh = [n for n in own(kind) if n not in added]
        add_options(
            p.add_argument_group(f"{title} (--model {models})"), kind, fresh, kind(model=registry.names(kind)[0])
        )
        added.update(fresh)
    return p


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = parser()
    args = p.parse_args(argv)
    if args.data is None and not args.resume:
        p.error("the following arguments are required: --data")
    args.given = given_options(parser(), argv)
    return args


def _refuse_other_family(kind: type[ModelConfig], given: Iterable[str], model: str) -> None:
    """A setting given on the command line that model `model`'s config class does not have is refused,
    naming the models that have it."""
    mine = {f.name for f in dataclasses.fields(kind)}
    for other in registry.config_classes():
        stray = [n for n in own(other) if n in given and n not in mine]
        if stray:
            raise ConfigError(
                f"{stray[0]} is a setting of --model {', '.join(registry.names(other))}, not of --model {model}"
            )


def resumed(args: argparse.Namespace, last: dict) -> TrainConfig:
    """--resume: the config that `last` (last.pt in --out, as read) recorded, with the options given on the
    command line in its place, so that `--out R --resume` alone continues the run; the trainer refuses a
    given option that may not change, naming both values."""
    given = getattr(args, "given", ())
    recorded = from_json(TrainConfig, last["config"])
    kind = type(recorded.model)
    if "model" in given and args.model != recorded.model.model:
        raise CheckpointError(f"--model {args.model}: the run in --out {args.out} trains {recorded.model.model}")
    _refuse_other_family(kind, given, recorded.model.model)
    model = {n: getattr(args, n) for n in (*SHARED, *own(kind)) if n in given}
    run = {n: getattr(args, n) for n in ("data", *RUN) if n in given}
    return dataclasses.replace(recorded, out=args.out, **run, model=dataclasses.replace(recorded.model, **model))


def build(args: argparse.Namespace, last: dict | None = None) -> TrainConfig:
    """The validated config; a setting of the other model family, given on the command line, is refused.
    With --init, the model's architecture is the init model's where the command line does not set it.
    With --resume, the run folder's recorded settings (resumed; from `last`, last.pt as already read,
    else read here)."""
    if args.resume:
        return resumed(args, last if last is not None else _last_checkpoint(args.out))
    given = getattr(args, "given", ())
    adopted = {}
    if args.init is not None:
        from kinet_manip.learn.trainer import architecture

        adopted = {k: v for k, v in architecture(args.init).items() if k not in given}
        args.model = adopted.get("model", args.model)
    kind = registry.config_class(args.model)
    _refuse_other_family(kind, given, args.model)
    fields = {f.name for f in dataclasses.fields(kind)} - {"image_size"}  # the image size comes from the data
    model = kind(**{**chosen(args, (*SHARED, *own(kind))), **{k: v for k, v in adopted.items() if k in fields}})
    return TrainConfig(data=args.data, out=args.out, model=model, **chosen(args, RUN))


def _last_checkpoint(out: Path) -> dict:
    from kinet_manip.learn.checkpoint import load_checkpoint
    from kinet_manip.learn.trainer import LAST

    return load_checkpoint(out / LAST)


def _disk_full(exc: OSError, trainer, resume: str) -> int:
    """A full disk ends training with one line naming the step last.pt holds; any other OSError propagates."""
    step, last = trainer.saved_step, trainer.config.out / "last.pt"
    kept = f"{last} holds step {step}" if step is not None else "no checkpoint was written yet"
    return disk_full_exit(PROG, exc, kept, resume)


def main(argv: list[str] | None = None) -> int:
    terminate_as_interrupt(defer=int(os.environ.get("WORLD_SIZE", "1")) > 1)  # torchrun: stop at a step
    args = parse(argv)
    import numpy as np
    import torch

    for dtype in (np.float32, np.float64):  # cache finfo before denormals flush, or numpy warns that they are zero
        np.finfo(dtype)
    torch.set_flush_denormal(True)  # before set_num_threads: denormal tails cost 3x
    processes = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))  # torchrun: share the cores among this machine's processes
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // processes))
    from kinet_manip.learn.curves import plot_curves
    from kinet_manip.learn.trainer import CURVES, METRICS, Trainer

    warnings.formatwarning = lambda message, category, *_: f"{PROG}: warning: {message}\n"  # one line, no source
    try:
        last = _last_checkpoint(args.out) if args.resume else None  # read once: the config and the weights
        trainer = Trainer(build(args, last), resume=args.resume, checkpoint=last)
    except KinetError as exc:
        return fail(PROG, exc, options())
    cfg = trainer.config
    if not trainer.dist.main:  # torchrun: process 0 reports for all
        sys.stdout = open(os.devnull, "w")
    keypoints = f"K = {cfg.model.keypoints}, " if hasattr(cfg.model, "keypoints") else ""
    parallel = (
        f", {trainer.dist.world} processes x {cfg.batch_size // trainer.dist.world} samples"
        if trainer.dist.active
        else ""
    )
    print(
        f"training {cfg.model.model} ({keypoints}{sum(p.numel() for p in trainer.model.parameters()):,} parameters) "
        f"on {len(trainer.train_set)} transitions, validating on {len(trainer.val_set) if trainer.val_set else 0}, "
        f"{trainer.device}, effective batch {cfg.batch_size}{parallel}, "
        f"from step {trainer.state.step} to {trainer.total_steps}"
        + (f"; skipped {len(trainer.skipped)} bad episode files (--skip-bad)" if trainer.skipped else ""),
        flush=True,
    )
    resume = f"{PROG} --out {shlex.quote(str(cfg.out))} --resume"
    try:
        result = trainer.run()
    except KeyboardInterrupt as exc:  # run() saved last.pt at the step reached
        if not trainer.dist.main:  # torchrun: process 0 speaks for all
            return interrupt_code(exc)
        print(
            f"\ninterrupted at step {trainer.state.step}; saved {cfg.out / 'last.pt'}. Continue with:\n  {resume}",
            file=sys.stderr,
        )
        return interrupt_code(exc)
    except NonFiniteTraining as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return DIVERGED
    except OSError as exc:
        return _disk_full(exc, trainer, resume)
    except KinetError as exc:
        return fail(PROG, exc, options())
    finally:
        trainer.dist.close()
    if not trainer.dist.main:
        return 0
    try:
        curves = plot_curves(cfg.out / METRICS, cfg.out / CURVES)
        try:
            from kinet_manip.viz.rerun_metrics import write_metrics_recording

            print(
                f"metrics in rerun: {python_command('rerun')} "
                f"{write_metrics_recording(cfg.out / METRICS, cfg.out / 'metrics.rrd')}"
            )
        except KinetError:  # rerun-sdk is an optional extra
            pass
    except OSError as exc:
        return _disk_full(exc, trainer, resume)  # a finished run's resume writes the curves again
    keys = ("coverage", "on_object", "position_error_mm", "nothing_moves_mm", "kp_forward_px")
    why = {
        "steps": "its steps are done",
        "plateau": f"validation levelled off (--plateau {cfg.plateau})",
        "time": f"--time-limit {cfg.time_limit_min:g} min reached" if cfg.time_limit_min else "",
    }.get(trainer.state.stopped, "")
    if why:
        print(f"stopped at step {trainer.state.step}: {why}")
    print("final validation: " + ", ".join(f"{k} {result[k]:.4g}" for k in keys if isinstance(result.get(k), float)))
    print(f"run folder: {cfg.out} (curves: {curves})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
