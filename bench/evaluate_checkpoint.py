"""Score a training run's checkpoints on all of its held-out episodes (DESIGN.md section 7 metrics).

    .venv/bin/python bench/evaluate_checkpoint.py --run logs/runs/blocks3k-kinet --data logs/blocks3k

Training validates on at most 256 transitions per epoch; this reads every held-out transition.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import kinet_manip  # noqa: F401
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.evaluate import evaluate
from kinet_manip.learn.inference import load_model

KEYS = ("on_object", "coverage", "position_error_mm", "nothing_moves_mm", "kp_forward_px", "rec")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    args = p.parse_args()
    meta = json.loads((args.run / "config.json").read_text())
    val = [args.data / name for name in meta["val_episodes"]]
    ds = PushTransitions(val, camera=meta["train"]["camera"], with_states=True)
    print(f"{args.run}: {len(val)} held-out episodes, {len(ds)} transitions\n")
    print("| checkpoint | step | " + " | ".join(KEYS) + " | position error vs nothing moves |")
    print("|---|---|" + "---|" * len(KEYS) + "---|")
    for name in ("best.pt", "last.pt"):
        path = args.run / name
        if not path.is_file():
            continue
        row = evaluate(load_model(path), ds)
        step = load_checkpoint(path)["step"]
        gain = 1 - row["position_error_mm"] / row["nothing_moves_mm"]
        print(f"| {name} | {step} | " + " | ".join(f"{row[k]:.3g}" for k in KEYS) + f" | {gain * 100:.0f}% lower |")


if __name__ == "__main__":
    main()
