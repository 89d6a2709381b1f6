"""Train KINet (images and pushes only) or a baseline of the paper (--model forw|forwinv|in|visin) from a collect dataset.

    python -m kinet_manip.train --data logs/collect/blocks-... --out logs/runs/first
    python -m kinet_manip.train --data ... --out logs/runs/first --resume --epochs 40   # continue, exactly

The run folder gets last.pt and best.pt (lowest validation L_rec; for a baseline, lowest object position
error), metrics.jsonl (every step's losses, and every epoch's validation), config.json and curves.png.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import warnings
from pathlib import Path

from kinet_manip.cli import Parser, fail, python_command
from kinet_manip.config import MODELS, NEGATIVES, ModelConfig, TrainConfig
from kinet_manip.errors import ConfigError, KinetError

PROG = "python -m kinet_manip.train"
M, T = ModelConfig(), TrainConfig(data=Path("."), out=Path("."))
OPTIONS = {f: "--" + f.replace("_", "-") for f in (*M.to_json(), *T.to_json())} | {"time_limit_min": "--time-limit"}


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = Parser(prog=PROG, description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
               formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="a dataset folder written by python -m kinet_manip.collect")
    p.add_argument("--out", type=Path, required=True, help="the run folder; must be new unless --resume")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt, bit for bit on CPU")
    p.add_argument("--model", default=M.model, choices=MODELS, help=f"variant (default {M.model})")
    p.add_argument("--epochs", type=int, default=T.epochs, help=f"passes over the training episodes (default {T.epochs})")
    p.add_argument("--max-steps", type=int, default=None, help="train exactly this many optimizer steps, however many epochs that takes (default: --epochs decides)")
    p.add_argument("--batch-size", type=int, default=T.batch_size, help=f"transitions per step (default {T.batch_size})")
    p.add_argument("--window", type=int, default=T.window,
                   help=f"consecutive pushes of one episode per run; a batch is batch-size / window runs (default {T.window})")
    p.add_argument("--negatives", default=M.negatives, choices=NEGATIVES,
                   help=f"contrastive negatives: other frames of the same episode, of other episodes, or both (default {M.negatives})")
    p.add_argument("--lr", type=float, default=T.lr, help=f"Adam learning rate (default {T.lr})")
    p.add_argument("--keypoints", type=int, default=M.keypoints, help=f"K (default {M.keypoints}; 9 for YCB)")
    p.add_argument("--device", default=T.device, help=f"cpu, cuda or auto (default {T.device})")
    p.add_argument("--seed", type=int, default=T.seed, help=f"initialisation, split and batch order (default {T.seed})")
    p.add_argument("--camera", default=T.camera, help=f"which camera's frames to learn from (default {T.camera})")
    p.add_argument("--val-fraction", type=float, default=T.val_fraction, help=f"share of episodes held out (default {T.val_fraction})")
    p.add_argument("--checkpoint-every", type=int, default=T.checkpoint_every, help=f"steps between checkpoints (default {T.checkpoint_every})")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: all cores)")
    p.add_argument("--time-limit", type=float, default=None, metavar="MIN",
                   help="stop after this many minutes of training, then validate, save and plot")
    p.add_argument("--clip-image", type=float, default=T.clip_image, help=f"gradient-norm limit of f_kp + f_rec (default {T.clip_image})")
    p.add_argument("--clip-graph", type=float, default=T.clip_graph, help=f"gradient-norm limit of the graph part (default {T.clip_graph})")
    p.add_argument("--feature-channels", type=int, default=M.feature_channels,
                   help=f"channels of the keypoint feature map (default {M.feature_channels})")
    p.add_argument("--map-size", type=int, default=M.map_size,
                   help="side of the keypoint feature map in cells: the image side over 2, 4 or 8 (default: over 4)")
    for name in ("w_rec", "w_spread", "w_fwd", "w_rollout", "w_infer", "w_ctr", "sigma", "w_feature", "w_inverse"):
        p.add_argument("--" + name.replace("_", "-"), type=float, default=getattr(M, name),
                       help=f"default {getattr(M, name)} (see ModelConfig for the reason)")
    p.add_argument("--crop-px", type=int, default=M.crop_px, help=f"visin: crop side around each object (default {M.crop_px})")
    return p.parse_args(argv)


def build(args: argparse.Namespace) -> TrainConfig:
    model = ModelConfig(model=args.model, keypoints=args.keypoints, feature_channels=args.feature_channels,
                        map_size=args.map_size, sigma=args.sigma, w_rec=args.w_rec, w_spread=args.w_spread,
                        w_fwd=args.w_fwd, w_rollout=args.w_rollout, negatives=args.negatives, w_infer=args.w_infer, w_ctr=args.w_ctr,
                        w_feature=args.w_feature, w_inverse=args.w_inverse, crop_px=args.crop_px)
    return TrainConfig(data=args.data, out=args.out, model=model, epochs=args.epochs, max_steps=args.max_steps,
                       batch_size=args.batch_size, window=args.window, lr=args.lr, device=args.device, seed=args.seed, camera=args.camera,
                       val_fraction=args.val_fraction, checkpoint_every=args.checkpoint_every,
                       time_limit_min=args.time_limit, clip_image=args.clip_image, clip_graph=args.clip_graph)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    import numpy as np
    import torch

    for dtype in (np.float32, np.float64):  # cache finfo before denormals flush, or numpy warns that they are zero
        np.finfo(dtype)
    torch.set_flush_denormal(True)  # before set_num_threads: denormal tails cost 3x
    processes = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))  # torchrun: share the cores among this machine's processes
    torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // processes))
    from kinet_manip.learn.curves import plot_curves
    from kinet_manip.learn.trainer import CURVES, METRICS, Trainer

    warnings.formatwarning = lambda message, category, *_: f"{PROG}: warning: {message}\n"  # one line, no source
    try:
        trainer = Trainer(build(args), resume=args.resume)
    except KinetError as exc:
        return fail(PROG, exc, OPTIONS)
    cfg = trainer.config
    if not trainer.dist.main:  # torchrun: process 0 reports for all
        sys.stdout = open(os.devnull, "w")
    keypoints = "" if cfg.model.baseline else f"K = {cfg.model.keypoints}, "
    parallel = (f", {trainer.dist.world} processes x {cfg.batch_size // trainer.dist.world} samples"
                if trainer.dist.active else "")
    print(f"training {cfg.model.model} ({keypoints}{sum(p.numel() for p in trainer.model.parameters()):,} parameters) "
          f"on {len(trainer.train_set)} transitions, validating on {len(trainer.val_set) if trainer.val_set else 0}, "
          f"{trainer.device}, effective batch {cfg.batch_size}{parallel}, from step {trainer.state.step} to {trainer.total_steps}",
          flush=True)
    try:
        result = trainer.run()
    except KeyboardInterrupt:
        trainer.save()
        given = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--resume"]
        print(f"\ninterrupted at step {trainer.state.step}; saved {cfg.out / 'last.pt'}. Continue with:\n"
              f"  {PROG} {' '.join(shlex.quote(a) for a in given)} --resume", file=sys.stderr)
        return 130
    except KinetError as exc:
        return fail(PROG, exc, OPTIONS)
    finally:
        trainer.dist.close()
    if not trainer.dist.main:
        return 0
    curves = plot_curves(cfg.out / METRICS, cfg.out / CURVES)
    try:
        from kinet_manip.viz.rerun_metrics import write_metrics_recording

        print(f"metrics in rerun: {python_command('rerun')} {write_metrics_recording(cfg.out / METRICS, cfg.out / 'metrics.rrd')}")
    except KinetError:  # rerun-sdk is an optional extra
        pass
    keys = ("coverage", "on_object", "position_error_mm", "nothing_moves_mm", "kp_forward_px")
    print("final validation: " + ", ".join(f"{k} {result[k]:.4g}" for k in keys if isinstance(result.get(k), float)))
    print(f"run folder: {cfg.out} (curves: {curves})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
