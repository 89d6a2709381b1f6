"""Probe: how well each score ranks one decision's candidates, against what the simulator says they do.

GraphMPC (the keypoint score) plans an episode; at every step the same 256 candidates are also
simulated with the oracle's finger (sim/finger_world.py), which gives each one's true mean object
distance to goal afterwards. Per score it prints the rank correlation of score and true outcome
(Spearman, over the candidates the arm can make), and how much of the best candidate's true gain the
score's own first choice gets (1: it picks the best; 0: no better than the average candidate). That
separates the search (does the sampler offer good pushes: the oracle's gain) from the model (does the
score find them).

    .venv/bin/python research/candidate_ranking.py --seed 100 --episodes 2 --steps 20
    .venv/bin/python research/candidate_ranking.py --geometry ood --seed 100 --episodes 2
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.stats import spearmanr

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.errors import PushRejected
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.metrics import goal_distances
from kinet_manip.planning.closed_loop import episode_seed, first_feasible
from kinet_manip.planning.config import PLAN_SCORES
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.planners import PlannerSettings, make_planner
from kinet_manip.planning.scoring import GraphScorer
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="assets/models/kinet-blocks.pt")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--objects", type=int, default=3)
    parser.add_argument("--geometry", default="train")
    parser.add_argument("--arena", default="blocks")
    parser.add_argument("--ycb-root", default=None)
    parser.add_argument("--scores", default="keypoints,graph")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.finger_world import FingerWorld
    from kinet_manip.sim.world import PushWorld

    model = load_trained_model(args.checkpoint, kinet_only=True)[0]
    scores = [s for s in args.scores.split(",") if s in PLAN_SCORES]
    rows: dict[str, list[tuple[float, float]]] = {s: [] for s in scores}
    config = WorldConfig(
        arena=args.arena, objects=args.objects, geometry=args.geometry, cameras=("top",), ycb_root=args.ycb_root
    )
    for index in range(args.episodes):
        with PushWorld(config, seed=episode_seed(args.seed, index)) as world:
            pusher = Pusher(world, knows_objects=False)
            pusher.reset()
            goal_poses, goal = world.object_poses(), world.render("top")
            camera = world.cameras["top"]
            free_space = FreeSpace(world.table_image("top"), camera, pusher.footprint())
            world.place_objects()
            world.settle(pusher.home_q, 0.3)
            settings = PlannerSettings(candidates=256)
            planner = make_planner(
                "graphmpc",
                model,
                goal,
                settings,
                valid=settings.sampler.in_workspace(camera),
                free_space=free_space,
            )
            scorers = {s: GraphScorer(model, goal, s) for s in scores}
            finger = FingerWorld(
                world,
                pusher.push_height,
                pusher.spec.push_speed,
                OBJECT_HEIGHT_BOUND[config.arena] - pusher.push_height,
            )
            rng = np.random.default_rng(index)
            for _ in range(args.steps):
                image = world.render("top")
                decision = planner.decide(image, rng)
                poses = world.object_poses()
                now = goal_distances(poses, goal_poses).mean()
                after = np.full(len(decision.candidates), np.nan)
                for i, c in enumerate(decision.candidates):
                    try:
                        start, end = pusher.check(pusher.push_from_pixels("top", c[:2], c[2:]))
                    except PushRejected:
                        continue
                    after[i] = goal_distances(finger.simulate(poses, start, end), goal_poses).mean()
                ok = np.isfinite(after)
                gain = now - after[ok]
                for s, scorer in scorers.items():
                    predicted = scorer.score(scorer.encode(image), decision.candidates[ok])
                    rho = spearmanr(predicted, -after[ok]).statistic
                    share = (gain[np.argmax(predicted)] - gain.mean()) / max(gain.max() - gain.mean(), 1e-9)
                    rows[s].append((rho, share))
                _, plan, _, _ = first_feasible(pusher, "top", decision.candidates)
                if plan is not None:
                    pusher.execute(plan)
            finger.close()
            print(
                f"episode {index}: {1e3 * goal_distances(world.object_poses(), goal_poses).mean():.0f} mm at the end",
                flush=True,
            )
    print("| score | decisions | Spearman (median) | share of the best gain its pick gets (median, mean) |")
    print("|---|---|---|---|")
    for s, r in rows.items():
        a = np.array(r)
        print(
            f"| {s} | {len(a)} | {np.nanmedian(a[:, 0]):.2f} | {np.nanmedian(a[:, 1]):.2f}, {np.nanmean(a[:, 1]):.2f} |"
        )


if __name__ == "__main__":
    main()
