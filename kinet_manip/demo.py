"""The whole loop in about a minute: collect a small dataset, check it, plan with the shipped model,
and write the pictures and recordings to look at.

    python -m kinet_manip.demo                     # what `make demo` runs, into logs/demo-<date>-<time>/
    python -m kinet_manip.demo --episodes 8 --steps 40 --out logs/demo-mine

Writes under --out: data/ (the episodes, as `collect` writes them), pushes.png (episode 0's frames with
the pushes between them), episodes.rrd, plan/ (as `plan` writes it: summary, distance plot, the
episode and its goal / start / final picture) and plan.rrd; then prints the commands that open them.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

from kinet_manip.cli import Parser, fail, python_command
from kinet_manip.errors import CheckpointError, ConfigError, KinetError

PROG = "python -m kinet_manip.demo"


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = Parser.for_command(PROG, __doc__)
    p.add_argument("--episodes", type=int, default=4, help="episodes to collect (default 4)")
    p.add_argument("--pushes", type=int, default=10, help="random pushes per episode (default 10)")
    p.add_argument("--steps", type=int, default=20, help="steps of the planned episode (default 20)")
    p.add_argument("--seed", type=int, default=0, help="collection and planning seed (default 0)")
    p.add_argument("--out", type=Path, default=None, help="a new folder (default logs/demo-<date>-<time>)")
    return p.parse_args(argv)


def _sheet_of_first_episode(data: Path, out: Path) -> Path:
    """Episode 0's top-camera frames in a row, each with the push executed from it."""
    from kinet_manip.data import schema as S
    from kinet_manip.data.reader import open_episode
    from kinet_manip.viz.sheets import save_sheet, sheet

    episode = open_episode(data / S.episode_name(0))
    camera = episode.cameras[0]
    frames = episode.images[camera]
    pushes = [*episode.executed_pushes(camera).tolist(), None]
    labels = [f"frame {k}" for k in range(len(frames))]
    return save_sheet(sheet(frames, labels, pushes), out / "pushes.png")


def run(out: Path, episodes: int, pushes: int, steps: int, seed: int) -> None:
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.run import collect
    from kinet_manip.data.check import inspect
    from kinet_manip.export import SHIPPED
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.planning.config import PlanConfig
    from kinet_manip.planning.run import PLOT, run_plan
    from kinet_manip.viz.rerun_episode import write_recording

    if out.exists():
        raise ConfigError(f"--out {out} exists; the demo writes a new folder")
    if not SHIPPED.is_file():
        raise CheckpointError(f"the shipped model {SHIPPED} is missing")
    t0 = time.perf_counter()
    data = out / "data"
    config = CollectConfig(episodes=episodes, pushes=pushes, seed=seed)
    print(
        f"1/4 collecting {episodes} episodes x {pushes} random pushes (3 blocks, top camera, 64 px) into {data}",
        flush=True,
    )
    collect(config, data, workers=min(2, os.cpu_count() or 1))
    report = inspect(data, check_index=True)
    if not report.ok:
        raise KinetError(
            f"{data}: the check found {len(report.problems)} bad file(s); "
            f"run {python_command('kinet_manip.replay')} {data} --check"
        )
    print(
        f"2/4 checked {len(report.episodes)} episodes: every file passes; "
        f"episode 0 with its pushes: {_sheet_of_first_episode(data, out)}",
        flush=True,
    )
    episodes_rrd = write_recording([e.path for e in report.episodes], out / "episodes.rrd")
    model = load_trained_model(SHIPPED, kinet_only=True)[0]
    plan = PlanConfig(checkpoint=SHIPPED, out=out / "plan", episodes=1, steps=steps, seed=seed)
    print(f"3/4 planning one episode of {steps} steps with GraphMPC and the shipped model ({SHIPPED.name})", flush=True)
    summary = run_plan(plan, model, lambda line: print(f"    {line}", flush=True))
    files = [Path(f) for s in summary["planners"].values() for f in s["episode_files"]]
    plan_rrd = write_recording(files, out / "plan.rrd", application_id="kinet_manip_plan")
    rerun = python_command("rerun")
    print(
        f"4/4 done in {time.perf_counter() - t0:.0f} s. Look at:\n"
        f"    {out / 'pushes.png'}\n    {plan.out / PLOT}\n    {Path(files[0]).with_suffix('.png')}\n"
        f"    {rerun} {shlex.quote(str(episodes_rrd))}\n    {rerun} {shlex.quote(str(plan_rrd))}"
    )


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    out = args.out or Path("logs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        for name in ("episodes", "pushes", "steps"):
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name} must be at least 1, got {getattr(args, name)}")
        run(out, args.episodes, args.pushes, args.steps, args.seed)
    except KinetError as exc:
        return fail(PROG, exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
