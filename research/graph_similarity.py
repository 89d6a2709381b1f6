"""Does S(G1, G2) see where things are? The paper's graph similarity against keypoint distance.

    .venv/bin/python research/graph_similarity.py --checkpoint logs/sweeps/runs-defaults/seed0 --test logs/blocks-test

For every pair of frames of one test episode, tau pushes apart, it encodes both graphs, pairs their
keypoints as the planner does (planning.scoring.match) and reports, per gap tau, the mean S and its
Spearman correlation with the mean distance of the paired keypoints. A similarity that plans must
fall as the keypoints move apart at every gap a plan spans (a start is tens of pushes from its goal);
InfoNCE with negatives from the same run of four pushes only asks it to at gaps up to four.

A second table asks what planning asks: from frame t, with frame t + 16 as the goal, 256 candidate
pushes (the planner's sampler) ranked by S(G^_t+1, G_goal) and by the keypoint score; their Spearman
correlation says whether S orders pushes as the predicted keypoint positions do. It is given for S
of the IN's predicted nodes (what `--score graph` plans with) and, as a probe, for S of the graph
re-encoded from the predicted keypoints and the current features.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

import kinet_manip  # noqa: F401
from kinet_manip.data.dataset import PushTransitions
from kinet_manip.data.episodes import episode_files
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.model.graph import Graph
from kinet_manip.model.losses import graph_similarity
from kinet_manip.planning.candidates import PushSampler
from kinet_manip.planning.scoring import GraphScorer, match

GAPS = (1, 2, 4, 8, 16, 29)


def one(graph: Graph, i: int) -> Graph:
    return Graph(graph.xy[i : i + 1], graph.visual[i : i + 1], graph.nodes[i : i + 1], graph.edges[i : i + 1])


@torch.no_grad()
def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--test", type=Path, required=True)
    args = p.parse_args()
    torch.set_num_threads(1)
    model = load_trained_model(args.checkpoint, kinet_only=True)[0]
    ds = PushTransitions(episode_files(args.test, require=True, what="--test"))
    rows = {gap: ([], []) for gap in GAPS}
    for e in range(len(ds.episodes)):
        frames, _ = ds.episode_frames(e)
        graph = model.encode(frames)
        n = len(frames)
        for gap in GAPS:
            for a in range(0, n - gap):
                g1, g2 = one(graph, a), one(graph, a + gap)
                cols = torch.from_numpy(match(g1, g2))
                s = float(graph_similarity(g1.nodes, g2.nodes[:, cols], model.config.temperature)[0, 0])
                d = float((model.to_pixels(g1.xy[0]) - model.to_pixels(g2.xy[0, cols])).norm(dim=-1).mean())
                rows[gap][0].append(s)
                rows[gap][1].append(d)
    print(f"{args.checkpoint} on {args.test} ({len(ds.episodes)} episodes; negatives {model.config.negatives})\n")
    print(
        "| pushes apart | pairs | mean S | mean keypoint distance (px) | Spearman(S, distance) |\n|---|---|---|---|---|"
    )
    for gap, (s, d) in rows.items():
        if len(s) > 2:
            rho = spearmanr(s, d).statistic
            print(f"| {gap} | {len(s)} | {np.mean(s):.2f} | {np.mean(d):.2f} | {rho:.2f} |")
    rank_agreement, reencoded = [], []
    rng = np.random.default_rng(0)
    for e in range(len(ds.episodes)):
        frames, _ = ds.episode_frames(e)
        for a in range(0, len(frames) - 16, 4):
            image = (frames[a].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            goal = (frames[a + 16].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            by_graph, by_keypoints = GraphScorer(model, goal, "graph"), GraphScorer(model, goal, "keypoints")
            here = by_graph.encode(image)
            pushes = PushSampler().sample(rng, by_graph.keypoints_px(here), 256)
            keypoint_score = by_keypoints.score(here, pushes)
            rank_agreement.append(spearmanr(by_graph.score(here, pushes), keypoint_score).statistic)
            cols = torch.from_numpy(match(here, by_graph.goal))
            predicted = model.predict(here, by_graph._pushes(pushes))
            nodes = model.node_encoder(predicted.xy_next, here.visual.repeat(len(pushes), 1, 1)).nodes
            s = graph_similarity(nodes, by_graph.goal.nodes[:, cols], model.config.temperature)[:, 0].numpy()
            reencoded.append(spearmanr(s, keypoint_score).statistic)
    print(
        "\nSpearman with the keypoint score over 256 candidate pushes, goal 16 pushes ahead, "
        f"{len(rank_agreement)} starts:"
    )
    for name, values in (
        ("S of the predicted nodes", rank_agreement),
        ("S of the re-encoded predicted keypoints", reencoded),
    ):
        print(
            f"  {name}: median {np.median(values):.2f}, "
            f"quartiles {np.quantile(values, 0.25):.2f} to {np.quantile(values, 0.75):.2f}"
        )
    print()
    s_all = np.concatenate([rows[g][0] for g in GAPS])
    d_all = np.concatenate([rows[g][1] for g in GAPS])
    print(f"| all | {len(s_all)} | {s_all.mean():.2f} | {d_all.mean():.2f} | {spearmanr(s_all, d_all).statistic:.2f} |")


if __name__ == "__main__":
    main()
