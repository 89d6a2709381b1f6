"""Probe: how much of a knock a model foresees on random pushes, where no planner chose the push.

research/collateral.py reads the pushes GraphMPC executed, and a planner picks the pushes whose predicted
outcome looks best, so the knocks it runs into are those its model under-predicts. This probe reads an
unseen collection of random pushes instead: for every transition, each keypoint on an object that moved at
least 1 cm (poses and segmentations: evaluation only) is counted as on the pushed object (the push's path
meets it first) or on a knocked one, and its predicted displacement (the model's for the executed push) is
set against its seen one (the keypoint detected in the next image), with the error between the two
(nothing-moves' error is the seen displacement). Keypoints on objects that moved under
2 mm give the detector's jitter, the floor of what "seen" holds. A second line per kind says whether a motion
is missed or under-predicted: the share predicted to move under 1 px, and among keypoints seen to move 3 px or
more, the share missed so and their predicted / seen.

    .venv/bin/python research/knock_foresight.py logs/ycb2to4-test assets/models/kinet-ycb.pt logs/runs/other
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from collateral import MOVED, first_met
from plan_runs import object_at
from torch.utils.data import DataLoader

from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.learn.inference import load_trained_model

STILL = 0.002  # m: an object that moved less over a step counts as still (its keypoints' motion is jitter)


def foresight(model: torch.nn.Module, data: PushTransitions, encode: Callable | None = None) -> dict[str, np.ndarray]:
    """(n, 3) rows of (predicted, seen displacement, error) in pixels per keypoint: "pushed", "knocked", "still";
    `encode` (a batch to the graph before the push) replaces model.encode of its images (the graphs of
    research/between_edges.py and research/privileged_graph.py)."""
    encode = encode or (lambda batch: model.encode(batch["It"]))
    rows: dict[str, list[tuple[float, float, float]]] = {"pushed": [], "knocked": [], "still": []}
    loader = DataLoader(data, batch_size=32, collate_fn=collate_transitions)
    with torch.no_grad():
        for batch in loader:
            graph = encode(batch)
            now = model.to_pixels(graph.xy).numpy()
            predicted = model.to_pixels(model.predict(graph, batch["u"]).xy_next).numpy()
            seen = model.to_pixels(model.detect(batch["It1"]).xy).numpy()
            pushes = model.to_pixels(batch["u"]).numpy()
            before, after = batch["state_t"].numpy(), batch["state_t1"].numpy()
            for i, seg in enumerate(batch["seg_t"].numpy()):
                shift = np.linalg.norm(after[i, :, :2] - before[i, :, :2], axis=1)
                met = first_met(seg, pushes[i]) - 1
                for k, o in enumerate(object_at(seg, now[i]) - 1):
                    if not 0 <= o < len(shift) or MOVED > shift[o] > STILL:
                        continue
                    kind = "still" if shift[o] <= STILL else "pushed" if o == met else "knocked"
                    rows[kind].append(
                        (
                            np.linalg.norm(predicted[i, k] - now[i, k]),
                            np.linalg.norm(seen[i, k] - now[i, k]),
                            np.linalg.norm(predicted[i, k] - seen[i, k]),
                        )
                    )
    return {kind: np.asarray(r).reshape(-1, 3) for kind, r in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="an unseen collection (with its poses and segmentations)")
    parser.add_argument("models", nargs="+", type=Path, help="checkpoints or run folders, one camera")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for path in args.models:
        model, config = load_trained_model(path, kinet_only=True)
        data = PushTransitions(args.data, camera=config["camera"], with_states=True)
        print(f"{path} on {args.data}:")
        for kind, a in foresight(model, data).items():
            if len(a):
                print(
                    f"  keypoints on {kind} objects ({len(a)}): predicted {a[:, 0].mean():.2f} px, seen "
                    f"{a[:, 1].mean():.2f} px, predicted / seen {a[:, 0].sum() / a[:, 1].sum():.2f}, "
                    f"error {a[:, 2].mean():.2f} px"
                )
                big = a[a[:, 1] >= 3]  # keypoints that plainly moved: is their motion missed or under-predicted?
                missed = np.mean(big[:, 0] < 1) if len(big) else 0.0
                ratio = big[:, 0].sum() / max(big[:, 1].sum(), 1e-9)
                print(
                    f"    predicted under 1 px: {np.mean(a[:, 0] < 1):.0%}; of the {len(big)} seen to move "
                    f"3 px or more: {missed:.0%}, their predicted / seen {ratio:.2f}"
                )


if __name__ == "__main__":
    main()
