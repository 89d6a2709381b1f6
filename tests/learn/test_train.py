"""Training: exact resume after a crash, metrics and curves, and the CLI's answers to bad input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import write_episode
from kinet_manip.errors import CheckpointError
from kinet_manip.learn import trainer as trainer_module
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.config import TrainConfig
from kinet_manip.learn.trainer import LAST, METRICS, Trainer
from kinet_manip.learn.validation import selection_score
from kinet_manip.model.config import BaselineConfig, KINetConfig
from kinet_manip.sim.config import WorldConfig
from kinet_manip.train import main as train_main

TINY = KINetConfig(keypoints=4, feature_channels=8, map_size=8, node_dim=16, hidden=32)
LOSSES = ("total", "rec", "spread", "fwd", "rollout", "infer", "ctr", "kp_forward_px")


@pytest.fixture(scope="module")
def data(blocks32) -> Path:
    return blocks32


def config(data: Path, out: Path, **kw) -> TrainConfig:
    return TrainConfig(
        data=data,
        out=out,
        **{
            "model": TINY,
            "batch_size": 4,
            "epochs": 5,
            "checkpoint_every": 3,
            "val_fraction": 0.34,
            "device": "cpu",
            **kw,
        },
    )


def train_rows(run: Path) -> list[tuple]:
    rows = [json.loads(line) for line in (run / METRICS).read_text().splitlines()]
    return [(r["step"], *(r[k] for k in LOSSES)) for r in rows if r["split"] == "train"]


@pytest.mark.slow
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


@pytest.mark.slow
def test_a_run_writes_metrics_checkpoints_and_curves(data, tmp_path):
    run = tmp_path / "run"
    code = train_main(
        [
            "--data",
            str(data),
            "--out",
            str(run),
            "--epochs",
            "2",
            "--batch-size",
            "4",
            "--keypoints",
            "4",
            "--device",
            "cpu",
            "--val-fraction",
            "0.34",
        ]
    )
    assert code == 0
    assert {p.name for p in run.iterdir()} >= {
        "last.pt",
        "best.pt",
        "metrics.jsonl",
        "config.json",
        "curves.png",
        "metrics.rrd",
    }
    rows = [json.loads(line) for line in (run / METRICS).read_text().splitlines()]
    val = [r for r in rows if r["split"] == "val"]
    assert len(val) == 2 and all(
        k in val[-1] for k in (*LOSSES, "coverage", "on_object", "position_error_mm", "nothing_moves_mm")
    )
    from kinet_manip.viz.rerun_readback import Readback

    scalars = Readback(run / "metrics.rrd").column("step", "/val/rec", "Scalars:scalars")  # each val row, at its step
    assert [s[0] for s in scalars] == [r["rec"] for r in val]
    ckpt = load_checkpoint(run / LAST)
    assert ckpt["step"] == rows[-1]["step"] and ckpt["config"]["model"]["image_size"] == 32
    assert {"model", "optimizer", "scheduler", "rng", "data_fingerprint", "config"} <= set(ckpt)


@pytest.mark.slow
def test_max_steps_trains_that_many_steps_past_the_epochs(data, tmp_path):
    trainer = Trainer(config(data, tmp_path / "long", max_steps=13, epochs=1))
    assert trainer.steps_per_epoch * 1 < 13
    trainer.run()
    rows = [json.loads(line) for line in (tmp_path / "long" / METRICS).read_text().splitlines()]
    assert [r["step"] for r in rows if r["split"] == "train"] == list(range(1, 14))
    last = load_checkpoint(tmp_path / "long" / LAST)
    assert last["step"] == 13 and last["stopped"] == "steps" and last["seconds"] > 0


def test_the_learning_rate_warms_up_then_holds(data, tmp_path):
    Trainer(config(data, tmp_path / "whole", lr=1e-3, warmup_steps=4, max_steps=6)).run()
    rows = [json.loads(line) for line in (tmp_path / "whole" / METRICS).read_text().splitlines()]
    lrs = [r["lr"] for r in rows if r["split"] == "train"]  # the rate for the step after each row's
    assert lrs == pytest.approx([5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3, 1e-3])


def test_selection_reads_the_image_loss_for_kinet_and_positions_for_a_baseline():
    row = {"rec": 0.25, "total": 3.0, "coverage": 0.9, "on_object": 0.8, "position_error_mm": 20.0}
    assert selection_score(row, TINY) == -0.25
    assert (
        selection_score({**row, "coverage": 0.1, "position_error_mm": 90.0, "total": 0.1}, TINY) == -0.25
    )  # nor ground truth
    assert selection_score({}, TINY) == -math.inf
    assert selection_score(row, BaselineConfig(model="forw")) == -20.0


@pytest.mark.slow
def test_best_pt_is_the_validation_with_the_lowest_image_loss(data, tmp_path, monkeypatch):
    scripted = iter(
        [
            dict(rec=0.5, coverage=0.9),
            dict(rec=0.3, coverage=0.1),
            dict(rec=0.3, coverage=0.95),
            dict(rec=0.4, coverage=1.0),
            dict(rec=0.35, coverage=1.0),
        ]
    )  # the first of a tie wins
    real_validate = Trainer.validate
    monkeypatch.setattr(Trainer, "validate", lambda self: {**real_validate(self), **next(scripted)})
    run = tmp_path / "best"
    Trainer(config(data, run)).run()
    val_steps = [json.loads(line)["step"] for line in (run / METRICS).read_text().splitlines() if '"val"' in line]
    assert len(val_steps) == 5
    assert load_checkpoint(run / "best.pt")["step"] == val_steps[1]


def test_plateau_stops_once_the_validation_loss_has_levelled_off_and_resumes_its_count(data, tmp_path, monkeypatch):
    recs = [1.0, 0.5, 0.498, 0.497, 0.3, 0.2, 0.199, 0.1985, 0.198]
    scripted = iter(dict(rec=r) for r in recs)
    real_validate = Trainer.validate
    monkeypatch.setattr(Trainer, "validate", lambda self: {**real_validate(self), **next(scripted)})
    run = tmp_path / "plateau"
    trainer = Trainer(config(data, run, epochs=20, plateau=2))
    trainer.run()
    val = [json.loads(line) for line in (run / METRICS).read_text().splitlines() if '"val"' in line]
    assert [v["rec"] for v in val] == [1.0, 0.5, 0.498, 0.497]  # 0.498 and 0.497 are under 1% better than 0.5
    last = load_checkpoint(run / LAST)
    assert last["step"] == 4 * trainer.steps_per_epoch and (last["stale"], last["plateau_score"]) == (2, -0.5)
    assert last["stopped"] == "plateau"
    assert load_checkpoint(run / "best.pt")["step"] == last["step"]  # best.pt still takes every gain
    resumed = Trainer(config(data, run, epochs=20, plateau=3), resume=True)
    resumed.run()  # 0.3 is a gain; then 0.2 is, and 0.199, 0.1985, 0.198 are not
    val = [json.loads(line) for line in (run / METRICS).read_text().splitlines() if '"val"' in line]
    assert [v["rec"] for v in val][4:] == [0.3, 0.2, 0.199, 0.1985, 0.198]


@pytest.mark.slow
def test_a_time_limit_ends_the_sitting_and_the_training_seconds_add_up_over_sittings(data, tmp_path, monkeypatch):
    clock = [0.0]  # a scripted monotonic clock: every training step takes 10 s
    monkeypatch.setattr(trainer_module.time, "monotonic", lambda: clock[0])
    real_step = Trainer._train_step

    def slow_step(self, batch):
        clock[0] += 10.0
        return real_step(self, batch)

    monkeypatch.setattr(Trainer, "_train_step", slow_step)
    run = tmp_path / "timed"
    Trainer(config(data, run, epochs=100, time_limit_min=0.5)).run()  # 30 s: the step that passes it is the last
    last = load_checkpoint(run / LAST)
    assert (last["step"], last["stopped"], last["seconds"]) == (4, "time", 40.0)
    Trainer(config(data, run, epochs=100, time_limit_min=0.25), resume=True).run()
    last = load_checkpoint(run / LAST)
    assert (last["step"], last["stopped"], last["seconds"]) == (6, "time", 60.0)
    assert json.loads((run / METRICS).read_text().splitlines()[-1])["split"] == "val"  # validated at the stop


def test_init_starts_from_a_trained_models_weights_and_refuses_another_architecture(data, tmp_path):
    first = tmp_path / "first"
    Trainer(config(data, first, max_steps=3)).run()
    trained = load_checkpoint(first / LAST)["model"]
    warm = Trainer(config(data, tmp_path / "warm", max_steps=3, init=first, lr=1e-3, seed=5))
    assert all(torch.equal(v, trained[k]) for k, v in warm.model.state_dict().items())
    assert warm.state.step == 0  # a new run: optimizer and schedule start fresh
    cold = Trainer(config(data, tmp_path / "cold", max_steps=3, seed=5)).model.state_dict()
    assert not torch.equal(cold["detector.phi.0.0.weight"], trained["detector.phi.0.0.weight"])
    wider = TrainConfig(
        **{
            **config(data, tmp_path / "wider").__dict__,
            "model": KINetConfig(keypoints=6, feature_channels=8, map_size=8, node_dim=16, hidden=32),
            "init": first,
        }
    )
    with pytest.raises(
        CheckpointError, match=r"--init .*first: a model of another architecture: keypoints 4 there, 6 in this run"
    ):
        Trainer(wider)
    # the command line adopts the init model's architecture where it sets none
    assert (
        train_main(
            [
                "--data",
                str(data),
                "--out",
                str(tmp_path / "cli"),
                "--init",
                str(first),
                "--max-steps",
                "1",
                "--batch-size",
                "4",
                "--val-fraction",
                "0.34",
                "--device",
                "cpu",
                "--w-ctr",
                "0.5",
            ]
        )
        == 0
    )
    recorded = json.loads((tmp_path / "cli" / "config.json").read_text())["train"]["model"]
    assert (recorded["keypoints"], recorded["feature_channels"], recorded["hidden"], recorded["w_ctr"]) == (
        4,
        8,
        32,
        0.5,
    )


def test_auto_precision_is_recorded_and_a_run_from_before_the_option_resumes_in_float32(data, tmp_path):
    native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    cpu = torch.device("cpu")
    assert trainer_module.resolve_precision("auto", cpu, baseline=False) == ("bfloat16" if native else "float32")
    assert trainer_module.resolve_precision("auto", cpu, baseline=True) == "float32"
    assert trainer_module.resolve_precision("bfloat16", cpu, baseline=True) == "bfloat16"
    run = tmp_path / "old"
    trainer = Trainer(config(data, run, max_steps=2))
    trainer.run()
    assert json.loads((run / "config.json").read_text())["train"]["precision"] == trainer.config.precision != "auto"
    saved = torch.load(run / LAST, weights_only=True)
    del saved["config"]["precision"]  # as a run of the code before --precision wrote it
    torch.save(saved, run / LAST)
    assert Trainer(config(data, run, max_steps=4), resume=True).config.precision == "float32"
    with pytest.raises(CheckpointError, match="precision: 'float32' in the checkpoint, 'bfloat16' now"):
        Trainer(config(data, run, max_steps=4, precision="bfloat16"), resume=True)


def test_a_checkpoint_of_an_earlier_detector_is_refused_by_name(data, tmp_path):
    from kinet_manip.learn.inference import load_trained_model

    run = tmp_path / "old"
    Trainer(config(data, run, max_steps=2)).run()
    saved = torch.load(run / LAST, weights_only=True)
    saved["config"]["model"]["competition"] = True
    torch.save(saved, run / LAST)
    with pytest.raises(CheckpointError, match="model settings competition belong to an earlier keypoint detector"):
        load_trained_model(run / LAST, kinet_only=True)[0]
    del saved["config"]["model"]["competition"]
    saved["config"]["model"].update(pairs="consecutive", w_separation=0.0)  # removed options at their neutral values
    torch.save(saved, run / LAST)
    model = load_trained_model(run / LAST, kinet_only=True)[0]
    assert all(torch.equal(v, saved["model"][k]) for k, v in model.state_dict().items())
    saved["config"]["model"]["pairs"] = "first"
    torch.save(saved, run / LAST)
    with pytest.raises(CheckpointError, match="model settings pairs belong to an earlier keypoint detector"):
        load_trained_model(run / LAST, kinet_only=True)[0]


def _code(argv: list[str]) -> int:
    try:
        return train_main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.slow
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
    write_episode(CollectConfig(WorldConfig(cameras=("top",), image_size=64), pushes=5, seed=2), 0, big)
    write_episode(CollectConfig(WorldConfig(cameras=("top",), image_size=64), pushes=5, seed=2), 1, big)
    trained = tmp_path / "trained"
    shutil.copytree(data, tmp_path / "data_copy")
    assert (
        _code(["--data", str(data), "--out", str(trained), "--max-steps", "2", "--batch-size", "4", "--keypoints", "4"])
        == 0
    )
    capsys.readouterr()
    cases = [
        (["--data", str(empty), "--out", str(fresh)], "holds no episode files"),
        (["--data", str(other), "--out", str(fresh)], "holds no episode files"),
        (["--data", str(tmp_path / "missing"), "--out", str(fresh)], "is not a folder"),
        (["--data", str(data), "--out", str(fresh), "--resume"], "no checkpoint at"),
        (["--data", str(data), "--out", str(run)], "already holds a run"),
        (["--data", str(big), "--out", str(trained), "--resume", "--keypoints", "4"], "trained on 32 px frames"),
        (
            ["--data", str(data), "--out", str(trained), "--resume", "--keypoints", "5"],
            "keypoints: 4 in the checkpoint, 5 now",
        ),
        (["--data", str(data), "--out", str(fresh), "--epochs", "0"], "--epochs"),
        (["--data", str(data), "--out", str(fresh), "--model", "kinet-huge"], "--model"),
        (
            ["--data", str(data), "--out", str(fresh), "--map-size", "12"],
            "--map-size: map_size must be the image side over 2, 4 or 8 (for 64 px: 32, 16, 8), got 12",
        ),
        (["--data", str(data), "--out", str(fresh), "--negatives", "random"], "invalid choice: 'random'"),
        (
            ["--data", str(data), "--out", str(fresh), "--feature-channels", "7"],
            "feature_channels must be an even integer",
        ),
    ]
    for argv, expected in cases:
        code = _code(argv)
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert err.count("\n") == 1 and expected in err and "Traceback" not in err, (argv, err)
    assert not fresh.exists()
    junk = tmp_path / "junk"
    junk.mkdir()
    for i in range(2):
        (junk / f"episode_00000{i}.mcap").write_bytes(b"not an episode")
    assert _code(["--data", str(junk), "--out", str(fresh)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "episode_00000" in err and "NotMCAP" in err and "--skip-bad" in err, err
    with pytest.warns(UserWarning, match=r"skipping .*junk.*episode_00000\d\.mcap: NotMCAP"):
        assert _code(["--data", str(junk), "--out", str(fresh), "--skip-bad"]) == 2
    lines = capsys.readouterr().err.splitlines()  # pytest holds the warnings; what is left is the error, one line
    assert (
        lines[-1] == f"python -m kinet_manip.train: error: 1 episode files in {junk}: no usable transitions "
        "(1 episode files, 1 skipped, 0 usable with 0 executed pushes)"
    ), lines
    assert all(line.startswith("python -m kinet_manip.train: ") for line in lines) and "PosixPath" not in " ".join(
        lines
    )
    assert not fresh.exists()


def test_the_episode_split_is_seeded_and_never_splits_an_episode(data):
    files = sorted(data.glob("episode_*.mcap"))
    a = trainer_module.split_episodes(files, 0.34, seed=0)
    assert a == trainer_module.split_episodes(files, 0.34, seed=0)
    train, val = a
    assert len(val) == 1 and set(train) | set(val) == set(files) and not set(train) & set(val)


@pytest.mark.slow
def test_replay_shows_a_checkpoint_in_rerun(data, tmp_path, capsys):
    import subprocess
    import sys

    import numpy as np

    from kinet_manip.data.reader import open_episode
    from kinet_manip.learn.inference import load_trained_model, predict_episode
    from kinet_manip.replay import main as replay_main
    from kinet_manip.viz.rerun_readback import Readback

    run = tmp_path / "run"
    Trainer(config(data, run, max_steps=3)).run()
    episode = sorted(data.glob("episode_*.mcap"))[0]
    ep = open_episode(episode)
    pred = predict_episode(load_trained_model(run, kinet_only=True)[0], ep)
    t = int(ep.pushes.executed.sum())
    assert (
        pred.keypoints.shape == (t + 1, 4, 2)
        and pred.predicted.shape == (t, 4, 2)
        and pred.edge_prob.shape == (t, 4, 4)
    )
    assert pred.reconstructed.shape == (t + 1, 32, 32, 3) and pred.predicted_frames.dtype == np.uint8

    out = tmp_path / "model.rrd"
    assert replay_main([str(episode), "--checkpoint", str(run), "--rerun", str(out)]) == 0
    verify = subprocess.run(
        [str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(out)],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert verify.returncode == 0, verify.stderr
    positions = Readback(out).column("push", "/episode_0/world/camera/top/image/keypoints", "Points2D:positions")
    assert len(positions) == t + 1
    np.testing.assert_allclose(np.array(positions[1]), pred.keypoints[1] + 0.5, atol=1e-4)  # rerun's pixel centres

    capsys.readouterr()
    assert replay_main([str(episode), "--checkpoint", str(tmp_path / "nothing"), "--rerun", str(out)]) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    assert replay_main([str(episode), "--checkpoint", str(run)]) == 2
    assert "--rerun" in capsys.readouterr().err


@pytest.mark.slow
def test_two_gloo_processes_match_one_process_on_the_same_global_batch(data, tmp_path):
    """torchrun with 2 CPU processes (gloo) and batch 4 follows a single process with batch 4: every
    step's losses within 1e-4; stopped after 3 steps and resumed to 5, it repeats its uninterrupted
    run exactly. kinet-deterministic with w_ctr 0 and w_rollout 0: no edge sampling, and neither
    InfoNCE nor L_rollout, whose negatives and successors come from each process's share. In float32:
    bfloat16's rounding depends on how the batch is split (4e-4 relative at step 2)."""
    import subprocess
    import sys

    common = [
        "--data",
        str(data),
        "--model",
        "kinet-deterministic",
        "--w-ctr",
        "0",
        "--w-rollout",
        "0",
        "--max-steps",
        "5",
        "--batch-size",
        "4",
        "--window",
        "2",
        "--val-fraction",
        "0.34",
        "--threads",
        "1",
        "--checkpoint-every",
        "2",
        "--precision",
        "float32",
    ]
    assert train_main([*common, "--out", str(tmp_path / "one")]) == 0  # the single process, in this one
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
    torchrun = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "kinet_manip.train",
    ]
    for out, steps, extra in (("two", "5", []), ("resumed", "3", []), ("resumed", "5", ["--resume"])):
        argv = [*common, "--out", str(tmp_path / out), "--max-steps", steps, *extra]  # the last --max-steps wins
        run = subprocess.run([*torchrun, *argv], capture_output=True, text=True, env=env, timeout=300)
        assert run.returncode == 0, run.stderr
        assert "effective batch 4, 2 processes x 2 samples" in run.stdout
    rows = {
        name: [json.loads(line) for line in (tmp_path / name / METRICS).read_text().splitlines()]
        for name in ("one", "two", "resumed")
    }
    train = {k: [r for r in v if r["split"] == "train"] for k, v in rows.items()}
    assert [r["step"] for r in train["one"]] == [r["step"] for r in train["two"]] == [1, 2, 3, 4, 5]
    for a, b in zip(train["one"], train["two"]):
        for key in ("total", "rec", "fwd"):
            assert b[key] == pytest.approx(a[key], rel=1e-4, abs=1e-7), (a["step"], key)
    assert load_checkpoint(tmp_path / "two" / LAST)["step"] == 5
    val = [r for r in rows["two"] if r["split"] == "val"]
    assert val and val[-1]["step"] == 5  # validation and metrics written once, by process 0
    keys = ("step", "total", "rec", "fwd")
    assert [tuple(r[k] for k in keys) for r in train["resumed"]] == [tuple(r[k] for k in keys) for r in train["two"]]


def test_batches_are_runs_of_consecutive_pushes_of_one_episode():
    lengths = [5, 30, 7, 2]
    a = trainer_module.epoch_order(lengths, seed=3, epoch=1, batch_size=8, window=4)
    assert a == trainer_module.epoch_order(lengths, seed=3, epoch=1, batch_size=8, window=4)
    assert a != trainer_module.epoch_order(lengths, seed=3, epoch=2, batch_size=8, window=4)
    starts = np.cumsum([0, *lengths])
    episode_of = np.repeat(np.arange(len(lengths)), lengths)
    runs = [run for batch in a for run in (batch[:4], batch[4:])]
    assert len(a) == (1 + 7 + 1) // 2 and all(len(b) == 8 for b in a)  # 9 runs of 4, the last one left over
    for run in runs:
        assert len(set(episode_of[run])) == 1 and np.all(np.diff(run) == 1)
    flat = [i for b in a for i in b]
    assert len(set(flat)) == len(flat) and not set(flat) & set(range(starts[3], starts[4]))  # too short for a run
    plain = trainer_module.epoch_order(lengths, seed=3, epoch=1, batch_size=8, window=1)
    flat = [i for b in plain for i in b]
    assert len(plain) == sum(lengths) // 8 and len(set(flat)) == len(flat) and set(flat) <= set(range(sum(lengths)))


@pytest.mark.slow
def test_a_run_from_before_selection_by_score_moves_best_pt_on_its_first_validation(data, tmp_path):
    run = tmp_path / "old"
    Trainer(config(data, run, epochs=1)).run()
    old = load_checkpoint(run / LAST)
    del old["best_score"]
    old["best_coverage"] = 0.9  # what such a run recorded: a coverage in [0, 1], which beats every -L_rec
    torch.save(old, run / LAST)
    steps = Trainer(config(data, run, epochs=2), resume=True)
    assert steps.state.best_score == -math.inf
    steps.run()
    assert load_checkpoint(run / "best.pt")["step"] == 2 * steps.steps_per_epoch


def test_kinet_trains_on_images_and_pushes_alone(data, tmp_path, monkeypatch):
    seen: list[set] = []
    real_batch = Trainer._batch

    def batch(self, items):
        out = real_batch(self, items)
        seen.append(set(out))
        return out

    monkeypatch.setattr(Trainer, "_batch", batch)
    Trainer(config(data, tmp_path / "kinet", max_steps=2)).run()
    assert seen and all(keys == {"It", "It1", "u", "episode", "t"} for keys in seen)
    seen.clear()
    Trainer(config(data, tmp_path / "in", model=BaselineConfig(model="in"), max_steps=2)).run()
    assert seen and all("state_t" in keys for keys in seen)  # the check can fail: a state model's batches hold states
