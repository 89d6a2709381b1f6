"""A seed sweep of KINet with the defaults: train each seed for a fixed time, score last.pt on unseen episodes.

    python -m kinet_manip.sweep --data logs/blocks3k --test logs/blocks-test --seeds 0-4 --minutes 10
    python -m kinet_manip.sweep --data ... --test ... --seeds 0-1 --minutes 10 --name map32 -- --map-size 32

Each seed trains as `python -m kinet_manip.train --seed N --threads 1 --time-limit M` (plus any train
options after `--`), `--parallel` at a time (two: one per core), its output in <out>/<name>/seedN.log. A
seed whose run folder already holds a finished run is scored again, not retrained; with --extend it resumes
for another M minutes first (--extend --minutes 10 on a 10-minute sweep: last.pt after 20 minutes); an
interrupted seed resumes from its last.pt. last.pt is scored on every transition of --test (a collection
the runs never saw, in the camera they were trained on) with the metrics of kinet_manip.learn.metrics; the
table has one row per seed, then the median and the worst of each column. It is also written to
<out>/<name>/sweep.md, and to sweep.json: each seed's row with its drawing errors (rec, render_mse,
copy_mse), then the median and worst rows.

Exit codes: 0 done, 1 a seed's training failed (its log is named), 2 bad usage, 130 or 143 interrupted
(what is trained is kept: run the same command to continue).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import signal
import statistics
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

from kinet_manip.cli import Parser, Terminated, fail, interrupt_code, python_command, terminate_as_interrupt
from kinet_manip.errors import CheckpointError, ConfigError, KinetError
from kinet_manip.learn.config import TrainConfig

if TYPE_CHECKING:
    from kinet_manip.data.dataset import PushTransitions

PROG = "python -m kinet_manip.sweep"
FAILED = 1  # the exit code of a sweep with a seed whose training failed
# (key, header, better): the worst of a column is its minimum where higher is better, else its maximum.
COLUMNS = (
    ("minutes", "minutes", "high"),
    ("steps", "steps", "high"),
    ("coverage", "coverage", "high"),
    ("on_object", "on object", "high"),
    ("position_error_mm", "position error (mm)", "low"),
    ("nothing_moves_mm", "nothing moves (mm)", "low"),
    ("gain", "below nothing moves", "high"),
    ("kp_forward_px", "keypoint forward (px)", "low"),
)
DRAWING = ("rec", "render_mse", "copy_mse")  # how well it draws: the bottleneck, from keypoints alone, copying I_t


class TrainingFailed(KinetError):
    """A seed's `python -m kinet_manip.train` exited with an error; the message names the seed and its log."""

    def __init__(self, seed: int, code: int, log: Path) -> None:
        lines = log.read_text(errors="replace").splitlines() if log.is_file() else []
        last = next((line.strip() for line in reversed(lines) if line.strip()), "")
        super().__init__(
            f"seed {seed}: training exited with code {code}" + (f" ({last})" if last else "") + f"; log: {log}"
        )
        self.seed, self.code, self.log = seed, code, log


def parse_seeds(text: str) -> list[int]:
    """ "0-4" or "0,2,5" to a list of seeds (each once, in the order given); ConfigError naming --seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi or lo)
        except ValueError:
            raise ConfigError(f"--seeds: expected e.g. 0-4 or 0,2,5, got {text!r}") from None
        if first < 0 or last < first:
            raise ConfigError(f"--seeds: {part.strip()!r} is no range of seeds >= 0 (e.g. 0-4)")
        seeds.extend(s for s in range(first, last + 1) if s not in seeds)
    return seeds


def finished(run: Path) -> bool:
    """Whether `run` holds a finished training run (its curves are drawn once its steps are done)."""
    return (run / "last.pt").is_file() and (run / "curves.png").is_file()


class Trainings:
    """The seeds' train processes. Each runs in its own session, so that Ctrl-C reaches it once, through
    `stop`: SIGINT or SIGTERM, which train answers by saving last.pt."""

    def __init__(self) -> None:
        self._live: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self._stopped = False

    def train(self, data: Path, run: Path, seed: int, minutes: float, extra: list[str], extend: bool = False) -> bool:
        """Train one seed into `run` (resuming its last.pt if there is one); False where `run` already held
        a finished run and nothing was trained. TrainingFailed if train exits with an error."""
        if finished(run) and not extend:
            return False
        command = [
            *(sys.executable, "-m", "kinet_manip.train", "--data", str(data), "--out", str(run)),
            *("--seed", str(seed), "--threads", "1", "--time-limit", str(minutes), "--epochs", "100000"),
            *extra,
        ]
        if (run / "last.pt").is_file():
            command.append("--resume")
        log = run.parent / f"seed{seed}.log"
        with self._lock:
            if self._stopped:
                return False
            with open(log, "a") as out:  # the process writes to its own copy of the descriptor
                process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
            self._live.add(process)
        try:
            code = process.wait()
        finally:
            with self._lock:
                self._live.discard(process)
        if code and not self._stopped:
            raise TrainingFailed(seed, code, log)
        return True

    def stop(self, sig: int) -> None:
        """Start no more seeds and send `sig` to every running one."""
        with self._lock:
            self._stopped = True
            for process in self._live:
                process.send_signal(sig)


def train_seeds(
    data: Path, folder: Path, seeds: list[int], minutes: float, extra: list[str], parallel: int, extend: bool
) -> list[int]:
    """Train every seed into folder/seedN, `parallel` at a time; the seeds trained (not already finished).
    Every seed runs to its end even when one fails, then the first failure is raised (TrainingFailed). On
    Ctrl-C or SIGTERM no seed starts and the running ones are sent the same, so that they save last.pt."""
    trainings = Trainings()
    pool = ThreadPoolExecutor(parallel)
    try:
        futures = {s: pool.submit(trainings.train, data, folder / f"seed{s}", s, minutes, extra, extend) for s in seeds}
        return [s for s, future in futures.items() if future.result()]
    except KeyboardInterrupt as exc:
        trainings.stop(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
        raise
    finally:
        pool.shutdown(wait=True)


def train_config(data: Path, run: Path, extra: list[str]) -> TrainConfig:
    """The config kinet_manip.train builds from the options after --, so that one it refuses is refused
    before any seed starts (an unknown option exits 2 as train's own usage error)."""
    from kinet_manip import train as train_cli

    args = train_cli.parse(["--data", str(data), "--out", str(run), *extra])
    try:
        return train_cli.build(args)
    except KinetError as exc:
        message = str(exc)
        option = train_cli.options().get(message.split(" ", 1)[0])  # named as train names it
        raise ConfigError(f"after --: {option + ': ' if option else ''}{message}") from None


def training_minutes(run: Path) -> float:
    """Minutes spent in optimizer steps behind last.pt, summed from metrics.jsonl's train rows (every
    sitting of a resumed run; validation and start-up not counted)."""
    from kinet_manip.learn.checkpoint import load_checkpoint

    step = load_checkpoint(run / "last.pt")["step"]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    seconds = sum(
        r["effective_batch"] / r["samples_per_s"] for r in rows if r.get("split") == "train" and r["step"] <= step
    )
    return seconds / 60


def score(run: Path, test: PushTransitions) -> dict[str, float]:
    """last.pt of `run` on every transition of `test` (a with_states PushTransitions): the metrics of
    learn.validation.validate_model, its step, its training minutes and the gain over nothing-moves."""
    from kinet_manip.learn.checkpoint import load_checkpoint
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.learn.validation import position_gain, validate_model

    path = run / "last.pt"
    row = validate_model(load_trained_model(path)[0], test)
    row["steps"] = load_checkpoint(path)["step"]
    row["minutes"] = training_minutes(run)
    row["gain"] = position_gain(row)
    return row


def summary(rows: dict[int, dict]) -> dict[str, dict[str, float]]:
    """The median and the worst of every column over the seeds' rows (nan values left out; nan where
    none is left). The worst is the minimum where higher is better, else the maximum."""
    out: dict[str, dict[str, float]] = {"median": {}, "worst": {}}
    for key, _, better in COLUMNS:
        column = [row[key] for row in rows.values() if not math.isnan(row.get(key, math.nan))]
        out["median"][key] = statistics.median(column) if column else math.nan
        out["worst"][key] = (min(column) if better == "high" else max(column)) if column else math.nan
    return out


def cell(key: str, value: float) -> str:
    """A table cell: steps with thousands separators, minutes to 0.1, the gain in percent, else 3 digits."""
    if math.isnan(value):
        return "nan"
    if key == "steps":
        return f"{value:,.0f}"
    if key == "minutes":
        return f"{value:.1f}"
    return f"{value * 100:.0f}%" if key == "gain" else f"{value:.3g}"


def table(rows: dict[int, dict]) -> str:
    """A markdown table: one row per seed, then the median and the worst of each column."""
    head = "| seed | " + " | ".join(h for _, h, _ in COLUMNS) + " |\n|---|" + "---|" * len(COLUMNS) + "\n"
    lines = [
        f"| {seed} | " + " | ".join(cell(k, row.get(k, math.nan)) for k, _, _ in COLUMNS) + " |"
        for seed, row in rows.items()
    ]
    lines += [
        f"| **{name}** | " + " | ".join(cell(k, values[k]) for k, _, _ in COLUMNS) + " |"
        for name, values in summary(rows).items()
    ]
    return head + "\n".join(lines) + "\n"


def parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """The sweep's options, and the train options after `--`."""
    p = Parser.for_command(PROG, __doc__, "\nOptions after -- go to python -m kinet_manip.train.")
    p.add_argument("--data", type=Path, required=True, help="the training dataset")
    p.add_argument("--test", type=Path, required=True, help="an unseen collection to score last.pt on")
    p.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,3 (default 0-4)")
    p.add_argument("--minutes", type=float, default=10.0, help="training time of each seed (default 10)")
    p.add_argument("--parallel", type=int, default=2, help="seeds trained at once, one thread each (default 2)")
    p.add_argument("--name", default="defaults", help="the sweep's folder under --out (default defaults)")
    p.add_argument("--out", type=Path, default=Path("logs/sweeps"), help="where sweeps go (default logs/sweeps)")
    p.add_argument("--extend", action="store_true", help="resume finished seeds for another --minutes before scoring")
    cut = argv.index("--") if "--" in argv else len(argv)
    args = p.parse_args(argv[:cut])
    if not args.minutes > 0 or not math.isfinite(args.minutes):
        p.error(f"argument --minutes: must be a positive number of minutes, got {args.minutes:g}")
    if args.parallel < 1:
        p.error(f"argument --parallel: must be at least 1, got {args.parallel}")
    return args, argv[cut + 1 :]


def main(argv: list[str] | None = None) -> int:
    terminate_as_interrupt()
    argv = sys.argv[1:] if argv is None else list(argv)
    args, extra = parse(argv)
    folder = args.out / args.name
    try:
        from kinet_manip.data.dataset import PushTransitions
        from kinet_manip.data.episodes import episode_files

        seeds = parse_seeds(args.seeds)
        episode_files(args.data, folder=True, require=True, what="--data")
        camera = train_config(args.data, folder / f"seed{seeds[0]}", extra).camera
        test_files = episode_files(args.test, require=True, what="--test")
        test = PushTransitions(test_files, camera=camera, with_states=True)  # every file checked before training
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"--out {args.out} --name {args.name}: {folder} is a file, not a sweep folder")
        folder.mkdir(parents=True, exist_ok=True)
        train_seeds(args.data, folder, seeds, args.minutes, extra, args.parallel, args.extend)
        config = folder / f"seed{seeds[0]}" / "config.json"
        if not config.is_file():
            raise CheckpointError(f"{config.parent} holds no training run (no config.json)")
        trained_camera = json.loads(config.read_text())["train"]["camera"]  # the view the runs learnt
        if trained_camera != camera:
            test = PushTransitions(test_files, camera=trained_camera, with_states=True)
        rows = {s: score(folder / f"seed{s}", test) for s in seeds}
    except KeyboardInterrupt as exc:
        print(
            f"\ninterrupted; the seeds' runs in {folder} are kept. Continue with:\n"
            f"  {python_command('kinet_manip.sweep')} {shlex.join(argv)}",
            file=sys.stderr,
        )
        return interrupt_code(exc)
    except TrainingFailed as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return FAILED
    except KinetError as exc:
        return fail(PROG, exc)
    text = (
        f"{args.name}: {args.minutes:g} min{' more' if args.extend else ''} of one thread per seed, "
        f"train options {' '.join(extra) or '(defaults)'}; "
        f"last.pt on {len(test)} transitions of {args.test}\n\n" + table(rows)
    )
    (folder / "sweep.md").write_text(text)
    keys = (*(c for c, _, _ in COLUMNS), *DRAWING)
    record = {str(s): {k: r.get(k, math.nan) for k in keys} for s, r in rows.items()}
    (folder / "sweep.json").write_text(json.dumps({**record, **summary(rows)}, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
