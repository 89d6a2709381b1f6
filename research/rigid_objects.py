"""Probe: does making the model's predictions rigid per object rank candidates better?

Keypoints that lie on one connected region of occupied pixels (planning/free_space.py) are taken to be one
object; per candidate, the rigid motion (rotation and translation, Kabsch) closest to their predicted
motion replaces it. GraphMPC plans the episode; at each step the candidates are also simulated with the
oracle's finger, and both variants of the keypoint score are ranked against the true outcome as in
research/candidate_ranking.py (Spearman; the share of the best gain the score's pick gets).

    .venv/bin/python research/rigid_objects.py --geometry ood --seed 100 --episodes 2 --steps 20   # and --seed 101
"""

import argparse

import numpy as np
import torch
from scipy import ndimage
from scipy.stats import spearmanr

import kinet_manip  # noqa
from kinet_manip.errors import PushRejected
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.metrics import goal_distances
from kinet_manip.planning.closed_loop import episode_seed, first_feasible
from kinet_manip.planning.free_space import FreeSpace
from kinet_manip.planning.planners import PlannerSettings, make_planner
from kinet_manip.planning.scoring import GraphScorer
from kinet_manip.sim.config import WorldConfig
from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND, PUSH_REGION, START_REGION


def groups_of(fs, image, kp_px):
    lab, n = ndimage.label(fs.occupied(image), structure=np.ones((3, 3)))
    # each keypoint: the label of the nearest occupied pixel within 1.5 px
    dist, (iy, ix) = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    u = np.clip(np.round(kp_px[:, 0]).astype(int), 0, lab.shape[1] - 1)
    v = np.clip(np.round(kp_px[:, 1]).astype(int), 0, lab.shape[0] - 1)
    g = np.where(dist[v, u] <= 1.5, lab[iy[v, u], ix[v, u]], 0)
    return g


def rigid(cur, pred, g):
    """cur (K,2), pred (M,K,2) -> (M,K,2) with each group's keypoints moved rigidly."""
    out = pred.clone()
    for lab in np.unique(g):
        if lab == 0:
            continue
        idx = torch.from_numpy(np.nonzero(g == lab)[0])
        if len(idx) < 2:
            continue
        p = cur[idx]
        q = pred[:, idx]
        pc = p - p.mean(0)
        qm = q.mean(1, keepdim=True)
        qc = q - qm
        s = (pc[None, :, 0] * qc[..., 1] - pc[None, :, 1] * qc[..., 0]).sum(1)
        c = (pc[None, :, 0] * qc[..., 0] + pc[None, :, 1] * qc[..., 1]).sum(1)
        th = torch.atan2(s, c)
        R = torch.stack([torch.stack([th.cos(), -th.sin()], -1), torch.stack([th.sin(), th.cos()], -1)], -2)  # (M,2,2)
        out[:, idx] = torch.einsum("mij,nj->mni", R, pc) + qm
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default="assets/models/kinet-blocks.pt")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--geometry", default="train")
    a = ap.parse_args()
    torch.set_num_threads(1)
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.sim.finger_world import FingerWorld
    from kinet_manip.sim.world import PushWorld

    model = load_trained_model(a.checkpoint, kinet_only=True)[0]
    rows = {"keypoints": [], "rigid": []}
    config = WorldConfig(objects=a.objects, geometry=a.geometry, cameras=("top",))
    for index in range(a.episodes):
        with PushWorld(config, seed=episode_seed(a.seed, index)) as world:
            pusher = Pusher(world, knows_objects=False)
            pusher.reset()
            goal_poses, goal = world.object_poses(), world.render("top")
            camera = world.cameras["top"]
            fs = FreeSpace(world.table_image("top"), camera, pusher.footprint())
            world.place_objects()
            world.settle(pusher.home_q, 0.3)
            settings = PlannerSettings(candidates=256)
            planner = make_planner(
                "graphmpc",
                model,
                goal,
                settings,
                valid=settings.sampler.in_region(camera, PUSH_REGION, START_REGION),
                free_space=fs,
            )
            scorer = GraphScorer(model, goal, "keypoints", fs)
            finger = FingerWorld(
                world,
                pusher.push_height,
                pusher.spec.push_speed,
                OBJECT_HEIGHT_BOUND[config.arena] - pusher.push_height,
            )
            rng = np.random.default_rng(index)
            for _ in range(a.steps):
                image = world.render("top")
                decision = planner.decide(image, rng)
                poses = world.object_poses()
                now = goal_distances(poses, goal_poses).mean()
                after = np.full(len(decision.candidates), np.nan)
                for i, c in enumerate(decision.candidates):
                    try:
                        s, e = pusher.check(pusher.push_from_pixels("top", c[:2], c[2:]))
                    except PushRejected:
                        continue
                    after[i] = goal_distances(finger.simulate(poses, s, e), goal_poses).mean()
                ok = np.isfinite(after)
                gain = now - after[ok]
                cand = decision.candidates[ok]
                graph = scorer.encode(image)
                rws, paired = scorer._pairs(graph)
                goal_xy = scorer.goal.xy[0, paired]
                with torch.no_grad():
                    pred = model.predict(graph, scorer._pushes(cand)).xy_next  # (M,K,2)
                    g = groups_of(fs, image, scorer.keypoints_px(graph))
                    variants = {"keypoints": pred, "rigid": rigid(graph.xy[0], pred, g)}
                    for name, xy in variants.items():
                        sc = -(xy[:, rws] - goal_xy).norm(dim=-1).mean(-1).numpy()
                        rho = spearmanr(sc, -after[ok]).statistic
                        share = (gain[np.argmax(sc)] - gain.mean()) / max(gain.max() - gain.mean(), 1e-9)
                        rows[name].append((rho, share))
                _, plan, _, _ = first_feasible(pusher, "top", decision.candidates)
                if plan is not None:
                    pusher.execute(plan)
            finger.close()
            print(
                f"episode {index}: {1e3 * goal_distances(world.object_poses(), goal_poses).mean():.0f} mm", flush=True
            )
    for s, r in rows.items():
        x = np.array(r)
        print(
            f"{s}: n={len(x)} spearman median {np.nanmedian(x[:, 0]):.3f} mean {np.nanmean(x[:, 0]):.3f}; "
            f"share median {np.nanmedian(x[:, 1]):.2f} mean {np.nanmean(x[:, 1]):.2f}"
        )


if __name__ == "__main__":
    main()
