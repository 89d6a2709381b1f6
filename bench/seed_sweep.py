"""A seed sweep of KINet with the defaults: train each seed for a fixed time, score last.pt on unseen episodes.

    .venv/bin/python bench/seed_sweep.py --data logs/blocks3k --test logs/blocks-test --seeds 0-4 --minutes 10
    .venv/bin/python bench/seed_sweep.py --data ... --test ... --seeds 0-1 --minutes 10 --name map32 -- --map-size 32

Each seed trains as `python -m kinet_manip.train --seed N --threads 1 --time-limit M` (plus any train
options after `--`), `--parallel` at a time (two: one per core). A seed whose run folder already holds a
finished run is scored again, not retrained; with --extend it resumes for another M minutes first
(--extend --minutes 10 on a 10-minute sweep: last.pt after 20 minutes). last.pt is scored on every transition
of --test (a collection the runs never saw, in the camera they were trained on) with the metrics of
kinet_manip.learn.metrics; the table has one row per seed, then the median and the worst of each column. It
is also written to <out>/sweep.md and sweep.json.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import kinet_manip  # noqa: F401
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.data.episodes import episode_files
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.evaluate import evaluate_model, position_gain
from kinet_manip.learn.inference import load_any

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


def parse_seeds(text: str) -> list[int]:
    """ "0-4" or "0,2,5" to a list of seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds.extend(range(int(lo), int(hi or lo) + 1))
    return seeds


def train(data: Path, run: Path, seed: int, minutes: float, extra: list[str], extend: bool = False) -> None:
    if (run / "last.pt").is_file() and (run / "curves.png").is_file() and not extend:
        return  # finished earlier: score it again
    command = [
        sys.executable,
        "-m",
        "kinet_manip.train",
        "--data",
        str(data),
        "--out",
        str(run),
        "--seed",
        str(seed),
        "--threads",
        "1",
        "--time-limit",
        str(minutes),
        "--epochs",
        "100000",
        *extra,
    ]
    if run.exists():
        command.append("--resume")
    with open(run.parent / f"seed{seed}.log", "a") as log:
        subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, check=True)


def score(run: Path, test: PushTransitions) -> dict:
    path = run / "last.pt"
    row = evaluate_model(load_any(path)[0], test)
    row["steps"] = load_checkpoint(path)["step"]
    row["minutes"] = training_minutes(run)
    row["gain"] = position_gain(row)
    return row


def training_minutes(run: Path) -> float:
    """Minutes spent in optimizer steps behind last.pt, summed from metrics.jsonl's train rows (every
    sitting of a resumed run; validation and start-up not counted)."""
    step = load_checkpoint(run / "last.pt")["step"]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return (
        sum(r["effective_batch"] / r["samples_per_s"] for r in rows if r.get("split") == "train" and r["step"] <= step)
        / 60
    )


def table(rows: dict[int, dict]) -> str:
    def cell(key: str, value: float) -> str:
        if key == "steps":
            return f"{value:,.0f}"
        if key == "minutes":
            return f"{value:.1f}"
        return f"{value * 100:.0f}%" if key == "gain" else f"{value:.3g}"

    head = "| seed | " + " | ".join(h for _, h, _ in COLUMNS) + " |\n|---|" + "---|" * len(COLUMNS) + "\n"
    lines = [f"| {seed} | " + " | ".join(cell(k, row[k]) for k, _, _ in COLUMNS) + " |" for seed, row in rows.items()]
    summary = []
    for name in ("median", "worst"):
        values = []
        for key, _, better in COLUMNS:
            column = [row[key] for row in rows.values() if not math.isnan(row[key])]
            if not column:
                values.append("nan")
                continue
            value = (
                statistics.median(column) if name == "median" else (min(column) if better == "high" else max(column))
            )
            values.append(cell(key, value))
        summary.append(f"| **{name}** | " + " | ".join(values) + " |")
    return head + "\n".join(lines + summary) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog="options after -- go to kinet_manip.train")
    p.add_argument("--data", type=Path, required=True, help="the training dataset")
    p.add_argument("--test", type=Path, required=True, help="an unseen collection to score last.pt on")
    p.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,3 (default 0-4)")
    p.add_argument("--minutes", type=float, default=10.0, help="training time of each seed (default 10)")
    p.add_argument("--parallel", type=int, default=2, help="seeds trained at once, one thread each (default 2)")
    p.add_argument("--name", default="defaults", help="the sweep's folder under --out (default defaults)")
    p.add_argument("--out", type=Path, default=Path("logs/sweeps"), help="where sweeps go (default logs/sweeps)")
    p.add_argument("--extend", action="store_true", help="resume finished seeds for another --minutes before scoring")
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    seeds = parse_seeds(args.seeds)
    folder = args.out / args.name
    folder.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(args.parallel) as pool:
        list(pool.map(lambda s: train(args.data, folder / f"seed{s}", s, args.minutes, extra, args.extend), seeds))
    camera = json.loads((folder / f"seed{seeds[0]}" / "config.json").read_text())["train"][
        "camera"
    ]  # the view the runs learnt
    test = PushTransitions(episode_files(args.test, require=True, what="--test"), camera=camera, with_states=True)
    rows = {s: score(folder / f"seed{s}", test) for s in seeds}
    text = (
        f"{args.name}: {args.minutes:g} min{' more' if args.extend else ''} of one thread per seed, "
        f"train options {' '.join(extra) or '(defaults)'}; "
        f"last.pt on {len(test)} transitions of {args.test}\n\n" + table(rows)
    )
    (folder / "sweep.md").write_text(text)
    extra_keys = (
        "rec",
        "render_mse",
        "copy_mse",
    )  # how well it draws: the bottleneck, from keypoints alone, copying I_t
    (folder / "sweep.json").write_text(
        json.dumps(
            {str(s): {k: r[k] for k in (*(c for c, _, _ in COLUMNS), *extra_keys)} for s, r in rows.items()}, indent=1
        )
    )
    print(text)


if __name__ == "__main__":
    main()
