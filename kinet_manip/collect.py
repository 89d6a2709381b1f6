"""Collect random-push episodes into a dataset folder, one MCAP file per episode.

    python -m kinet_manip.collect                       # 3 blocks, top camera, 64x64: a small dataset in ~2 min
    python -m kinet_manip.collect --arena ycb --objects 2-4 --pushes 60 --episodes 100 --workers 2
    python -m kinet_manip.collect --out logs/mine --resume   # continue an interrupted run, its settings read back
    python -m kinet_manip.collect --backend ray --ray-address auto --workers 64 --episodes 10000   # on a Ray cluster

Each episode's content depends only on --seed and its index, not on --backend, --workers or on resuming.
"""

from __future__ import annotations

import os

# numpy's and scipy's OpenBLAS each start a thread pool at import, which collection's 3x3 to 9x9
# matrices never use; without them this process has one thread when it forks its workers
# (collection.local_pool). A user's own choice wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import shlex
import sys
import time
from pathlib import Path

from kinet_manip.cli import (
    INTERRUPTED,
    TERMINATED,
    Parser,
    disk_full_exit,
    exit_now,
    fail,
    given_options,
    interrupt_code,
    python_command,
    terminate_as_interrupt,
    ycb_root_option,
)
from kinet_manip.collection.config import CollectConfig
from kinet_manip.data.schema import DATASET_INDEX, EPISODE_GLOB
from kinet_manip.errors import ConfigError, KinetError
from kinet_manip.settings import add_options, chosen
from kinet_manip.sim.config import WorldConfig

PROG = "python -m kinet_manip.collect"
DEFAULTS = CollectConfig()
WORLD = ("arena", "robot", "geometry", "background", "cameras", "image_size", "ycb_root", "ycb_objects", "control_freq")
RUN = ("objects", "episodes", "pushes", "seed")


def parser() -> argparse.ArgumentParser:
    p = Parser.for_command(PROG, __doc__)
    add_options(p, WorldConfig, WORLD[:1], DEFAULTS.world)
    add_options(p, CollectConfig, RUN[:3], DEFAULTS)
    add_options(p, WorldConfig, WORLD[1:], DEFAULTS.world)
    add_options(p, CollectConfig, RUN[3:], DEFAULTS)
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="episodes run at once: this process and N-1 more, or the CPUs of a local Ray (default 1)",
    )
    p.add_argument(
        "--backend",
        default="local",
        choices=("local", "ray"),
        help="local: this machine's processes; ray: Ray tasks, retried if a worker dies (the ray extra) "
        "(default local)",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="join the Ray cluster at ADDR (e.g. auto, or ray://head:10001) instead of starting a local one",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="dataset folder; must be new or empty unless --resume (default logs/collect/<arena>-<time>)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the dataset in --out with its recorded settings: finished episodes are kept, the rest "
        "written; an option given as well must agree with them (--episodes may grow the dataset)",
    )
    return p


OPTIONS = {k: "--" + k.replace("_", "-") for k in (*WORLD, *RUN)}


def parse(argv: list[str] | None) -> argparse.Namespace:
    args = parser().parse_args(argv)
    args.given = given_options(parser(), argv)
    return args


def _recorded(out: Path | None) -> CollectConfig | None:
    """The settings a dataset folder was collected with (its dataset.json), or None."""
    if out is None or not (Path(out) / DATASET_INDEX).is_file():
        return None
    from kinet_manip.data.dataset_index import load_index

    return load_index(Path(out) / DATASET_INDEX).config


def build(args: argparse.Namespace) -> tuple[CollectConfig, Path]:
    """The validated config and output folder; raises KinetError (nothing is written). With --resume,
    the settings not written on the command line are the dataset's recorded ones."""
    world, run = chosen(args, WORLD), chosen(args, RUN)
    recorded = _recorded(args.out) if args.resume else None
    if recorded is not None:
        given = getattr(args, "given", set(WORLD) | set(RUN))
        world = {k: (v if k in given else getattr(recorded.world, k)) for k, v in world.items()}
        run = {k: (v if k in given else getattr(recorded, k)) for k, v in run.items()}
    world["ycb_root"] = ycb_root_option(world["arena"], world["ycb_root"])
    config = CollectConfig(world=WorldConfig(**world), **run)  # the world takes the largest object count
    if args.workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    if args.ray_address is not None and args.backend != "ray":
        raise ConfigError(f"--ray-address {args.ray_address} needs --backend ray")
    if args.backend == "ray":
        from kinet_manip.collection.ray_backend import require_ray

        require_ray()
    if args.resume and args.out is None:
        raise ConfigError("--resume needs --out: the folder of the dataset to continue")
    out = args.out or Path("logs/collect") / f"{args.arena}-{time.strftime('%Y%m%d-%H%M%S')}"
    return config, out


def _disk_full(exc: OSError, out: Path) -> int:
    """A full disk ends collection with one line (DISK_FULL); any other OSError propagates."""
    kept = len(list(out.glob(EPISODE_GLOB))) if out.is_dir() else 0
    return disk_full_exit(
        PROG, exc, f"{kept} finished episodes are kept in {out}", f"{PROG} --out {shlex.quote(str(out))} --resume"
    )


def main(argv: list[str] | None = None) -> int:
    terminate_as_interrupt()
    args = parse(argv)
    from kinet_manip.collection.run import collect, prepare_output

    out = args.out or Path(".")
    try:
        config, out = build(args)
        prepare_output(config, out, args.resume)
    except KinetError as exc:
        return fail(PROG, exc, OPTIONS)
    except OSError as exc:
        return _disk_full(exc, out)
    w = config.world
    print(
        f"collecting {config.episodes} episodes x {config.pushes} pushes ({w.arena}, objects "
        f"{config.objects[0]}-{config.objects[1]}, cameras {','.join(w.cameras)}, {w.image_size} px) into {out}",
        flush=True,
    )
    t0 = time.perf_counter()
    try:
        result = collect(
            config, out, workers=args.workers, resume=args.resume, backend=args.backend, ray_address=args.ray_address
        )
    except KeyboardInterrupt as exc:
        print(
            f"\ninterrupted; finished episodes are kept in {out}. Continue with:\n"
            f"  {PROG} --out {shlex.quote(str(out))} --resume",
            file=sys.stderr,
        )
        return interrupt_code(exc)
    except KinetError as exc:
        return fail(PROG, exc, OPTIONS)
    except OSError as exc:
        return _disk_full(exc, out)
    elapsed = time.perf_counter() - t0
    index = result.index
    pushes = sum(e["executed"] for e in index.episodes.values())
    print(
        f"wrote {len(result.written)} episodes ({len(result.adopted)} found finished, {len(index.episodes)} in all, "
        f"{pushes} pushes) in {elapsed:.0f} s: {out}"
    )
    for i, message in sorted(result.failed.items()):
        print(f"episode {i:06d} failed: {message}", file=sys.stderr)
    replay, rrd = python_command("kinet_manip.replay"), shlex.quote(str(out / "episodes.rrd"))
    print(f"summary and checks:  {replay} {shlex.quote(str(out))} --check")
    print(f"view in rerun:       {replay} {shlex.quote(str(out))} --rerun {rrd} && {python_command('rerun')} {rrd}")
    return 1 if result.failed else 0


if __name__ == "__main__":
    code = main()
    if code in (INTERRUPTED, TERMINATED):
        sys.exit(code)  # the workers were stopped mid-run: the interpreter's exit releases their queues
    exit_now(code)  # every file is closed, the index written and the workers gone by now
