"""Reproduce the seed paper's experiments at a scale this machine can run: Table 1 (single-step
prediction error of KINet and the baselines), Table 2 (MPC with 1-5 objects, train and ood shapes),
Figures 3(a), 3(b) and 6.

    python -m kinet_manip.evaluate --scale tiny              # minutes: every table and figure, tiny data
    python -m kinet_manip.evaluate --scale small             # the README's numbers (hours here, in sittings)
    python -m kinet_manip.evaluate --scale small --only table1,figure3a
    python -m kinet_manip.evaluate --scale small --only table1 --split dev   # for choosing settings

The same command continues an interrupted evaluation: datasets, training runs, scores and MPC episodes
already in --out are reused. Each experiment writes <name>.json, <name>.md and (curves) <name>.png into
--out; results.md gathers every finished one. Settings are chosen with --split dev, which
scores on a dev collection and dev scenes; the default --split test reports, on collections and
scenes of seeds no choice looked at. Both share the datasets and training runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from kinet_manip.cli import (
    Parser,
    command_line,
    disk_full_exit,
    fail,
    interrupt_code,
    terminate_as_interrupt,
    ycb_root_option,
)
from kinet_manip.errors import ConfigError, KinetError
from kinet_manip.runfolder import RunLock, atomic_write, is_empty, refuse_if_busy
from kinet_manip.settings import integer

PROG = "python -m kinet_manip.evaluate"
CONFIG = "config.json"
RESULTS = "results.md"


def parse(argv: list[str] | None) -> argparse.Namespace:
    from kinet_manip.experiments.scales import SCALES
    from kinet_manip.experiments.tables import EXPERIMENTS

    p = Parser.for_command(PROG, __doc__)
    p.add_argument(
        "--scale", default="tiny", choices=list(SCALES), help="how much data, training and MPC (default tiny)"
    )
    p.add_argument(
        "--only", default=",".join(EXPERIMENTS), help=f"comma-separated, from {', '.join(EXPERIMENTS)} (default: all)"
    )
    p.add_argument(
        "--split",
        default="test",
        choices=["dev", "test"],
        help="which held-out collection and MPC scenes score: dev, for choosing settings; test, for reporting "
        "(default test; both share the training runs)",
    )
    p.add_argument("--out", type=Path, default=None, help="evaluation folder (default logs/evaluate/<scale>)")
    p.add_argument(
        "--ycb-root",
        type=Path,
        default=None,
        help="YCB objects for figure6 (default $KINET_YCB_ROOT, else ../shared/ycb beside this checkout)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="training runs and MPC units at a time, one torch thread each (default: the scale's, 2 at small)",
    )
    p.add_argument(
        "--commands",
        action="store_true",
        help="write --out/commands.sh, the Ray collection and torchrun training commands of the scale with "
        "their cost at the rates measured here, and run nothing (for --scale paper on a cluster)",
    )
    p.add_argument("--ray-address", default="auto", help="--commands: the Ray cluster to collect on (default auto)")
    p.add_argument("--gpus", type=int, default=8, help="--commands: GPUs per torchrun training run (default 8)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    return p.parse_args(argv)


def _experiments(text: str) -> list[str]:
    from kinet_manip.experiments.tables import EXPERIMENTS

    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in EXPERIMENTS]
    if not names or unknown:
        raise ConfigError(f"--only must name experiments from {', '.join(EXPERIMENTS)}, got {text!r}")
    return names


def _default_ycb(root: Path | None) -> Path | None:
    """--ycb-root, else $KINET_YCB_ROOT, else the ../shared/ycb beside a source checkout, if there is one."""
    if root is not None or os.environ.get("KINET_YCB_ROOT"):
        return root
    beside = Path(__file__).resolve().parents[2] / "shared" / "ycb"
    return beside if beside.is_dir() else None


def _check_folder(out: Path, settings: dict) -> None:
    """Refuse a file, or a folder an evaluation at other settings wrote; writes nothing."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    refuse_if_busy(out)
    path = out / CONFIG
    if out.is_dir() and not is_empty(out):
        try:
            previous = json.loads(path.read_text())
        except (OSError, ValueError):
            raise ConfigError(
                f"--out {out} is not empty and holds no readable {CONFIG}: not an evaluation folder"
            ) from None
        if any(previous.get(k) != v for k, v in settings.items()):
            detail = ", ".join(
                f"{k}: {previous.get(k)!r} there, {v!r} now" for k, v in settings.items() if previous.get(k) != v
            )
            raise ConfigError(f"--out {out} holds an evaluation at other settings ({detail}); choose another folder")


def _write_commands(args: argparse.Namespace, scale, out: Path, ycb_root: Path | None, settings: dict) -> int:
    """--commands: config.json and commands.sh into --out, the cost table on stdout; nothing runs."""
    from kinet_manip.experiments.cluster import cost, cost_table, write_script
    from kinet_manip.experiments.work import Workspace
    from kinet_manip.runfolder import write_json_atomic

    try:
        with RunLock(out, PROG):
            write_json_atomic(out / CONFIG, settings)
            ws = Workspace(scale, out, ycb_root, split=args.split)
            path = write_script(ws, out / "commands.sh", args.ray_address, scale.jobs, args.gpus)
    except KinetError as exc:
        return fail(PROG, exc)
    print(cost_table(cost(ws)))
    print(
        f"commands: {path} (collection on Ray at {args.ray_address}, "
        f"training with torchrun on {args.gpus} GPUs, then the evaluation)"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    terminate_as_interrupt()
    args = parse(argv)
    again = command_line(PROG, argv)  # the same command continues
    try:
        from kinet_manip.experiments.scales import scale_named
        from kinet_manip.experiments.tables import EXPERIMENTS

        scale = scale_named(args.scale)
        names = _experiments(args.only)
        out = args.out or Path("logs") / "evaluate" / scale.name
        ycb_root = ycb_root_option("ycb", _default_ycb(args.ycb_root)) if "figure6" in names else args.ycb_root
        if args.jobs is not None:
            integer("--jobs", args.jobs, 1, 1024)
            scale = replace(scale, jobs=args.jobs)
        integer("--gpus", args.gpus, 1, 1024)
        # every size, so a scale redefined since is not mixed with old parts; not how many run at once
        settings = {k: v for k, v in scale.to_json().items() if k not in ("jobs", "workers")}
        _check_folder(out, settings)
        if args.threads is not None and args.threads < 1:
            raise ConfigError(f"--threads must be a positive integer, got {args.threads}")
    except KinetError as exc:
        return fail(PROG, exc)
    if args.commands:
        return _write_commands(args, scale, out, ycb_root, settings)
    import numpy as np
    import torch

    for dtype in (np.float32, np.float64):  # cache finfo before denormals flush, or numpy warns that they are zero
        np.finfo(dtype)
    torch.set_flush_denormal(True)
    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    from kinet_manip.experiments.work import Workspace
    from kinet_manip.runfolder import write_json_atomic

    quiet = open(os.devnull, "w") if scale.name == "tiny" else None
    t0 = time.perf_counter()
    results = RESULTS if args.split == "test" else RESULTS.replace(".md", f"-{args.split}.md")
    try:
        with RunLock(out, PROG):  # a second evaluation on this folder stops here, before touching anything
            write_json_atomic(out / CONFIG, settings)
            ws = Workspace(
                scale, out, ycb_root, log=lambda line: print(line, flush=True), stream=quiet, split=args.split
            )
            for name in names:
                print(f"== {name} ({scale.name} scale, {args.split} split)", flush=True)
                EXPERIMENTS[name](ws)
                print(f"{name}: {out / (ws.result_name(name) + '.md')}", flush=True)
            parts = [
                (out / f"{ws.result_name(n)}.md").read_text()
                for n in EXPERIMENTS
                if (out / f"{ws.result_name(n)}.md").is_file()
            ]
            atomic_write(out / results, f"# Results at {scale.name} scale, {args.split} split\n\n" + "\n".join(parts))
    except KeyboardInterrupt as exc:
        print(f"\ninterrupted; finished parts are kept in {out}. Continue with:\n  {again}", file=sys.stderr)
        return interrupt_code(exc)
    except KinetError as exc:
        return fail(PROG, exc)
    except OSError as exc:
        return disk_full_exit(PROG, exc, f"finished parts are kept in {out}", again)
    finally:
        if quiet is not None:
            quiet.close()
    print(f"took {time.perf_counter() - t0:.0f} s; {out / results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
