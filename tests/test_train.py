"""Training: exact resume after a crash, metrics and curves, and the CLI's answers to bad input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch

from kinet_manip.collection.episode import write_episode
from kinet_manip.config import CollectConfig, ModelConfig, TrainConfig
from kinet_manip.errors import CheckpointError
from kinet_manip.learn import trainer as trainer_module
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.evaluate import selection_score, target_margin
from kinet_manip.learn.trainer import LAST, METRICS, Trainer
from kinet_manip.train import main as train_main

TINY = ModelConfig(keypoints=4, channels=(8, 8, 16), node_dim=16, hidden=32)
LOSSES = ("total", "rec", "fwd", "infer", "ctr", "concentration", "separation", "kp_forward_px")


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Three 32 px episodes of 5 pushes: 15 transitions."""
    folder = tmp_path_factory.mktemp("data")
    config = CollectConfig(pushes=5, cameras=("top",), image_size=32, seed=2)
    for i in range(3):
        write_episode(config, i, folder)
    return folder


def config(data: Path, out: Path, **kw) -> TrainConfig:
    return TrainConfig(data=data, out=out, model=TINY, batch_size=4, epochs=5, checkpoint_every=3, val_fraction=0.34,
                       device="cpu", **kw)


def train_rows(run: Path) -> list[tuple]:
    rows = [json.loads(line) for line in (run / METRICS).read_text().splitlines()]
    return [(r["step"], *(r[k] for k in LOSSES)) for r in rows if r["split"] == "train"]


def test_resume_after_a_crash_repeats_the_uninterrupted_losses_exactly(data, tmp_path, monkeypatch):
    whole = tmp_path / "whole"
    Trainer(config(data, whole, max_steps=8)).run()
    reference = train_rows(whole)
    assert [r[0] for r in reference] == list(range(1, 9))

    crashed = tmp_path / "crashed"
    real_step = Trainer._train_step

    def crash_at_7(self, batch):
        if self.state.step == 6:
            raise RuntimeError("power cut")
        return real_step(self, batch)

    monkeypatch.setattr(Trainer, "_train_step", crash_at_7)
    with pytest.raises(RuntimeError, match="power cut"):
        Trainer(config(data, crashed, max_steps=8)).run()
    monkeypatch.setattr(Trainer, "_train_step", real_step)
    assert load_checkpoint(crashed / LAST)["step"] == 6  # the periodic checkpoint (every 3 steps)
    resumed = Trainer(config(data, crashed, max_steps=8), resume=True)
    assert resumed.state.step == 6
    resumed.run()
    assert train_rows(crashed) == reference  # every step's losses, bit for bit


def test_a_run_writes_metrics_checkpoints_and_curves(data, tmp_path):
    run = tmp_path / "run"
    code = train_main(["--data", str(data), "--out", str(run), "--epochs", "2", "--batch-size", "4", "--keypoints", "4",
                       "--device", "cpu", "--val-fraction", "0.34"])
    assert code == 0
    assert {p.name for p in run.iterdir()} >= {"last.pt", "best.pt", "metrics.jsonl", "config.json", "curves.png", "metrics.rrd"}
    rows = [json.loads(line) for line in (run / METRICS).read_text().splitlines()]
    val = [r for r in rows if r["split"] == "val"]
    assert len(val) == 2 and all(k in val[-1] for k in (*LOSSES, "coverage", "on_object", "position_error_mm", "nothing_moves_mm"))
    ckpt = load_checkpoint(run / LAST)
    assert ckpt["step"] == rows[-1]["step"] and ckpt["config"]["model"]["image_size"] == 32
    assert {"model", "optimizer", "scheduler", "rng", "data_fingerprint", "config"} <= set(ckpt)


@pytest.mark.parametrize(("name", "late"), [("concentration", 0.45), ("separation", 0.0)])
def test_a_regulariser_weight_ramps_from_the_model_weight_to_the_late_one(data, tmp_path, name, late):
    trainer = Trainer(config(data, tmp_path / "ramp", **{f"{name}_late": late, f"{name}_ramp": (2, 6)}))
    base = getattr(TINY, f"w_{name}")
    weights = [trainer.regulariser_weight(name, s) for s in (0, 2, 4, 6, 100)]
    assert weights == pytest.approx([base, base, (base + late) / 2, late, late])
    trainer.run()
    rows = [json.loads(line) for line in (tmp_path / "ramp" / METRICS).read_text().splitlines()]
    train = [r for r in rows if r["split"] == "train"]
    assert [r[f"w_{name}"] for r in train] == pytest.approx([trainer.regulariser_weight(name, r["step"] - 1) for r in train])
    last = train[-1]  # the logged total is the loss that was optimised, with the ramped weight
    weights = {"rec": TINY.w_rec, "fwd": TINY.w_fwd, "infer": TINY.w_infer, "ctr": TINY.w_ctr,
               "concentration": TINY.w_concentration, "separation": TINY.w_separation, name: last[f"w_{name}"]}
    assert last["w_" + name] != base
    assert last["total"] == pytest.approx(sum(w * last[k] for k, w in weights.items()), rel=1e-4)


def test_the_learning_rate_warms_up_then_ramps_to_the_late_rate_and_resumes_on_it(data, tmp_path):
    settings = dict(lr=1e-3, warmup_steps=2, lr_late=1e-4, lr_ramp=(3, 5), max_steps=7)
    Trainer(config(data, tmp_path / "whole", **settings)).run()
    rows = [json.loads(line) for line in (tmp_path / "whole" / METRICS).read_text().splitlines()]
    lrs = [r["lr"] for r in rows if r["split"] == "train"]  # the rate for the step after each row's
    assert lrs == pytest.approx([1e-3, 1e-3, 1e-3, 5.5e-4, 1e-4, 1e-4, 1e-4])
    Trainer(config(data, tmp_path / "cut", **{**settings, "max_steps": 4})).run()
    Trainer(config(data, tmp_path / "cut", **settings), resume=True).run()
    assert train_rows(tmp_path / "cut") == train_rows(tmp_path / "whole")


def test_an_image_only_lr_ramp_keeps_the_graph_rate_and_its_parts_apart(data, tmp_path):
    trainer = Trainer(config(data, tmp_path / "split", lr=1e-3, warmup_steps=0, lr_late=1e-4, lr_ramp=(0, 2),
                             max_steps=3, lr_late_image_only=True))
    image, graph = ({id(p) for p in group["params"]} for group in trainer.optimizer.param_groups)
    assert image == {id(p) for p in trainer.model.image_parameters()} and graph == {id(p) for p in trainer.model.graph_parameters()}
    assert image | graph == {id(p) for p in trainer.model.parameters()}
    trainer.run()
    rows = [json.loads(line) for line in (tmp_path / "split" / METRICS).read_text().splitlines() if '"train"' in line]
    assert [r["lr"] for r in rows] == pytest.approx([5.5e-4, 1e-4, 1e-4])
    assert [r["lr_graph"] for r in rows] == pytest.approx([1e-3] * 3)


def test_target_margin_is_the_weakest_target_met_and_baselines_still_select_by_position():
    row = {"on_object": 0.77, "coverage": 0.9, "position_error_mm": 20.0, "nothing_moves_mm": 40.0}
    assert target_margin(row) == pytest.approx(min(0.77 / 0.7, 0.9 / 0.6, 0.5 / 0.5))  # the position gain, 0.5
    assert target_margin({**row, "coverage": 0.3}) == pytest.approx(0.5)  # coverage now the weakest
    assert target_margin({**row, "position_error_mm": math.nan}) == pytest.approx(0.77 / 0.7)  # unmeasured: left out
    assert selection_score({}, TINY, "targets") == -math.inf
    assert selection_score(row, TINY, "coverage") == 0.9
    assert selection_score(row, ModelConfig(model="forw"), "targets") == -20.0


@pytest.mark.parametrize(("select", "best_epoch"), [("coverage", 0), ("targets", 2)])
def test_best_pt_is_the_validation_that_select_ranks_first(data, tmp_path, monkeypatch, select, best_epoch):
    scripted = iter([dict(on_object=0.5, coverage=0.9, position_error_mm=40.0), dict(on_object=0.9, coverage=0.5, position_error_mm=10.0),
                     dict(on_object=0.75, coverage=0.7, position_error_mm=25.0), dict(on_object=0.75, coverage=0.7, position_error_mm=25.0),
                     dict(on_object=0.8, coverage=0.8, position_error_mm=31.0)])  # margins 0.4, 0.83, 1.0 (the first of a tie), 1.0, 0.76
    real_validate = Trainer.validate
    monkeypatch.setattr(Trainer, "validate", lambda self: {**real_validate(self), **next(scripted), "nothing_moves_mm": 50.0})
    run = tmp_path / select
    Trainer(config(data, run, select=select)).run()
    val_steps = [json.loads(line)["step"] for line in (run / METRICS).read_text().splitlines() if '"val"' in line]
    assert len(val_steps) == 5
    assert load_checkpoint(run / "best.pt")["step"] == val_steps[best_epoch]


def test_a_checkpoint_from_before_select_resumes_as_coverage(data, tmp_path):
    run = tmp_path / "old"
    Trainer(config(data, run, max_steps=2)).run()
    saved = torch.load(run / LAST, weights_only=True)
    del saved["config"]["select"]
    torch.save(saved, run / LAST)
    with pytest.raises(CheckpointError, match="select: 'coverage' in the checkpoint, 'targets' now"):
        Trainer(config(data, run, max_steps=4, select="targets"), resume=True)
    Trainer(config(data, run, max_steps=4), resume=True).run()
    assert load_checkpoint(run / LAST)["step"] == 4


def _code(argv: list[str]) -> int:
    try:
        return train_main(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_bad_input_exits_2_with_one_line(data, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("no episodes here")
    run = tmp_path / "run"
    run.mkdir()
    (run / "something").write_text("an earlier run")
    fresh = tmp_path / "fresh"
    big = tmp_path / "big"
    big.mkdir()
    write_episode(CollectConfig(pushes=5, cameras=("top",), image_size=64, seed=2), 0, big)
    write_episode(CollectConfig(pushes=5, cameras=("top",), image_size=64, seed=2), 1, big)
    trained = tmp_path / "trained"
    shutil.copytree(data, tmp_path / "data_copy")
    assert _code(["--data", str(data), "--out", str(trained), "--max-steps", "2", "--batch-size", "4", "--keypoints", "4"]) == 0
    capsys.readouterr()
    cases = [
        (["--data", str(empty), "--out", str(fresh)], "holds no episode files"),
        (["--data", str(other), "--out", str(fresh)], "holds no episode files"),
        (["--data", str(tmp_path / "missing"), "--out", str(fresh)], "is not a folder"),
        (["--data", str(data), "--out", str(fresh), "--resume"], "no checkpoint at"),
        (["--data", str(data), "--out", str(run)], "already holds a run"),
        (["--data", str(big), "--out", str(trained), "--resume", "--keypoints", "4"], "trained on 32 px frames"),
        (["--data", str(data), "--out", str(trained), "--resume", "--keypoints", "5"], "keypoints: 4 in the checkpoint, 5 now"),
        (["--data", str(data), "--out", str(fresh), "--epochs", "0"], "--epochs"),
        (["--data", str(data), "--out", str(fresh), "--model", "kinet-huge"], "--model"),
        (["--data", str(data), "--out", str(fresh), "--separation-ramp", "5,x"], "--separation-ramp must be two steps"),
        (["--data", str(data), "--out", str(fresh), "--separation-ramp", "9,5"], "0 <= start <= end, got (9, 5)"),
        (["--data", str(data), "--out", str(fresh), "--model", "forw", "--separation-late", "0"], "--separation-late shapes"),
        (["--data", str(data), "--out", str(fresh), "--lr-late", "0"], "lr_late must be a positive number, got 0.0"),
        (["--data", str(data), "--out", str(fresh), "--lr-ramp", "3"], "lr_ramp must be two steps"),
        (["--data", str(data), "--out", str(fresh), "--lr-late-image-only"], "set lr_late too"),
        (["--data", str(data), "--out", str(fresh), "--select", "loss"], "invalid choice: 'loss'"),
    ]
    for argv, expected in cases:
        code = _code(argv)
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert err.count("\n") == 1 and expected in err and "Traceback" not in err, (argv, err)
    assert not fresh.exists()


def test_the_episode_split_is_seeded_and_never_splits_an_episode(data):
    files = sorted(data.glob("episode_*.mcap"))
    a = trainer_module.split_episodes(files, 0.34, seed=0)
    assert a == trainer_module.split_episodes(files, 0.34, seed=0)
    train, val = a
    assert len(val) == 1 and set(train) | set(val) == set(files) and not set(train) & set(val)


def test_replay_shows_a_checkpoint_in_rerun(data, tmp_path, capsys):
    import subprocess
    import sys

    import numpy as np
    import rerun as rr

    from kinet_manip.data.reader import open_episode
    from kinet_manip.learn.inference import load_model, predict_episode
    from kinet_manip.replay import main as replay_main

    run = tmp_path / "run"
    Trainer(config(data, run, max_steps=3)).run()
    episode = sorted(data.glob("episode_*.mcap"))[0]
    ep = open_episode(episode)
    pred = predict_episode(load_model(run), ep)
    t = int(ep.pushes.executed.sum())
    assert pred.keypoints.shape == (t + 1, 4, 2) and pred.predicted.shape == (t, 4, 2) and pred.edge_prob.shape == (t, 4, 4)
    assert pred.reconstructed.shape == (t + 1, 32, 32, 3) and pred.predicted_frames.dtype == np.uint8

    out = tmp_path / "model.rrd"
    assert replay_main([str(episode), "--checkpoint", str(run), "--rerun", str(out)]) == 0
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(out)],
                            check=False, capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr
    recording = rr.dataframe.load_recording(out)
    view = recording.view(index="push", contents={"/episode_0/world/camera/top/image/keypoints": ["Position2D"]})
    positions = view.select().read_all().column("/episode_0/world/camera/top/image/keypoints:Position2D").to_pylist()
    assert len(positions) == t + 1
    np.testing.assert_allclose(np.array(positions[1]), pred.keypoints[1] + 0.5, atol=1e-4)  # rerun's pixel centres

    capsys.readouterr()
    assert replay_main([str(episode), "--checkpoint", str(tmp_path / "nothing"), "--rerun", str(out)]) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    assert replay_main([str(episode), "--checkpoint", str(run)]) == 2
    assert "--rerun" in capsys.readouterr().err


def test_two_gloo_processes_match_one_process_on_the_same_global_batch(data, tmp_path):
    """torchrun with 2 CPU processes (gloo) and batch 4 follows a single process with batch 4: every
    step's losses within 1e-4. kinet-deterministic with w_ctr 0: no edge sampling, and no InfoNCE,
    whose negatives are per process."""
    import subprocess
    import sys

    common = ["--data", str(data), "--model", "kinet-deterministic", "--w-ctr", "0", "--max-steps", "5", "--batch-size", "4",
              "--val-fraction", "0.34", "--threads", "1", "--checkpoint-every", "2"]
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
    single = subprocess.run([sys.executable, "-m", "kinet_manip.train", *common, "--out", str(tmp_path / "one")],
                            capture_output=True, text=True, env=env, timeout=300)
    assert single.returncode == 0, single.stderr
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "kinet_manip.train"]
    double = subprocess.run([*torchrun, *common, "--out", str(tmp_path / "two")], capture_output=True, text=True, env=env, timeout=300)
    assert double.returncode == 0, double.stderr
    assert "effective batch 4, 2 processes x 2 samples" in double.stdout
    rows = {}
    for name in ("one", "two"):
        rows[name] = [json.loads(line) for line in (tmp_path / name / METRICS).read_text().splitlines()]
    train = {k: [r for r in v if r["split"] == "train"] for k, v in rows.items()}
    assert [r["step"] for r in train["one"]] == [r["step"] for r in train["two"]] == [1, 2, 3, 4, 5]
    for a, b in zip(train["one"], train["two"]):
        for key in ("total", "rec", "fwd", "concentration", "separation"):
            assert b[key] == pytest.approx(a[key], rel=1e-4, abs=1e-7), (a["step"], key)
    assert load_checkpoint(tmp_path / "two" / LAST)["step"] == 5
    val = [r for r in rows["two"] if r["split"] == "val"]
    assert val and val[-1]["step"] == 5  # validation and metrics written once, by process 0
    # Resume under torchrun: 3 steps, then --resume to 5, repeats the uninterrupted run's losses exactly.
    for steps, extra in (("3", []), ("5", ["--resume"])):
        argv = [*common, "--out", str(tmp_path / "resumed"), "--max-steps", steps, *extra]  # the last --max-steps wins
        run = subprocess.run([*torchrun, *argv], capture_output=True, text=True, env=env, timeout=300)
        assert run.returncode == 0, run.stderr
    resumed = [json.loads(line) for line in (tmp_path / "resumed" / METRICS).read_text().splitlines()]
    keys = ("step", "total", "rec", "fwd", "concentration", "separation")
    assert [tuple(r[k] for k in keys) for r in resumed if r["split"] == "train"] == [tuple(r[k] for k in keys) for r in train["two"]]
