"""Summarise, check and view recorded episodes.

    python -m kinet_manip.replay logs/collect/blocks-...            # what the dataset holds
    python -m kinet_manip.replay logs/collect/blocks-... --check    # every CRC, topic, schema and count
    python -m kinet_manip.replay episode_000000.mcap --rerun ep.rrd # a rerun recording (open: rerun ep.rrd)
    python -m kinet_manip.replay episode_000000.mcap --spawn        # a live rerun viewer
    python -m kinet_manip.replay DATA --checkpoint RUN --rerun m.rrd # with a trained KINet's keypoints,
                                                                    # edges, predictions and rendered frames

Exit codes: 0 fine, 1 some file is bad (each named with what is wrong), 2 bad usage.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from kinet_manip.cli import Parser, command_line, disk_full_exit, fail, python_command
from kinet_manip.errors import DatasetError, KinetError

PROG = "python -m kinet_manip.replay"


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = Parser.for_command(PROG, __doc__)
    p.add_argument("path", type=Path, help="an episode file or a dataset folder")
    p.add_argument(
        "--check", action="store_true", help="verify every file and dataset.json; exit 1 naming each bad file"
    )
    p.add_argument(
        "--rerun", type=Path, metavar="OUT.rrd", default=None, help="write a rerun recording of the episodes"
    )
    p.add_argument("--spawn", action="store_true", help="open a live rerun viewer with the episodes")
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        metavar="RUN",
        help="a training run folder (best.pt, else last.pt) or .pt file: overlay what the model sees",
    )
    p.add_argument("--episodes", type=int, default=None, metavar="N", help="show only the first N episodes in rerun")
    return p.parse_args(argv)


def print_summary(report) -> None:
    eps = report.episodes
    attempts = sum(e.attempts for e in eps)
    executed = sum(e.executed for e in eps)
    kinds = Counter(k for e in eps for k in e.objects)
    counts = sorted({len(e.objects) for e in eps})
    cameras = sorted({c for e in eps for c in e.cameras})
    per = f"{counts[0]}-{counts[-1]}" if len(counts) > 1 else (str(counts[0]) if counts else "0")
    print(
        f"{report.root}: {len(eps)} episodes, {executed} pushes ({attempts - executed} rejected), "
        f"{per} objects per episode ({', '.join(f'{k} x{n}' for k, n in kinds.most_common())}), "
        f"cameras {','.join(cameras) or '-'}, {sum(e.duration for e in eps):.1f} simulated s"
    )
    if 1 < len(eps) <= 20:
        for e in eps:
            print(
                f"  {e.path.name}: {e.executed} pushes ({e.attempts - e.executed} rejected), "
                f"{len(e.objects)} objects, {e.duration:.1f} s"
            )


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    from kinet_manip.data.check import episode_files, inspect

    try:
        if args.rerun is not None and args.rerun.suffix != ".rrd":
            raise DatasetError(f"--rerun: the recording name must end in .rrd, got {str(args.rerun)!r}")
        if args.checkpoint is not None and args.rerun is None and not args.spawn:
            raise DatasetError("--checkpoint shows a model in rerun: add --rerun OUT.rrd or --spawn")
        model = None
        if args.checkpoint is not None:
            from kinet_manip.learn.inference import load_trained_model

            model = load_trained_model(args.checkpoint, kinet_only=True)[0]
        files = episode_files(args.path)
        report = inspect(args.path, check_index=args.check)
    except KinetError as exc:
        return fail(PROG, exc)
    print_summary(report)
    for path, messages in report.problems.items():
        for message in messages:
            print(f"bad: {path}: {message}", file=sys.stderr)
    if args.check:
        print("check: all files pass" if report.ok else f"check: {len(report.problems)} bad file(s)")
    good = [e.path for e in report.episodes if str(e.path) not in report.problems][: args.episodes]
    if args.rerun is not None or args.spawn:
        from kinet_manip.viz.rerun_episode import spawn_viewer, write_recording

        try:
            if not good:
                raise DatasetError(f"{args.path}: no readable episode to show ({len(files)} file(s) bad)")
            if args.rerun is not None:
                path = write_recording(good, args.rerun, model=model)
                print(
                    f"rerun recording of {len(good)} episode(s): {path} "
                    f"(open it with: {python_command('rerun')} {args.rerun})"
                )
            if args.spawn:
                spawn_viewer(good, model=model)
        except KinetError as exc:
            return fail(PROG, exc)
        except OSError as exc:
            return disk_full_exit(PROG, exc, "the episodes are untouched", command_line(PROG, argv))
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
