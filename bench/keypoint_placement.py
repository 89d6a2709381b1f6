"""Where each keypoint of a trained KINet sits: on which share of frames it is on an object, how far it
is from the nearest one, and how peaked its heatmap is (the 3 px tolerance of kinet_manip.learn.metrics).

    .venv/bin/python bench/keypoint_placement.py --checkpoint logs/sweeps/defaults/seed0/last.pt --test logs/blocks-test

The on-object share is the mean of the first column over keypoints; this splits it by keypoint, to
tell a keypoint that never found an object from one that sits just off its object. Then how the
keypoints share the objects: how many each object holds (sorted, so gathering on one object shows),
and how many moved objects hold none (what coverage counts).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

import kinet_manip  # noqa: F401
from kinet_manip.data.coords import normalised_to_pixels
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.data.episodes import episode_files
from kinet_manip.learn.inference import load_trained
from kinet_manip.learn.metrics import TOL_PX, moved_since_reference, object_distances


@torch.no_grad()
def placement(model, dataset: PushTransitions, batch_size: int = 64) -> dict[str, np.ndarray]:
    """Per frame and keypoint: distance (px) to the nearest object mask, and the heatmap's largest cell."""
    model.eval()
    size = model.config.image_size
    dist, peak, per_object, bare = [], [], [], [0, 0]
    for start in range(0, len(dataset), batch_size):
        items = [dataset[i] for i in range(start, min(len(dataset), start + batch_size))]
        kp = model.detector(torch.stack([it["It"] for it in items]))
        uv = normalised_to_pixels(kp.xy.numpy(), size, size)
        peak.append(kp.heatmaps.flatten(2).amax(-1).numpy())
        for j, it in enumerate(items):
            d = object_distances(uv[j], it["seg_t"].numpy(), len(it["state_t"]))  # (K, N)
            dist.append(d.min(axis=1))
            near = (d <= TOL_PX).sum(axis=0)
            per_object.append(np.sort(near)[::-1])
            moved = moved_since_reference(it["state_0"].numpy(), it["state_t"].numpy())
            bare[0] += int((moved & (near == 0)).sum())
            bare[1] += int(moved.sum())
    return {
        "distance_px": np.stack(dist),
        "peak": np.concatenate(peak),
        "per_object": np.stack(per_object),
        "moved_bare": np.array(bare),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--test", type=Path, required=True, help="a dataset folder to score every episode of")
    args = p.parse_args()
    model, _ = load_trained(args.checkpoint)
    meta = json.loads((args.checkpoint.parent / "config.json").read_text())
    data = PushTransitions(
        episode_files(args.test, require=True, what="--test"), camera=meta["train"]["camera"], with_states=True
    )
    found = placement(model, data)
    d, peak = found["distance_px"], found["peak"]
    print(f"{args.checkpoint} on {len(data)} frames of {args.test}: on object {np.mean(d <= TOL_PX):.3f}\n")
    print("| keypoint | on object | median distance (px) | 90th percentile (px) | heatmap peak (mean) |")
    print("|---|---|---|---|---|")
    for k in np.argsort(-np.mean(d <= TOL_PX, axis=0)):
        print(
            f"| {k} | {np.mean(d[:, k] <= TOL_PX):.2f} | {np.median(d[:, k]):.1f} | "
            f"{np.percentile(d[:, k], 90):.1f} | {peak[:, k].mean():.3f} |"
        )
    counts = found["per_object"].mean(axis=0)
    bare, moved = found["moved_bare"]
    print(
        f"\nkeypoints within {TOL_PX:g} px of each object, most-held first (mean over frames): "
        + ", ".join(f"{c:.2f}" for c in counts)
        + "\nobjects moved since the first frame that carry no keypoint: "
        f"{bare} of {moved} ({bare / max(1, moved):.0%})"
    )


if __name__ == "__main__":
    main()
