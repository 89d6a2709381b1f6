"""The one-command blocks model (`make model`): collect, train for a fixed time, export, with timings."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import REPO

from kinet_manip.learn.inference import load_trained_model


def _run(*args: str):
    return subprocess.run(
        [sys.executable, "-m", "kinet_manip.recipe", *args], cwd=REPO, capture_output=True, text=True, timeout=300
    )


@pytest.mark.slow
def test_the_recipe_collects_trains_for_its_minutes_and_exports_a_model_that_loads(tmp_path):
    out = tmp_path / "model"
    proc = _run("--episodes", "3", "--minutes", "0.1", "--workers", "2", "--threads", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert len(list((out / "data").glob("episode_*.mcap"))) == 3
    train = json.loads((out / "run" / "config.json").read_text())["train"]
    assert train["model"]["keypoints"] == 10 and train["time_limit_min"] == 0.1 and train["seed"] == 0
    model = load_trained_model(out / "kinet-blocks.pt", kinet_only=True)[0]
    assert model.config.keypoints == 10
    last = proc.stdout.strip().splitlines()
    assert (
        "collection" in last[-2]
        and "training" in last[-2]
        and "export" in last[-2]
        and str(out / "kinet-blocks.pt") in last[-2]
    )
    assert f"--checkpoint {out / 'kinet-blocks.pt'}" in last[-1]


def test_recipe_bad_input_is_one_line_and_exit_2(tmp_path):
    for args, message in (
        (("--minutes", "0"), "--minutes must be above 0, got 0.0"),
        (("--episodes", "0"), "--episodes must be at least 1, got 0"),
    ):
        proc = _run(*args, "--out", str(tmp_path / "x"))
        assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and message in proc.stderr, proc.stderr
        assert not (tmp_path / "x").exists()
    (tmp_path / "x").mkdir()
    proc = _run("--out", str(tmp_path / "x"))
    assert proc.returncode == 2 and "exists; the recipe writes a new folder" in proc.stderr
