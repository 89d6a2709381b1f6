"""Export a trained KINet as a small model file: weights and settings, without the optimizer.

    python -m kinet_manip.export logs/runs/shipped assets/models/kinet-blocks.pt

The file loads like any checkpoint (`learn.inference.load_trained_model(path)`, `plan --checkpoint
path`). It records the training step, the training settings and a fingerprint of the training data, so
it can be traced to the run it came from; resuming training needs the run's own last.pt.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinet_manip.cli import Parser, fail
from kinet_manip.errors import CheckpointError, KinetError

PROG = "python -m kinet_manip.export"
MODELS = Path(__file__).resolve().parents[1] / "assets" / "models"
SHIPPED = MODELS / "kinet-blocks.pt"
"""The blocks model: 3 to 5 blocks on the plain table, top camera (assets/models/README.md)."""
# One shipped model per kind of scene, (arena, background, camera) -> file in MODELS, each trained by the
# command in assets/models/README.md. A kind whose file is absent is planned with SHIPPED where it shares its camera.
SHIPPED_MODELS = {
    ("blocks", "fixed", "top"): "kinet-blocks.pt",
    ("blocks", "random", "top"): "kinet-blocks-random.pt",
    ("ycb", "fixed", "top"): "kinet-ycb.pt",
    ("blocks", "fixed", "angled"): "kinet-blocks-angled.pt",
}


def shipped_for(arena: str, background: str, camera: str) -> tuple[Path, bool]:
    """The shipped model that fits a scene and whether it was trained on that kind of scene (False: the
    blocks model, zero-shot). CheckpointError when none is shipped for the camera."""
    name = SHIPPED_MODELS.get((arena, background, camera))
    if name is not None and (MODELS / name).is_file():
        return MODELS / name, True
    if camera == "top" and SHIPPED.is_file():
        return SHIPPED, False
    raise CheckpointError(
        f"no shipped model for {arena} on a {background} table seen by the {camera} camera; "
        f"train one (assets/models/README.md) and pass --checkpoint"
    )


def export_model(checkpoint: Path, out: Path) -> Path:
    """Write the model of `checkpoint` (a run folder's best.pt, else last.pt, or a .pt file) to `out`."""
    from kinet_manip.learn.checkpoint import load_checkpoint, make_state, save_checkpoint
    from kinet_manip.learn.inference import checkpoint_path, load_trained_model

    source = checkpoint_path(checkpoint)
    load_trained_model(source, kinet_only=True)  # refuses a baseline or an unreadable file, naming it
    state = load_checkpoint(source)
    if Path(out).suffix != ".pt":
        raise CheckpointError(f"the model file must end in .pt, got {str(out)!r}")
    keep = {k: state[k] for k in ("model", "config", "step", "epoch", "data_fingerprint") if k in state}
    return save_checkpoint(Path(out), make_state(**keep, exported_from=str(source)))


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = Parser.for_command(PROG, __doc__)
    p.add_argument("checkpoint", type=Path, help="a train run folder (best.pt, else last.pt) or a .pt file")
    p.add_argument("out", type=Path, help="the model file to write (.pt)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        path = export_model(args.checkpoint, args.out)
    except KinetError as exc:
        return fail(PROG, exc)
    print(f"{path}: {path.stat().st_size / 1e6:.2f} MB, from {args.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
