"""The seed sweep: one row per seed, the median and the worst computed from them, a rerun that scores
again without retraining, and one-line answers to bad input."""

from __future__ import annotations

import json
import math
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from kinet_manip.data.dataset import PushTransitions
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.validation import validate_model
from kinet_manip.sweep import COLUMNS, DRAWING, cell, parse_seeds
from kinet_manip.sweep import main as sweep_main

REPO = Path(__file__).resolve().parents[1]
TINY_FLAGS = ["--keypoints", "4", "--feature-channels", "8", "--map-size", "8", "--batch-size", "4"]


@pytest.fixture(autouse=True)
def one_thread():
    """Scoring runs in this process: on one thread, as the seeds train."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _code(argv: list[str]) -> int:
    try:
        return sweep_main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-12, abs=1e-12)


@pytest.mark.slow
def test_two_seeds_give_a_row_each_their_median_and_worst_and_a_rerun_only_scores(blocks32, tmp_path, capsys):
    argv = [
        *("--data", str(blocks32), "--test", str(blocks32), "--seeds", "0-1", "--parallel", "1", "--minutes", "1"),
        *("--name", "tiny", "--out", str(tmp_path), "--", *TINY_FLAGS, "--max-steps", "2"),
    ]
    assert _code(argv) == 0
    folder = tmp_path / "tiny"
    record = json.loads((folder / "sweep.json").read_text())
    assert list(record) == ["0", "1", "median", "worst"]
    seeds = {s: record[str(s)] for s in (0, 1)}
    test = PushTransitions(blocks32, camera="top", with_states=True)
    for s, row in seeds.items():
        run = folder / f"seed{s}"
        assert load_checkpoint(run / "last.pt")["config"]["seed"] == s
        assert row["steps"] == 2 and 0 < row["minutes"] < 1
        expected = validate_model(load_trained_model(run / "last.pt")[0], test)  # last.pt on every test transition
        for key in ("coverage", "on_object", "position_error_mm", "nothing_moves_mm", "kp_forward_px", *DRAWING):
            assert _same(row[key], expected[key]), (s, key)
        assert _same(row["gain"], 1 - expected["position_error_mm"] / expected["nothing_moves_mm"])
    assert seeds[0]["kp_forward_px"] != seeds[1]["kp_forward_px"]  # two seeds, two models
    for key, _, better in COLUMNS:
        values = [row[key] for row in seeds.values() if not math.isnan(row[key])]
        assert _same(record["median"][key], statistics.median(values) if values else math.nan), key
        worst = (min(values) if better == "high" else max(values)) if values else math.nan
        assert _same(record["worst"][key], worst), key
    assert record["worst"]["position_error_mm"] == max(r["position_error_mm"] for r in seeds.values())
    assert record["worst"]["on_object"] == min(r["on_object"] for r in seeds.values())

    text = (folder / "sweep.md").read_text()
    assert text == capsys.readouterr().out.rstrip("\n") + "\n"
    head, table = text.split("\n\n")
    assert head.startswith("tiny: 1 min of one thread per seed") and f"on 15 transitions of {blocks32}" in head
    lines = table.splitlines()
    assert len(lines) == 2 + 4
    for line, name in zip(lines[2:], ("0", "1", "**median**", "**worst**")):
        cells = [c.strip() for c in line.strip("|").split("|")]
        source = record[name.strip("*")]
        assert cells == [name, *(cell(key, source[key]) for key, _, _ in COLUMNS)], line

    logs = {s: (folder / f"seed{s}.log").read_text() for s in (0, 1)}
    scored = (folder / "sweep.json").read_text()
    stamps = {s: (folder / f"seed{s}" / "last.pt").stat().st_mtime_ns for s in (0, 1)}
    assert _code(argv) == 0  # scores again, trains nothing
    assert {s: (folder / f"seed{s}" / "last.pt").stat().st_mtime_ns for s in (0, 1)} == stamps
    assert {s: (folder / f"seed{s}.log").read_text() for s in (0, 1)} == logs
    assert (folder / "sweep.json").read_text() == scored  # the same numbers


@pytest.mark.slow
def test_a_seed_whose_training_fails_is_named_with_its_log(blocks32, tmp_path, capsys):
    argv = ["--data", str(blocks32), "--test", str(blocks32), "--seeds", "3", "--out", str(tmp_path)]
    assert _code([*argv, "--", *TINY_FLAGS, "--batch-size", "32"]) == 1  # train refuses it once it counts the data
    err = capsys.readouterr().err
    log = tmp_path / "defaults" / "seed3.log"
    assert err.count("\n") == 1 and "Traceback" not in err, err
    head = (
        "python -m kinet_manip.sweep: error: seed 3: training exited with code 2 (python -m kinet_manip.train: error:"
    )
    assert err.startswith(head) and "fewer than one batch of 32" in err, err
    assert err.rstrip().endswith(f"; log: {log}") and "fewer than one batch of 32" in log.read_text()
    assert not (tmp_path / "defaults" / "sweep.json").exists()


@pytest.mark.slow
def test_sigterm_stops_the_running_seed_which_saves_its_last_pt_and_starts_no_other(blocks32, tmp_path):
    folder = tmp_path / "stopped"
    args = [
        *("--data", str(blocks32), "--test", str(blocks32), "--seeds", "0-1", "--parallel", "1", "--minutes", "5"),
        *("--name", "stopped", "--out", str(tmp_path), "--", *TINY_FLAGS),
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.sweep", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    log, deadline = folder / "seed0.log", time.monotonic() + 120
    while not (log.exists() and "training kinet" in log.read_text()):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert lines[-2] == f"interrupted; the seeds' runs in {folder} are kept. Continue with:", err
    assert lines[-1].endswith(f" -m kinet_manip.sweep {shlex.join(args)}"), err
    assert (folder / "seed0" / "last.pt").is_file() and not (folder / "seed0" / "curves.png").exists()
    assert "interrupted at step" in log.read_text() and not (folder / "sweep.json").exists()
    assert not (folder / "seed1").exists() and not (folder / "seed1.log").exists()  # no seed starts after it


def test_seeds_are_ranges_and_lists():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,3, 5-6,3") == [0, 3, 5, 6]


def test_bad_input_exits_2_with_one_line_before_anything_trains(blocks32, tmp_path, capsys):
    base = ["--data", str(blocks32), "--test", str(blocks32), "--out", str(tmp_path)]
    cases = [
        (["--data", str(blocks32), "--test", str(tmp_path / "missing"), "--out", str(tmp_path)], "--test "),
        (["--data", str(tmp_path / "missing"), "--test", str(blocks32), "--out", str(tmp_path)], "--data "),
        ([*base, "--seeds", "a-b"], "--seeds: expected e.g. 0-4"),
        ([*base, "--seeds", "4-1"], "--seeds: '4-1'"),
        ([*base, "--minutes", "0"], "--minutes"),
        ([*base, "--parallel", "0"], "--parallel"),
        ([*base, "--bogus"], "unrecognized arguments: --bogus"),
        ([*base, "--", "--bogus"], "unrecognized arguments: --bogus"),
        ([*base, "--", "--epochs", "0"], "after --: --epochs: epochs"),
        ([*base, "--", "--lr", "2"], "after --: --lr: lr"),
    ]
    for argv, expected in cases:
        code = _code(argv)
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        assert err.count("\n") == 1 and expected in err and "Traceback" not in err, (argv, err)
    assert not (tmp_path / "defaults").exists()
