"""A blocks model from nothing, by one command: collect the shipped blocks model's first episodes, train KINet
on it for a fixed time, export the model file, and say how long each part took.

    python -m kinet_manip.recipe                          # what `make model` runs, into logs/model-<date>-<time>/
    python -m kinet_manip.recipe --episodes 300 --minutes 14 --threads 1 --out logs/model-300   # the shipped data

The data are the first 60 of the shipped blocks model's 300 episodes (30 random pushes of 3 to 5 blocks,
top camera, 64 px, collection seed 1), the model KINet with the defaults and ten keypoints; --minutes bounds
the training (the clock starts after the data are read). Writes <out>/data (the episodes), <out>/run (the train run
folder: checkpoints, metrics, curves) and <out>/kinet-blocks.pt (the exported best.pt), then prints the
command that plans with it.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

from kinet_manip.cli import Parser, fail, python_command
from kinet_manip.errors import ConfigError

PROG = "python -m kinet_manip.recipe"
# The shipped blocks model's collection and training settings (assets/models/README.md); it trains on 300
# episodes for 2,400 steps, the recipe on the first EPISODES for --minutes.
EPISODES = 60
COLLECT = ("--pushes", "30", "--objects", "3-5", "--cameras", "top", "--seed", "1")
TRAIN = ("--keypoints", "10", "--seed", "0", "--epochs", "100000")


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = Parser.for_command(PROG, __doc__)
    cores = os.cpu_count() or 1
    p.add_argument("--minutes", type=float, default=4.0, help="training time (default 4)")
    p.add_argument(
        "--episodes",
        type=int,
        default=EPISODES,
        help=f"episodes to collect (default {EPISODES}; the shipped model's 300; fewer for a quick look)",
    )
    p.add_argument("--workers", type=int, default=cores, help=f"collection processes (default {cores}, one per core)")
    p.add_argument("--threads", type=int, default=cores, help=f"training threads (default {cores}, one per core)")
    p.add_argument("--out", type=Path, default=None, help="a new folder (default logs/model-<date>-<time>)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    from kinet_manip import collect, export, train

    args = parse(argv)
    out = args.out or Path("logs") / f"model-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        if out.exists():
            raise ConfigError(f"--out {out} exists; the recipe writes a new folder")
        if args.minutes <= 0:
            raise ConfigError(f"--minutes must be above 0, got {args.minutes}")
        for name in ("episodes", "workers", "threads"):
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name} must be at least 1, got {getattr(args, name)}")
    except ConfigError as exc:
        return fail(PROG, exc)
    data, run, model = out / "data", out / "run", out / "kinet-blocks.pt"
    steps = (
        (
            "collection",
            collect.main,
            ["--episodes", str(args.episodes), *COLLECT, "--workers", str(args.workers), "--out", str(data)],
        ),
        (
            "training",
            train.main,
            [
                "--data",
                str(data),
                "--out",
                str(run),
                *TRAIN,
                "--threads",
                str(args.threads),
                "--time-limit",
                str(args.minutes),
            ],
        ),
        ("export", export.main, [str(run), str(model)]),
    )
    start, took = time.perf_counter(), []
    for name, command, command_args in steps:
        t0 = time.perf_counter()
        code = command(command_args)
        took.append(f"{name} {time.perf_counter() - t0:.0f} s")
        if code != 0:
            print(f"{PROG}: {name} failed (exit code {code}); what it finished is in {out}", file=sys.stderr)
            return code
    print(
        f"model in {time.perf_counter() - start:.0f} s ({', '.join(took)}): {model}\n"
        f"plan with it:  {python_command('kinet_manip.plan')} --checkpoint {shlex.quote(str(model))} --episodes 6"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
