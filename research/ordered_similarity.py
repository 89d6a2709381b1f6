"""Can S learn the order planning needs? Fine-tunes a checkpoint's graph modules with an ordered
contrastive loss, then plans with `--score graph`.

    .venv/bin/python research/ordered_similarity.py --loss time --out logs/probe/time.pt [--reencode] [--plan]

InfoNCE pushes every negative down alike, so S never learns that a state two pushes from G_t+1 is
nearer than one twenty pushes away, which is the order GraphMPC needs. Here each prediction is scored
against every frame of its episode and S is trained to rank them:

- time: soft targets exp(-|tau - (t+1)| / lam) over the episode's frames (cross-entropy with S's softmax);
- rank: a pairwise logistic loss for every pair of frames, the one nearer in time to t+1 ranked higher;
- keypoints: soft targets exp(-d / lam) with d the mean distance between the detector's keypoints of
  frame tau and of frame t+1 (same detector, same episode; images only, so still unsupervised).

The detector is frozen (no graph loss reaches it anyway), so every frame's keypoints are detected once.
`--reencode` takes S on the graph re-encoded from the predicted keypoints and the current features,
in training and (by patching `KINet.predict` in this process) in planning. `--plan` then runs the six
scenes of docs/planning.md with GraphMPC and `--score graph`.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.learn.checkpoint import load_checkpoint, save_checkpoint
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.model import losses
from kinet_manip.model.kinet import KINet


def ordered_loss(kind: str, logits: torch.Tensor, ts: torch.Tensor, xy: torch.Tensor, lam: float) -> torch.Tensor:
    """logits (B, T+1): S of each prediction against every frame of its episode; ts (B,) push indices;
    xy (T+1, K, 2) the episode's detected keypoints."""
    gap = (torch.arange(len(xy))[None].float() - (ts[:, None] + 1).float()).abs()
    if kind == "rank":
        nearer = gap[:, :, None] < gap[:, None, :]
        return (F.softplus(logits[:, None, :] - logits[:, :, None]) * nearer).sum() / nearer.sum()
    if kind == "time":
        distance = gap / lam
    else:
        distance = (xy[None] - xy[ts + 1][:, None]).norm(dim=-1).mean(dim=-1) / lam
    return -(torch.softmax(-distance, dim=1) * torch.log_softmax(logits, dim=1)).sum(dim=1).mean()


def finetune(args: argparse.Namespace) -> Path:
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    model, _ = load_trained_model(args.checkpoint, kinet_only=True)
    data = PushTransitions(args.data)
    episodes = []
    with torch.no_grad():
        for e in range(len(data.episodes)):
            frames, u = data.episode_frames(e)
            kp = model.detect(frames)
            episodes.append((kp.xy, kp.pooled(), u))
    model.train()
    optimizer = torch.optim.Adam(model.graph_parameters(), lr=3e-4)
    c = model.config
    t0, step = time.perf_counter(), 0
    while time.perf_counter() - t0 < args.minutes * 60:
        fwd = ctr = kl = 0.0
        for e in rng.choice(len(episodes), 8, replace=False):
            xy, visual, u = episodes[e]
            ts = torch.from_numpy(rng.choice(len(u), 4, replace=False))
            prediction = model.dynamics(model.node_encoder(xy[ts], visual[ts]), u[ts])
            nodes = model.node_encoder(prediction.xy_next, visual[ts]).nodes if args.reencode else prediction.nodes_next
            logits = losses.graph_similarity(nodes, model.node_encoder(xy, visual).nodes, c.temperature)
            fwd = fwd + losses.forward_error(prediction.xy_next, xy[ts + 1]) / 8
            ctr = ctr + ordered_loss(args.loss, logits, ts, xy, args.lam) / 8
            kl = kl + prediction.kl / 8
        loss = c.w_fwd * fwd + args.w_ctr * ctr + c.w_infer * kl
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step += 1
        if step % 500 == 0:
            print(f"step {step}: fwd {fwd.item():.5f} ordered {ctr.item():.4f}", flush=True)
    state = load_checkpoint(Path(args.checkpoint))
    state["model"] = model.state_dict()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(args.out, state)
    print(f"{step} steps; saved {args.out}", flush=True)
    return args.out


def score_reencoded() -> None:
    """S of the planner's predictions taken on the graph re-encoded from the predicted keypoints."""
    predict = KINet.predict

    def reencoded(self: KINet, graph, pushes):
        p = predict(self, graph, pushes)
        visual = graph.visual.expand(p.xy_next.shape[0], *graph.visual.shape[1:])
        return dataclasses.replace(p, nodes_next=self.node_encoder(p.xy_next, visual).nodes)

    KINet.predict = reencoded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="assets/models/kinet-blocks.pt")
    parser.add_argument("--data", default="logs/blocks3to5")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--loss", choices=("time", "rank", "keypoints"), default="time")
    parser.add_argument("--lam", type=float, default=None, help="time: 3 pushes; keypoints: 0.2 (normalised units)")
    parser.add_argument("--w-ctr", type=float, default=1.0)
    parser.add_argument("--reencode", action="store_true")
    parser.add_argument("--minutes", type=float, default=6.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plan", action="store_true")
    args = parser.parse_args()
    args.lam = args.lam if args.lam is not None else (0.2 if args.loss == "keypoints" else 3.0)
    checkpoint = finetune(args)
    if args.plan:
        from kinet_manip import plan

        if args.reencode:
            score_reencoded()
        plan.main(
            [
                "--checkpoint",
                str(checkpoint),
                "--planner",
                "graphmpc",
                "--score",
                "graph",
                "--episodes",
                "6",
                "--steps",
                "40",
                "--threads",
                "1",
                "--out",
                str(args.out.with_suffix("")),
            ]
        )


if __name__ == "__main__":
    main()
