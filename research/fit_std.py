"""Fit the dynamics' std head (model/interaction.py's f_std) onto a trained KINet, everything else frozen.

    python research/fit_std.py assets/models/kinet-ycb.pt logs/ycb2to4-300 logs/runs/ycb-std.pt --test logs/ycb2to4-test

The head reads the predicted node embedding detached and learns from the residual's likelihood alone
(losses.residual_nll), so fitting it afterwards gives the same head as training it with the model, on
the same mean predictions: a planner with and without it can be compared on identical dynamics. Prints
the mean normalised squared residual r^2 / (2 sigma^2) on the test collection (1 when calibrated) and
the share of residuals within one and two sigma (0.39 and 0.86 for a 2-D Gaussian).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.learn.checkpoint import load_checkpoint, make_state, save_checkpoint
from kinet_manip.learn.inference import checkpoint_path
from kinet_manip.model import losses
from kinet_manip.model.config import ModelConfig
from kinet_manip.model.kinet import KINet


@torch.no_grad()
def _inputs(model: KINet, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    kpt, kpt1 = model.detect(batch["It"]), model.detect(batch["It1"])
    prediction = model.dynamics(model.graph(kpt), batch["u"])
    return prediction.xy_next, prediction.nodes_next, kpt1.xy


def _loader(root: Path, camera: str, batch: int, shuffle: bool) -> DataLoader:
    return DataLoader(PushTransitions(root, camera), batch_size=batch, shuffle=shuffle, collate_fn=collate_transitions)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("checkpoint", type=Path)
    p.add_argument("data", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--test", type=Path)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    state = load_checkpoint(checkpoint_path(args.checkpoint))
    config = dataclasses.replace(ModelConfig.from_json(state["config"]["model"]), w_uncertainty=1.0)
    model = KINet(config)
    missing, unexpected = model.load_state_dict(state["model"], strict=False)
    if unexpected or any(not k.startswith("dynamics.f_std.") for k in missing):
        raise SystemExit(f"unexpected weights: missing {missing}, unexpected {unexpected}")
    model.eval()
    camera = state["config"].get("camera", "top")
    head = model.dynamics.f_std
    optimiser = torch.optim.Adam(head.parameters(), lr=1e-3)
    step = 0
    while step < args.steps:
        for batch in _loader(args.data, camera, args.batch, True):
            xy, nodes, target = _inputs(model, batch)
            loss = losses.residual_nll(xy, head(nodes)[..., 0], target)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            step += 1
            if step % 100 == 0:
                print(f"step {step}: nll {loss.item():.3f}", flush=True)
            if step >= args.steps:
                break
    state["config"]["model"] = config.to_json()
    state["model"] = model.state_dict()
    keep = {k: state[k] for k in ("model", "config", "step", "epoch", "data_fingerprint") if k in state}
    save_checkpoint(args.out, make_state(**keep, exported_from=f"{args.checkpoint} + f_std fitted on {args.data}"))
    if args.test is None:
        return
    ratios, stds = [], []
    with torch.no_grad():
        for batch in _loader(args.test, camera, 64, False):
            xy, nodes, target = _inputs(model, batch)
            log_std = head(nodes)[..., 0]
            ratios.append(((xy - target) ** 2).sum(-1) / (2 * torch.exp(2 * log_std)))
            stds.append(torch.exp(log_std))
    r, s = torch.cat(ratios).flatten(), torch.cat(stds).flatten() * (config.image_size - 1) / 2
    within = [float((r <= k**2 / 2).float().mean()) for k in (1, 2)]
    print(
        f"test: r^2/(2 sigma^2) mean {float(r.mean()):.2f}, within 1 / 2 sigma {within[0]:.2f} / {within[1]:.2f}; "
        f"sigma px median {float(s.median()):.2f}, 90th {float(s.quantile(0.9)):.2f}, max {float(s.max()):.2f}"
    )


if __name__ == "__main__":
    main()
