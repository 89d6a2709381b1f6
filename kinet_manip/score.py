"""Score a training run's checkpoints on all of its held-out episodes, or on every episode of a collection
it never saw (the metrics of kinet_manip.learn.metrics).

    python -m kinet_manip.score --run logs/runs/blocks3k-kinet --data logs/blocks3k
    python -m kinet_manip.score --run logs/runs/blocks3k-kinet --test logs/blocks-test
    python -m kinet_manip.score --run logs/sweeps/defaults/seed0/last.pt --test logs/blocks-test --keypoints

Training validates on at most 256 transitions per epoch; this reads every held-out transition (--data:
the run's training dataset, whose episodes config.json lists as held out). best.pt is chosen on
validation (KINet's by loss, a baseline's by position error); --test scores every episode of a dataset
the run never saw (another collection seed). A run folder scores its best.pt and last.pt, a .pt file in
it only that one; an exported model (assets/models/*.pt) scores on --test, in the camera it was trained
on. For KINet, a second table: the keypoint error after 1, 2, 3 and 5 predicted pushes fed back
(learn.rollouts), against nothing-moves.

--keypoints adds, for each KINet checkpoint, where each keypoint sits: on which share of frames it is on
an object, how far it is from the nearest one, and how peaked its heatmap is (the 3 px tolerance of
learn.metrics). The on-object share is the mean of that first column over keypoints; the split tells a
keypoint that never found an object from one that sits just off its object. Then how the keypoints
share the objects: how many each object holds (sorted, so gathering on one object shows), and how many
moved objects hold none (what coverage counts).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from kinet_manip.cli import Parser, fail
from kinet_manip.errors import CheckpointError, DatasetError, KinetError

if TYPE_CHECKING:
    import numpy as np

    from kinet_manip.data.dataset import PushTransitions
    from kinet_manip.model.kinet import KINet

PROG = "python -m kinet_manip.score"
CHECKPOINTS = ("best.pt", "last.pt")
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


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = Parser.for_command(PROG, __doc__)
    p.add_argument(
        "--run", type=Path, required=True, help="a training run folder (its best.pt and last.pt) or a .pt file in one"
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", type=Path, help="the run's training dataset: score its held-out episodes")
    source.add_argument("--test", type=Path, help="score every episode of this dataset instead")
    p.add_argument("--keypoints", action="store_true", help="also where each keypoint of a KINet checkpoint sits")
    return p.parse_args(argv)


def run_checkpoints(run: Path) -> tuple[Path, list[Path]]:
    """The run folder of `run` and the checkpoints to score: a folder's best.pt and last.pt (those it has),
    or the .pt file itself; CheckpointError naming --run when there is none or no config.json beside it."""
    if run.is_file():
        folder, files = run.parent, [run]
    elif run.is_dir():
        folder, files = run, [run / name for name in CHECKPOINTS if (run / name).is_file()]
        if not files:
            from kinet_manip.learn.inference import checkpoint_path

            try:
                checkpoint_path(run)  # names a dataset folder as such
            except CheckpointError as exc:
                raise CheckpointError(f"--run: {exc}") from None
    else:
        raise CheckpointError(f"--run {run}: no such run folder or checkpoint")
    if not (folder / "config.json").is_file() and not run.is_file():
        raise CheckpointError(f"--run {run}: no config.json in {folder}; not a training run folder")
    return folder, files


def run_config(folder: Path) -> tuple[str, list[str]]:
    """The camera a run trained on and the names of the episodes it held out, from its config.json;
    CheckpointError naming the file if it cannot be read."""
    path = folder / "config.json"
    try:
        meta = json.loads(path.read_text())
        return str(meta["train"]["camera"]), list(meta["val_episodes"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: not a training run's config ({type(exc).__name__}: {exc})") from None


def episodes_to_score(
    folder: Path, held_out: list[str], data: Path | None, test: Path | None
) -> tuple[list[Path], str]:
    """The episode files to score and how to name them: every episode of `test`, or the episodes the run
    held out (`held_out`, names) found in `data`; DatasetError naming the option when they are not there."""
    from kinet_manip.data.episodes import episode_files

    if test is not None:
        return episode_files(test, require=True, what="--test"), f"every episode of {test}"
    episode_files(data, folder=True, what="--data")
    if not held_out:
        raise DatasetError(f"--data: {folder} held out no episodes (--val-fraction 0); score it with --test")
    files = [data / name for name in held_out]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise DatasetError(
            f"--data {data} lacks {len(missing)} of the {len(files)} episodes {folder} held out "
            f"({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}); pass the run's training dataset"
        )
    return files, "held-out episodes"


def placement(model: KINet, dataset: PushTransitions, batch_size: int = 64) -> dict[str, np.ndarray]:
    """Per frame I_t of `dataset` (with_states) and keypoint: the distance (px) to the nearest object mask
    ("distance_px", (F, K)) and the heatmap's largest cell ("peak", (F, K)); per frame, the number of
    keypoints within TOL_PX of each object, most first ("per_object", (F, N)); and the moved objects
    carrying no keypoint, of all moved ones ("moved_bare", (2,))."""
    import numpy as np
    import torch

    from kinet_manip.data.coords import normalised_to_pixels
    from kinet_manip.learn.metrics import TOL_PX, moved_since_reference, object_distances

    model.eval()
    size = model.config.image_size
    dist, peak, per_object, bare = [], [], [], [0, 0]
    with torch.no_grad():
        for start in range(0, len(dataset), batch_size):
            items = [dataset[i] for i in range(start, min(len(dataset), start + batch_size))]
            kp = model.detect(torch.stack([it["It"] for it in items]))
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


def print_placement(name: str, found: dict[str, np.ndarray]) -> None:
    """The per-keypoint table of `placement`, best on objects first, and how the keypoints share the objects."""
    import numpy as np

    from kinet_manip.learn.metrics import TOL_PX

    d, peak = found["distance_px"], found["peak"]
    print(f"\n{name}: keypoints on object {np.mean(d <= TOL_PX):.3f} of {len(d)} frames\n")
    print("| keypoint | on object | median distance (px) | 90th percentile (px) | heatmap peak (mean) |")
    print("|---|---|---|---|---|")
    for k in np.argsort(-np.mean(d <= TOL_PX, axis=0), kind="stable"):
        print(
            f"| {k} | {np.mean(d[:, k] <= TOL_PX):.2f} | {np.median(d[:, k]):.1f} | "
            f"{np.percentile(d[:, k], 90):.1f} | {peak[:, k].mean():.3f} |"
        )
    counts = found["per_object"].mean(axis=0)
    bare, moved = found["moved_bare"]
    print(
        f"\nkeypoints within {TOL_PX:g} px of each object, most-held first (mean over frames): "
        + ", ".join(f"{c:.2f}" for c in counts)
        + f"\nobjects moved since the first frame that carry no keypoint: {bare} of {moved} "
        f"({bare / max(1, moved):.0%})"
    )


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import numpy as np

    from kinet_manip.data.dataset import PushTransitions
    from kinet_manip.learn.checkpoint import load_checkpoint
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.learn.rollouts import rollout_errors
    from kinet_manip.learn.validation import position_gain, validate_model
    from kinet_manip.model.kinet import KINet

    try:
        folder, checkpoints = run_checkpoints(args.run)
        if (folder / "config.json").is_file():
            camera, held_out = run_config(folder)
        elif args.test is None:  # an exported model (assets/models): its run's held-out episodes are not known
            raise CheckpointError(f"--run {args.run}: a model file outside its run folder scores on --test only")
        else:
            camera, held_out = str(load_checkpoint(args.run)["config"].get("camera", "top")), []
        files, what = episodes_to_score(folder, held_out, args.data, args.test)
        ds = PushTransitions(files, camera=camera, with_states=True)
        models = {path.name: load_trained_model(path)[0] for path in checkpoints}
        steps = {path.name: load_checkpoint(path)["step"] for path in checkpoints}
        baseline = next((m.config.model for m in models.values() if not isinstance(m, KINet)), None)
        if args.keypoints and baseline is not None:
            raise CheckpointError(f"--keypoints: {args.run} holds a {baseline!r} baseline, which has no keypoints")
    except KinetError as exc:
        return fail(PROG, exc)
    print(f"{folder}: {len(files)} {what}, {len(ds)} transitions\n")
    print("| checkpoint | step | " + " | ".join(KEYS) + " | position error vs nothing moves |")
    print("|---|---|" + "---|" * len(KEYS) + "---|")
    for name, model in models.items():
        row = validate_model(model, ds)
        print(
            f"| {name} | {steps[name]} | "
            + " | ".join(f"{row.get(k, np.nan):.3g}" for k in KEYS)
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
    if args.keypoints:
        for name, model in kinet.items():
            print_placement(name, placement(model, ds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
