"""Training under the faults a lab meets: a non-finite step, a scheduler's SIGTERM, a resume with no
other option, a bad file among the episodes."""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from kinet_manip.errors import NonFiniteTraining
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.config import TrainConfig
from kinet_manip.learn.trainer import BEST, LAST, METRICS, NON_FINITE_LIMIT, Trainer
from kinet_manip.model.config import KINetConfig
from kinet_manip.train import main as train_main

pytestmark = pytest.mark.slow  # trains, or starts training processes

REPO = Path(__file__).resolve().parents[2]
TINY = KINetConfig(keypoints=4, feature_channels=8, map_size=8, node_dim=16, hidden=32)
TINY_FLAGS = ["--keypoints", "4", "--feature-channels", "8", "--map-size", "8", "--batch-size", "4"]


def config(data: Path, out: Path, **kw) -> TrainConfig:
    return TrainConfig(
        data=data, out=out, model=TINY, batch_size=4, checkpoint_every=2, val_fraction=0.34, device="cpu", **kw
    )


def finite(path: Path) -> bool:
    return all(bool(torch.isfinite(v).all()) for v in load_checkpoint(path)["model"].values())


def poison(trainer: Trainer, steps: set[int]) -> None:
    """The loss of the batches at `steps` (0-based) turned NaN, as a bad batch or an overflow would."""
    real = trainer.step_module

    def step(batch):
        losses, extras = real(batch)
        if trainer.state.step in steps:
            losses = {**losses, "total": losses["total"] * math.nan}
        return losses, extras

    trainer.step_module = step


def _code(argv: list[str]) -> int:
    try:
        return train_main(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_a_nan_in_one_batch_is_skipped_and_the_checkpoints_stay_finite(blocks32, tmp_path):
    trainer = Trainer(config(blocks32, tmp_path / "run", max_steps=6))
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    poison(trainer, {0})
    trainer.run()
    rows = [json.loads(line) for line in (tmp_path / "run" / METRICS).read_text().splitlines()]
    train = [r for r in rows if r["split"] == "train"]
    assert [r["step"] for r in train] == list(range(1, 7)) and [r["skipped"] for r in train] == [1, 0, 0, 0, 0, 0]
    assert math.isnan(train[0]["total"]) and all(math.isfinite(r["total"]) for r in train[1:])
    assert finite(tmp_path / "run" / LAST) and finite(tmp_path / "run" / BEST)
    assert load_checkpoint(tmp_path / "run" / LAST)["step"] == 6
    after = trainer.model.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)  # the finite steps were applied


def test_non_finite_steps_in_a_row_stop_the_run_with_one_line_and_finite_checkpoints(blocks32, tmp_path):
    run = tmp_path / "run"
    trainer = Trainer(config(blocks32, run, max_steps=20))
    poison(trainer, set(range(4, 20)))
    with pytest.raises(NonFiniteTraining, match=rf"step {4 + NON_FINITE_LIMIT}: .* {NON_FINITE_LIMIT} steps in a row"):
        trainer.run()
    saved = load_checkpoint(run / LAST)
    assert 4 <= saved["step"] < 4 + NON_FINITE_LIMIT and finite(run / LAST)  # no bad step was applied
    assert all(torch.equal(v, trainer.model.state_dict()[k]) for k, v in saved["model"].items())
    with torch.no_grad():
        next(iter(trainer.model.parameters())).fill_(math.nan)
    with pytest.raises(NonFiniteTraining, match="weights are not finite"):
        trainer.save()
    assert load_checkpoint(run / LAST)["step"] == saved["step"] and finite(run / LAST)


def test_resume_with_out_alone_continues_the_run_and_a_differing_option_is_refused(blocks32, tmp_path, capsys):
    run = tmp_path / "run"
    first = [
        "--data",
        str(blocks32),
        "--out",
        str(run),
        "--max-steps",
        "2",
        "--lr",
        "0.002",
        "--seed",
        "3",
        *TINY_FLAGS,
    ]
    assert _code([*first, *TINY_FLAGS]) == 0
    assert _code(["--out", str(run), "--resume", "--max-steps", "4"]) == 0
    saved = load_checkpoint(run / LAST)
    assert saved["step"] == 4
    assert (
        saved["config"]["lr"] == 0.002 and saved["config"]["seed"] == 3 and saved["config"]["model"]["keypoints"] == 4
    )
    capsys.readouterr()
    for argv, expected in [
        (["--out", str(run), "--resume", "--lr", "0.01"], "lr: 0.002 in the checkpoint, 0.01 now"),
        (["--out", str(run), "--resume", "--model", "forw"], "--model forw: the run in --out"),
        (
            ["--out", str(run), "--resume", "--w-feature", "2"],
            "w_feature is a setting of --model forw, forwinv, in, visin",
        ),
        (["--out", str(tmp_path / "none"), "--resume"], "no checkpoint at"),
    ]:
        assert _code(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err and "Traceback" not in err, (argv, err)
    assert load_checkpoint(run / LAST)["step"] == 4


def test_a_bad_episode_file_is_named_and_refused_unless_skipped(blocks32, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(blocks32, data)
    bad = sorted(data.glob("episode_*.mcap"))[1]
    bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])  # a copy cut short
    out = tmp_path / "run"
    argv = ["--data", str(data), "--out", str(out), "--max-steps", "1", "--val-fraction", "0.01", *TINY_FLAGS]
    assert _code(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{bad}: TruncatedEpisode" in err and "--skip-bad" in err, err
    assert not out.exists()
    with pytest.warns(UserWarning, match=rf"skipping {bad}"):
        assert _code([*argv, "--skip-bad"]) == 0
    assert "skipped 1 bad episode files (--skip-bad)" in capsys.readouterr().out
    assert load_checkpoint(out / LAST)["step"] == 1


def test_sigterm_saves_the_step_reached_and_resume_alone_continues(blocks32, tmp_path):
    run = tmp_path / "run"
    argv = ["--data", str(blocks32), "--out", str(run), "--max-steps", "100000", "--checkpoint-every", "100000"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.train", *argv, *TINY_FLAGS, "--threads", "1"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not (run / METRICS).exists() or len((run / METRICS).read_text().splitlines()) < 5:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "no steps"
        time.sleep(0.05)
    reached = max(json.loads(line)["step"] for line in (run / METRICS).read_text().splitlines())
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    step = load_checkpoint(run / LAST)["step"]
    assert step >= reached  # the step the run last logged before the signal, or later
    command = err.strip().splitlines()[-1].split()
    assert command == ["python", "-m", "kinet_manip.train", "--out", str(run), "--resume"], err
    assert _code(["--out", str(run), "--resume", "--max-steps", str(step + 2)]) == 0
    assert load_checkpoint(run / LAST)["step"] == step + 2


def test_sigterm_to_torchrun_stops_every_process_at_one_step_and_saves_it(blocks32, tmp_path):
    """torchrun passes SIGTERM to its processes; they stop together at the next step (not inside a
    collective, where one would wait for the other for ever), process 0 saves last.pt there and says so
    once."""
    import os

    run = tmp_path / "run"
    argv = ["--data", str(blocks32), "--out", str(run), "--max-steps", "100000", "--checkpoint-every", "100000"]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "kinet_manip.train",
            *argv,
            *TINY_FLAGS,
            "--window",
            "2",
            "--threads",
            "1",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    deadline = time.monotonic() + 180
    while not (run / METRICS).exists() or (run / METRICS).read_text().count('"train"') < 5:
        assert proc.poll() is None and time.monotonic() < deadline, "no steps"
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=90)
    reached = max(json.loads(line)["step"] for line in (run / METRICS).read_text().splitlines())
    assert load_checkpoint(run / LAST)["step"] == reached, err
    assert err.count("interrupted at step") == 1, err
    assert f"python -m kinet_manip.train --out {run} --resume" in err
