"""Score a training run's checkpoints on all of its held-out episodes (the metrics of kinet_manip.learn.metrics).

    .venv/bin/python bench/evaluate_checkpoint.py --run logs/runs/blocks3k-kinet --data logs/blocks3k
    .venv/bin/python bench/evaluate_checkpoint.py --run logs/runs/blocks3k-kinet --test logs/blocks-test

Training validates on at most 256 transitions per epoch; this reads every held-out transition. best.pt
is chosen on validation (KINet's by loss, a baseline's by position error); --test scores every episode
of a dataset the run never saw (another collection seed). For KINet, a second table: the keypoint
error after 1, 2, 3 and 5 predicted pushes fed back (learn.rollouts), against nothing-moves.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import kinet_manip  # noqa: F401
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.data.episodes import episode_files
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.evaluate import evaluate_model, position_gain
from kinet_manip.learn.inference import load_any
from kinet_manip.learn.rollouts import rollout_errors
from kinet_manip.model.kinet import KINet

KEYS = (
    "on_object",
    "coverage",
    "position_error_mm",
    "nothing_moves_mm",
    "kp_forward_px",
    "rec",
    "render_mse",
    "copy_mse",
)  # nan for a baseline's keypoint ones


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--data", type=Path, help="the training dataset: score its held-out episodes")
    p.add_argument("--test", type=Path, help="score every episode of this dataset instead")
    args = p.parse_args()
    if (args.data is None) == (args.test is None):
        p.error("give exactly one of --data and --test")
    meta = json.loads((args.run / "config.json").read_text())
    if args.test is not None:
        files, what = episode_files(args.test, require=True, what="--test"), f"every episode of {args.test}"
    else:
        files, what = [args.data / name for name in meta["val_episodes"]], "held-out episodes"
    ds = PushTransitions(files, camera=meta["train"]["camera"], with_states=True)
    print(f"{args.run}: {len(files)} {what}, {len(ds)} transitions\n")
    print("| checkpoint | step | " + " | ".join(KEYS) + " | position error vs nothing moves |")
    print("|---|---|" + "---|" * len(KEYS) + "---|")
    models = {}
    for name in ("best.pt", "last.pt"):
        path = args.run / name
        if not path.is_file():
            continue
        models[name] = load_any(path)[0]
        row = evaluate_model(models[name], ds)
        step = load_checkpoint(path)["step"]
        print(
            f"| {name} | {step} | "
            + " | ".join(f"{row.get(k, float('nan')):.3g}" for k in KEYS)
            + f" | {position_gain(row) * 100:.0f}% lower |"
        )
    kinet = {name: m for name, m in models.items() if isinstance(m, KINet)}
    if kinet:
        print(
            "\n| checkpoint | pushes fed back | keypoint error (px) | nothing moves (px) | starts |\n"
            "|---|---|---|---|---|"
        )
    for name, model in kinet.items():
        for h, r in rollout_errors(model, ds).items():
            print(f"| {name} | {h} | {r['predicted_px']:.2f} | {r['nothing_moves_px']:.2f} | {r['starts']} |")


if __name__ == "__main__":
    main()
