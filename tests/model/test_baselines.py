"""The paper's baselines: each learns, predicts object positions in one frame, trains and resumes
through the train CLI, and in / visin refuse a varying object count."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import write_episode
from kinet_manip.data.coords import normalised_to_pixels
from kinet_manip.data.dataset import PushTransitions, collate_transitions
from kinet_manip.errors import CheckpointError
from kinet_manip.learn.config import TrainConfig
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.metrics import positions_from_pixels
from kinet_manip.learn.trainer import METRICS
from kinet_manip.model.baselines.common import crops, sample_around
from kinet_manip.model.config import BaselineConfig
from kinet_manip.model.registry import build_model, names
from kinet_manip.sim.config import WorldConfig
from kinet_manip.train import main as train_main

pytestmark = pytest.mark.slow  # simulates, trains or starts processes for more than a few seconds

SIZE = 32


def tiny(model: str) -> BaselineConfig:
    return BaselineConfig(model=model, image_size=SIZE, channels=(8, 8, 16), node_dim=16, hidden=32)


@pytest.fixture(scope="module")
def data(blocks32) -> Path:
    return blocks32


@pytest.fixture(scope="module")
def batch(data) -> dict:
    ds = PushTransitions(data, with_states=True)
    return collate_transitions([ds[i] for i in range(8)])


def test_object_positions_project_onto_their_masks_and_pad_in_batches(data, tmp_path):
    ds = PushTransitions(data, with_states=True)
    for i in (0, 7, 14):
        item = ds[i]
        uv = np.rint(normalised_to_pixels(item["uv_t"].numpy(), SIZE, SIZE)).astype(int)
        seg = item["seg_t"].numpy()
        assert [seg[v, u] for u, v in uv] == [1, 2, 3]  # each block's origin lies on its own mask
        assert torch.equal(item["uv_prev"], ds[i - 1]["uv_t"] if item["t"] > 0 else item["uv_t"])
    two = tmp_path / "two"
    two.mkdir()
    write_episode(
        CollectConfig(WorldConfig(image_size=SIZE, cameras=("top",)), objects=(2, 2), pushes=3, seed=4), 0, two
    )
    mixed = collate_transitions([ds[0], PushTransitions(two, with_states=True)[0]])
    assert mixed["uv_t"].shape == (2, 3, 2) and mixed["object_mask"].tolist() == [[True] * 3, [True, True, False]]
    assert torch.all(mixed["uv_t"][1, 2] == 0)


def test_image_positions_map_back_to_table_positions(data):
    """Predicting the true next pixel of an object gives its true next position within a millimetre;
    predicting no motion gives its position at t."""
    ds = PushTransitions(data, with_states=True)
    item = ds[3]
    camera = ds.camera(int(item["episode"]))
    uv_t, uv_t1 = (normalised_to_pixels(item[k].numpy(), SIZE, SIZE) for k in ("uv_t", "uv_t1"))
    state_t, state_t1 = item["state_t"].numpy(), item["state_t1"].numpy()
    assert np.allclose(positions_from_pixels(uv_t, uv_t, state_t, camera), state_t[:, :2])
    assert np.abs(positions_from_pixels(uv_t, uv_t1, state_t, camera) - state_t1[:, :2]).max() < 1e-3


def test_crops_and_feature_taps_read_where_they_are_centred():
    image = torch.zeros(1, 3, SIZE, SIZE)
    image[0, :, 10, 20] = 1.0  # pixel (u, v) = (20, 10)
    centre = torch.tensor([[[2 * 20 / (SIZE - 1) - 1, 2 * 10 / (SIZE - 1) - 1]]])
    patch = crops(image, centre, 5, SIZE)
    assert patch.shape == (1, 3, 5, 5) and torch.allclose(patch[0, :, 2, 2], torch.ones(3))
    assert float(patch.sum()) == pytest.approx(3.0)
    taps = sample_around(image, centre, SIZE, taps=3, spacing_px=1.0).view(3, 9)
    assert torch.allclose(taps[:, 4], torch.ones(3)) and float(taps.sum()) == pytest.approx(3.0)


@pytest.mark.parametrize(("name", "factor"), [("forw", 2), ("forwinv", 2), ("in", 10), ("visin", 10)])
def test_each_baseline_learns_the_object_motion_of_a_few_transitions(name, factor, batch):
    """On eight fixed transitions the object position error falls `factor`-fold in 300 steps at the
    trainer's learning rate (forw and forwinv read it through a probe of features that are still
    learning, so they are slower; at 3e-3 forw diverged after 150 steps)."""
    torch.manual_seed(0)
    model = build_model(tiny(name))
    opt = torch.optim.Adam(model.parameters(), lr=TrainConfig.lr)
    errors = []
    for _ in range(300):
        losses, extras = model.training_losses(batch)
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
        errors.append(extras["object_forward_px"])
    assert errors[-1] < errors[0] / factor, (errors[0], errors[-1])
    assert model.predict_objects(batch).shape == batch["uv_t"].shape


@pytest.mark.parametrize("name", ["forw", "forwinv"])
def test_the_position_probe_never_shapes_the_image_representation(name, batch):
    """forw and forwinv learn from images and pushes: the probe's loss reaches no encoder weight."""
    model = build_model(tiny(name))
    losses, _ = model.training_losses(batch)
    losses["position"].backward()
    assert all(p.grad is None or not p.grad.any() for p in model.encoder.parameters())
    assert any(p.grad is not None and p.grad.any() for p in model.probe.parameters())


@pytest.mark.parametrize("name", ["forw", "forwinv"])
def test_forw_features_stay_of_order_one_however_large_the_encoder_weights(name, batch):
    """Scaled-up encoder weights (what a diverging run grows) leave the normalised features at mean 0 and
    variance 1, while a checkpoint recorded before the option existed loads without it."""
    model = build_model(tiny(name))
    with torch.no_grad():
        for p in model.encoder.parameters():
            p.mul_(30.0)
        phi = model.encode(batch["It"])
    assert abs(float(phi.mean())) < 1e-3 and abs(float(phi.var()) - 1.0) < 1e-2
    recorded = {k: v for k, v in tiny(name).to_json().items() if k != "feature_norm"}
    assert BaselineConfig.from_json(recorded).feature_norm is False
    old = build_model(BaselineConfig.from_json(recorded))
    old.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert float(old.encode(batch["It"]).abs().mean()) > 10 * float(phi.abs().mean())


@pytest.mark.parametrize("name", ["in", "visin"])
def test_interaction_baselines_are_equivariant_to_the_object_order(name, batch):
    model = build_model(tiny(name)).eval()
    order = torch.tensor([2, 0, 1])
    permuted = {k: (v[:, order] if k.startswith("uv_") else v) for k, v in batch.items()}
    with torch.no_grad():
        assert torch.allclose(model.predict_objects(permuted), model.predict_objects(batch)[:, order], atol=1e-6)


def _code(argv: list[str]) -> int:
    try:
        return train_main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize("name", names(BaselineConfig))
def test_each_baseline_trains_validates_and_loads_through_the_cli(name, data, tmp_path, capsys):
    run = tmp_path / name
    argv = [
        "--data",
        str(data),
        "--out",
        str(run),
        "--model",
        name,
        "--max-steps",
        "6",
        "--batch-size",
        "4",
        "--val-fraction",
        "0.34",
        "--threads",
        "1",
    ]
    assert _code(argv) == 0, capsys.readouterr().err
    rows = [json.loads(line) for line in (run / METRICS).read_text().splitlines()]
    val = [r for r in rows if r["split"] == "val"][-1]
    assert np.isfinite(val["position_error_mm"]) and np.isfinite(val["nothing_moves_mm"]) and val["pushed_objects"] > 0
    assert val["coverage"] != val["coverage"]  # nan: a baseline has no keypoints
    model, config = load_trained_model(run)
    assert model.config.model == name and config["model"]["model"] == name
    with pytest.raises(CheckpointError, match="baseline, not a KINet model"):
        load_trained_model(run, kinet_only=True)


def test_in_and_visin_refuse_a_varying_object_count(data, tmp_path, capsys):
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for i, n in enumerate((2, 3, 3)):
        write_episode(
            CollectConfig(WorldConfig(image_size=SIZE, cameras=("top",)), objects=(n, n), pushes=4, seed=6), i, mixed
        )
    for name in ("in", "visin"):
        code = _code(
            [
                "--data",
                str(mixed),
                "--out",
                str(tmp_path / name),
                "--model",
                name,
                "--max-steps",
                "2",
                "--batch-size",
                "4",
            ]
        )
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "one object count" in err and "2, 3 objects" in err, err
        assert not (tmp_path / name).exists()
    # forw pads the objects and trains on the same data.
    assert (
        _code(
            [
                "--data",
                str(mixed),
                "--out",
                str(tmp_path / "forw"),
                "--model",
                "forw",
                "--max-steps",
                "2",
                "--batch-size",
                "4",
                "--val-fraction",
                "0.34",
                "--threads",
                "1",
            ]
        )
        == 0
    )


# --- MPC with a baseline ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["in", "forw"])
def test_the_object_scorer_ranks_pushes_by_the_model_own_goal_distance(name, three_blocks):
    """Batched scores equal one-by-one scores; in scores by predicted object positions against the goal
    positions, forw by predicted features against the goal image's; anchors are the true objects."""
    from kinet_manip.planning.candidates import PushSampler
    from kinet_manip.planning.object_scoring import ObjectScorer, ObjectView
    from kinet_manip.planning.scoring import image_tensor

    world, pusher = three_blocks
    pusher.reset()
    torch.manual_seed(0)
    model = build_model(BaselineConfig(model=name, image_size=64, channels=(8, 8, 16), node_dim=16, hidden=32)).eval()
    goal_poses = world.object_poses().copy()
    goal_poses[0, 0] += 0.05
    view = ObjectView(world, "top", goal_poses)
    image = world.render("top")
    scorer = ObjectScorer(model, image, view)
    state = scorer.encode(image)
    assert np.allclose(scorer.keypoints_px(state), world.cameras["top"].project(world.object_poses()[:, :3]))
    pushes = PushSampler().sample(np.random.default_rng(0), scorer.keypoints_px(state), 12)
    scores = scorer.score(state, pushes)
    assert np.allclose(scores, [scorer.score(state, p[None])[0] for p in pushes], atol=1e-5)
    with torch.no_grad():
        if name == "in":
            predicted = torch.from_numpy(np.stack([scorer.predicted_keypoints(state, p) for p in pushes]))
            goal = torch.from_numpy(view.goal_px)
            expected = -((predicted - goal).norm(dim=-1) * 2 / 63).mean(dim=-1).numpy()
        else:
            phi = model.encode(image_tensor(image, torch.device("cpu")))
            u = torch.from_numpy(pushes / 63.0 * 2 - 1).float()
            expected = -model.feature_distance(model.predict_features(phi, u), phi).numpy()  # goal image = start image
    assert np.allclose(scores, expected, atol=1e-4)


def test_plan_runs_a_baseline_checkpoint_and_cem_and_replay_refuse_it(data, tmp_path, capsys):
    from kinet_manip.plan import main as plan_main

    run = tmp_path / "forw"
    assert (
        _code(
            [
                "--data",
                str(data),
                "--out",
                str(run),
                "--model",
                "forw",
                "--max-steps",
                "2",
                "--batch-size",
                "4",
                "--threads",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()

    def plan(*extra: str) -> int:
        try:
            return plan_main(["--checkpoint", str(run), "--episodes", "1", "--steps", "1", "--threads", "1", *extra])
        except SystemExit as exc:
            return int(exc.code)

    assert plan("--planner", "cem", "--out", str(tmp_path / "cem")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plans one step at a time" in err and not (tmp_path / "cem").exists()
    assert plan("--out", str(tmp_path / "mpc")) == 0
    summary = json.loads((tmp_path / "mpc" / "summary.json").read_text())
    assert summary["planners"]["graphmpc"]["steps"] == 1
    # replay --checkpoint draws keypoints, which a baseline has not: one line, nothing written.
    from kinet_manip.replay import main as replay_main

    try:
        code = replay_main([str(data), "--checkpoint", str(run), "--rerun", str(tmp_path / "model.rrd")])
    except SystemExit as exc:
        code = int(exc.code)
    err = capsys.readouterr().err
    assert code == 2 and "holds a 'forw' baseline, not a KINet model" in err and not (tmp_path / "model.rrd").exists()
