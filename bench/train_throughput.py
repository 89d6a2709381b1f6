"""Training throughput: the whole KINet step against the keypoint autoencoder alone, in the same run.

    .venv/bin/python bench/train_throughput.py --data logs/blocks3k [--device cpu|cuda] [--batch-size 32]

The floor is the keypoint autoencoder (f_kp on I_t and I_t+1, the transport bottleneck, the decoder):
the part any keypoint model pays. The target is that the whole model (plus the graph, the IN and the
contrastive loss) costs at most 1.5x it. Rounds alternate between the two so that machine noise hits
both; each round is --steps optimizer steps on real batches.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

import kinet_manip  # noqa: F401
from kinet_manip.learn.config import TrainConfig
from kinet_manip.model.config import KINET_MODELS, KINetConfig
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.data.episodes import episode_files
from kinet_manip.learn.trainer import epoch_order, resolve_device
from kinet_manip.model.kinet import KINet


def batches(ds: PushTransitions, batch_size: int, count: int, device) -> list[tuple[torch.Tensor, ...]]:
    """The trainer's batches (runs of TrainConfig.window consecutive pushes), so that L_ctr's negatives
    and L_rollout's fed-back steps cost what they cost in training."""
    out = []
    for idx in epoch_order(ds.lengths, seed=0, epoch=0, batch_size=batch_size, window=TrainConfig.window)[:count]:
        items = [ds[i] for i in idx]
        tensors = [torch.stack([it[k] for it in items]) for k in ("It", "It1", "u")]
        tensors += [torch.tensor([it[k] for it in items]) for k in ("episode", "t")]
        out.append(tuple(t.to(device) for t in tensors))
    return out


def rate(model: KINet, opt, data, whole: bool, device) -> float:
    model.train()
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for It, It1, u, episode, t in data:
        loss = model(It, It1, u, episode, t).losses["total"] if whole else model.autoencoder_step(It, It1)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return len(data) * len(data[0][0]) / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--model", default="kinet", choices=KINET_MODELS)
    args = p.parse_args()
    torch.set_flush_denormal(True)
    torch.set_num_threads(os.cpu_count() or 1)
    device = resolve_device(args.device)
    ds = PushTransitions(episode_files(args.data, require=True, what="--data"), camera="top")
    size = ds.image_size[0]
    model = KINet(KINetConfig(model=args.model, image_size=size)).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    data = batches(ds, args.batch_size, args.steps, device)
    rate(model, opt, data[:2], True, device)  # warm-up
    rate(model, opt, data[:2], False, device)
    whole, floor = [], []
    for _ in range(args.rounds):
        whole.append(rate(model, opt, data, True, device))
        floor.append(rate(model, opt, data, False, device))
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    w, f = statistics.median(whole), statistics.median(floor)
    print(f"{args.model}, {size}x{size}, batch {args.batch_size}, {sum(q.numel() for q in model.parameters()):,} parameters, {name}; "
          f"median of {args.rounds} rounds of {args.steps} steps\n")
    print("| step | samples/s | cost vs autoencoder |\n|---|---|---|")
    print(f"| keypoint autoencoder alone (floor) | {f:.1f} | 1.00x |")
    print(f"| whole {args.model} | {w:.1f} | {f / w:.2f}x (target at most 1.5x) |")


if __name__ == "__main__":
    main()
