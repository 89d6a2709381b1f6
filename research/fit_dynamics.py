r"""Probe: is KINet's graph under-trained? Train its graph part longer on keypoints detected once.

    python research/fit_dynamics.py assets/models/kinet-ycb.pt logs/ycb2to4-300 logs/runs/ycb-graph.pt \
        --steps 20000 --test logs/ycb2to4-test

The image losses and the graph losses train disjoint parameters (model/config.py), so the graph part
(node encoder and interaction network) can go on learning from a frozen detector's keypoints: each
training frame is detected once and cached, after which a step costs the graph alone, a small fraction
of a joint step. The losses here are L_fwd and the edge KL with the model's weights (not L_ctr, which
shapes the node embeddings only the graph score reads, nor L_rollout); the detector and decoder are
untouched, so the saved checkpoint plans with the same keypoints and features. With --test, every
--every steps prints research/knock_foresight.py's rows on that unseen collection (poses and segmentations
read for the printout only; nothing chooses by them); --episodes keeps the first N training episodes and
--more adds other collections of the same scenes, to see how the unseen errors scale with data. --between
and --privileged give the graph more inputs (research/between_edges.py, research/privileged_graph.py);
those runs print their rows and save nothing.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from between_edges import BetweenEdges, between_features
from knock_foresight import foresight
from privileged_graph import PrivilegedGraph, batch_inputs
from torch.utils.data import DataLoader

from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.learn.checkpoint import load_checkpoint, make_state, save_checkpoint
from kinet_manip.learn.inference import checkpoint_path, load_trained_model
from kinet_manip.learn.trainer import split_episodes
from kinet_manip.model import losses


@torch.no_grad()
def detections(
    model: torch.nn.Module, data: PushTransitions, between: bool, privileged: bool
) -> dict[str, torch.Tensor]:
    """Every transition's keypoints and pooled features before the push, the push, and the next keypoints;
    with `between`, the features between each pair of keypoints too (research/between_edges.py), with
    `privileged` the true poses' extras (research/privileged_graph.py)."""
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in ("xy", "visual", "u", "target", "between", "node", "edge")}
    for batch in DataLoader(data, batch_size=64, collate_fn=collate_transitions):
        kpt, kpt1 = model.detect(batch["It"]), model.detect(batch["It1"])
        parts["xy"].append(kpt.xy)
        parts["visual"].append(kpt.pooled())
        parts["u"].append(batch["u"])
        parts["target"].append(kpt1.xy)
        if between:
            parts["between"].append(between_features(kpt, model.config.image_size))
        if privileged:
            node, edge = batch_inputs(model, kpt, batch)
            parts["node"].append(node)
            parts["edge"].append(edge)
    return {k: torch.cat(v) for k, v in parts.items() if v}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("data", type=Path, help="the model's training collection (its validation episodes are left out)")
    p.add_argument("out", type=Path, nargs="?", help="where the checkpoint goes (not with --between or --privileged)")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--test", type=Path, nargs="*", default=[], help="collections to print the foresight rows on")
    p.add_argument("--every", type=int, default=4000)
    p.add_argument("--episodes", type=int, help="train on the first N training episodes only")
    p.add_argument("--more", type=Path, nargs="*", default=[], help="other collections, every episode trained on")
    p.add_argument("--between", type=int, default=0, help="this many edge attributes read between keypoints")
    p.add_argument("--privileged", action="store_true", help="nodes and edges also told the true object poses")
    args = p.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    file = checkpoint_path(args.checkpoint)
    model, config = load_trained_model(file, kinet_only=True)
    train_files, _ = split_episodes(sorted(args.data.glob("episode_*.mcap")), config["val_fraction"], config["seed"])
    files = [*train_files[: args.episodes], *args.more]
    data = PushTransitions(files, config["camera"], with_states=args.privileged)
    cache = detections(model, data, args.between > 0, args.privileged)
    tests = {path: PushTransitions(path, config["camera"], with_states=True) for path in args.test}
    # after the detections, whose loader draws from torch's generator: the new layers' initial weights follow
    edges = BetweenEdges(model, args.between) if args.between else None
    told = PrivilegedGraph(model) if args.privileged else None
    print(f"{len(cache['xy'])} transitions detected", flush=True)
    c = model.config
    params = [
        *model.node_encoder.parameters(),
        *model.dynamics.parameters(),
        *(edges.project.parameters() if edges else []),
    ]
    optimiser = torch.optim.Adam(params, lr=args.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, args.steps)
    model.train()
    n = len(cache["xy"])
    for step in range(1, args.steps + 1):
        i = torch.randint(n, (args.batch,))
        if told:
            graph = told.graph(cache["xy"][i], cache["visual"][i], cache["node"][i], cache["edge"][i])
        else:
            graph = model.node_encoder(cache["xy"][i], cache["visual"][i])
            graph = edges.graph(graph, cache["between"][i]) if edges else graph
        prediction = model.dynamics(graph, cache["u"][i])
        fwd = losses.forward_error(prediction.xy_next, cache["target"][i])
        loss = c.w_fwd * fwd + c.w_infer * prediction.kl
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        if step % 1000 == 0:
            px = (fwd / c.keypoints).sqrt() * (c.image_size - 1) / 2
            print(f"step {step}: fwd {fwd.item():.5f} (rms {px.item():.2f} px per keypoint)", flush=True)
        if step % args.every == 0 or step == args.steps:
            model.eval()
            for path, test in tests.items():
                rows = foresight(model, test, (told or edges).encode if told or edges else None)
                print(
                    f"  {path}, step {step}: error px (predicted / seen) "
                    + ", ".join(
                        f"{k} {a[:, 2].mean():.2f} ({a[:, 0].sum() / a[:, 1].sum():.2f})" for k, a in rows.items()
                    ),
                    flush=True,
                )
            model.train()
    model.eval()
    if edges or told or args.out is None:
        return  # the package's models do not read the probes' inputs
    state = load_checkpoint(file)
    state["model"] = model.state_dict()
    keep = {k: state[k] for k in ("model", "config", "step", "epoch", "data_fingerprint") if k in state}
    save_checkpoint(
        args.out, make_state(**keep, exported_from=f"{file} + graph trained {args.steps} steps on {args.data}")
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
