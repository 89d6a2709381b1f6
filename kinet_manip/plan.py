"""Closed-loop rearrangement toward a goal image with a trained KINet.

    python -m kinet_manip.plan                                                    # the shipped model, GraphMPC,
                                                                                  # 5 episodes x 40 steps
    python -m kinet_manip.plan --checkpoint logs/runs/first                       # your own model
    python -m kinet_manip.plan --checkpoint logs/runs/first --planner graphmpc,random,oracle --episodes 10
    python -m kinet_manip.plan --checkpoint logs/runs/first --out logs/plan/mine --resume   # continue a run
    python -m kinet_manip.plan --suite generalisation --out logs/plan/suite       # every scene kind, one table
                                                                                  # (planning/suite.py)

Each episode places the objects at a random goal, renders the goal image, resets them to a random
start, then plans and pushes for --steps steps. Episode i's scenes depend only on --seed and i, so every
planner meets the same ones. Writes summary.json, distance.png and one MCAP episode per planner and
episode under --out; --rerun adds a recording of goals, keypoints and candidate pushes.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

from kinet_manip.cli import (
    Parser,
    disk_full_exit,
    fail,
    given_options,
    interrupt_code,
    terminate_as_interrupt,
    ycb_root_option,
)
from kinet_manip.errors import CheckpointError, ConfigError, KinetError
from kinet_manip.planning.config import PlanConfig
from kinet_manip.settings import add_options, chosen
from kinet_manip.sim.config import CAMERAS, WorldConfig

PROG = "python -m kinet_manip.plan"
D = PlanConfig(checkpoint=Path("."), out=Path("."))
RUN = ("planners", "episodes", "steps", "candidates", "score", "horizon", "iterations")
WORLD = ("arena", "robot", "objects", "geometry", "background", "ycb_objects", "control_freq")
OPTIONS = {
    "planner": "--planner",
    "image_size": "--image-size",
    **{k: "--" + k.replace("_", "-") for k in (*RUN, *WORLD, "seed")},
}


def parser() -> argparse.ArgumentParser:
    p = Parser.for_command(PROG, __doc__)
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="a train run folder (best.pt, else last.pt) or a .pt file (default: the shipped model that fits "
        "the arena, background and camera, assets/models/README.md)",
    )
    add_options(p, PlanConfig, RUN, D)
    add_options(p, WorldConfig, WORLD, D.world)
    p.add_argument(
        "--camera",
        default=None,
        help=f"the planning view, from {', '.join(CAMERAS)}; must be the model's (default: the model's)",
    )
    p.add_argument("--image-size", type=int, default=None, help="must equal the model's (default: the model's)")
    add_options(p, WorldConfig, ("ycb_root",), D.world)
    add_options(p, PlanConfig, ("seed",), D)
    p.add_argument(
        "--out", type=Path, default=None, help="run folder; new or empty unless --resume (default logs/plan/<time>)"
    )
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out: finished episodes are read back, not redone"
    )
    p.add_argument(
        "--rerun", type=Path, default=None, metavar="OUT.rrd", help="also write a rerun recording of every episode"
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    return p


def parse(argv: list[str] | None) -> argparse.Namespace:
    """The options; with --resume, every one not on the command line is the run folder's (adopt_recorded)."""
    args = parser().parse_args(argv)
    if args.resume and args.out is not None:
        adopt_recorded(args, given_options(parser(), argv))
    return args


def adopt_recorded(args: argparse.Namespace, given: set[str]) -> None:
    """Fill the options not given with the settings the run in --out was planned with, so that
    `--out R --resume` alone continues it; a folder without a readable config is left to prepare_output
    to refuse, and a given option that differs is refused there, naming both values."""
    from kinet_manip.planning.run import CONFIG

    try:
        recorded = PlanConfig.from_json(json.loads((args.out / CONFIG).read_text()))
    except (OSError, ValueError, TypeError, KinetError):
        return
    keep = {
        "checkpoint": recorded.checkpoint,
        "camera": recorded.world.cameras[0],
        "image_size": recorded.world.image_size,
        "seed": recorded.seed,
        **{n: getattr(recorded, n) for n in RUN},
        **{n: getattr(recorded.world, n) for n in (*WORLD, "ycb_root")},
    }
    for name, value in keep.items():
        if name not in given:
            setattr(args, name, value)


def build(args: argparse.Namespace, model_size: int, model_camera: str) -> PlanConfig:
    """The validated config; CheckpointError when the world asked for differs from what the model saw."""
    if args.image_size is not None and args.image_size != model_size:
        raise CheckpointError(
            f"--image-size {args.image_size} differs from the model's {model_size} px frames ({args.checkpoint})"
        )
    camera = args.camera or model_camera
    if camera != model_camera:
        raise CheckpointError(
            f"--camera {camera!r} differs from the camera the model was trained on "
            f"({model_camera!r}, {args.checkpoint})"
        )
    if args.resume and args.out is None:
        raise KinetError("--resume needs --out: the folder of the run to continue")
    out = args.out or Path("logs/plan") / time.strftime("%Y%m%d-%H%M%S")
    world = WorldConfig(
        **chosen(args, WORLD),
        cameras=(camera,),
        image_size=model_size,
        ycb_root=ycb_root_option(args.arena, args.ycb_root),
    )
    return PlanConfig(checkpoint=args.checkpoint, out=out, world=world, seed=args.seed, **chosen(args, RUN))


def main(argv: list[str] | None = None) -> int:
    terminate_as_interrupt()
    given = sys.argv[1:] if argv is None else argv
    if any(a == "--suite" or a.startswith("--suite=") for a in given):
        from kinet_manip.planning.suite import main as suite_main

        return suite_main(given)
    args = parse(argv)
    import numpy as np
    import torch

    for dtype in (np.float32, np.float64):  # cache finfo before denormals flush, or numpy warns that they are zero
        np.finfo(dtype)
    torch.set_flush_denormal(True)
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    from kinet_manip.export import shipped_for
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.planning.report import change_text
    from kinet_manip.planning.run import PLOT, SUMMARY, prepare_output, run_plan

    try:
        if args.checkpoint is None:
            args.checkpoint, fits = shipped_for(args.arena, args.background, args.camera or "top")
            kind = "trained on this kind of scene" if fits else "trained on blocks on the plain table: zero-shot here"
            print(
                "no --checkpoint: planning with the shipped model "
                f"{args.checkpoint.relative_to(args.checkpoint.parents[2])} "
                f"({kind}; assets/models/README.md)",
                flush=True,
            )
        model, trained = load_trained_model(args.checkpoint)
        config = build(args, model.config.image_size, trained.get("camera", "top"))
        if model.config.baseline and "cem" in config.planners:
            raise ConfigError(
                f"--planner cem: the {model.config.model!r} baseline plans one step at a time (use graphmpc or random)"
            )
        if args.rerun is not None and args.rerun.suffix != ".rrd":
            raise KinetError(f"--rerun {args.rerun} must end in .rrd")
        prepare_output(config, args.resume)
    except KinetError as exc:
        return fail(PROG, exc, OPTIONS)
    print(
        f"planning with {', '.join(config.planners)}: {config.episodes} episodes x {config.steps} steps, "
        f"{config.world.objects} {config.world.arena} ({config.world.geometry}, {config.world.background}), "
        f"{config.camera} view, into {config.out}",
        flush=True,
    )
    t0 = time.perf_counter()
    resume = f"{PROG} --out {shlex.quote(str(config.out))} --resume"
    try:
        summary = run_plan(config, model, lambda line: print(line, flush=True))
    except KeyboardInterrupt as exc:
        print(
            f"\ninterrupted; finished episodes are kept in {config.out}. Continue with:\n  {resume}",
            file=sys.stderr,
        )
        return interrupt_code(exc)
    except KinetError as exc:
        return fail(PROG, exc, OPTIONS)
    except OSError as exc:
        return disk_full_exit(PROG, exc, f"finished episodes are kept in {config.out}", resume)
    for name, s in summary["planners"].items():
        print(
            f"{name}: mean distance to goal {s['start_mm']:.0f} -> {s['final_mm']:.0f} mm "
            f"({change_text(s['start_mm'], s['final_mm'])}), "
            f"success {100 * s['success_rate']:.0f}%, {s['plan_ms_mean']:.1f} ms per decision"
        )
    if args.rerun is not None:
        from kinet_manip.viz.rerun_episode import write_recording

        files = [Path(f) for s in summary["planners"].values() for f in s["episode_files"]]
        print(f"rerun recording: {write_recording(files, args.rerun, application_id='kinet_manip_plan')}")
    print(f"took {time.perf_counter() - t0:.0f} s; summary {config.out / SUMMARY}, plot {config.out / PLOT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
