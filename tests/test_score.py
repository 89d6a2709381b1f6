"""Scoring a run's checkpoints: the numbers of validate_model on the same episodes, the rollout and
keypoint tables, and one-line answers to bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from kinet_manip.data.dataset import PushTransitions
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.learn.config import TrainConfig
from kinet_manip.learn.inference import load_trained_model
from kinet_manip.learn.trainer import Trainer
from kinet_manip.learn.validation import position_gain, validate_model
from kinet_manip.model.config import KINetConfig
from kinet_manip.score import KEYS, placement
from kinet_manip.score import main as score_main

pytestmark = pytest.mark.slow  # trains a run first

TINY = KINetConfig(keypoints=4, feature_channels=8, map_size=8, node_dim=16, hidden=32)


@pytest.fixture(scope="module")
def run(blocks32, tmp_path_factory) -> Path:
    """A tiny KINet run on blocks32 with one held-out episode, best.pt at step 2 and last.pt at step 4."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("score") / "run"
    config = TrainConfig(
        data=blocks32, out=out, model=TINY, batch_size=4, max_steps=4, checkpoint_every=2, val_fraction=0.34
    )
    Trainer(config).run()
    yield out
    torch.set_num_threads(threads)


def _code(argv: list[str]) -> int:
    try:
        return score_main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _rows(out: str, columns: int) -> dict[str, list[str]]:
    """The body rows of the markdown tables in `out` with `columns` cells, by their first two cells."""
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) == columns and not set(cells[0]) <= {"-"} and cells[0] != "checkpoint":
            rows[" ".join(cells[:2])] = cells
    return rows


def test_the_scores_are_validate_models_on_the_held_out_or_the_test_episodes(run, blocks32, capsys):
    steps = {name: load_checkpoint(run / name)["step"] for name in ("best.pt", "last.pt")}
    assert steps["last.pt"] == 4 and steps["best.pt"] in (2, 4)
    held_out = [blocks32 / name for name in json.loads((run / "config.json").read_text())["val_episodes"]]
    everything = sorted(blocks32.glob("episode_*.mcap"))
    assert len(held_out) == 1 and len(everything) == 3
    for option, files, what in (
        ("--data", held_out, "held-out episodes"),
        ("--test", everything, f"every episode of {blocks32}"),
    ):
        assert _code(["--run", str(run), option, str(blocks32)]) == 0
        out = capsys.readouterr().out
        data = PushTransitions(files, camera="top", with_states=True)
        assert out.splitlines()[0] == f"{run}: {len(files)} {what}, {len(data)} transitions"
        assert len(data) == 5 * len(files)
        scores = _rows(out, 3 + len(KEYS))
        assert sorted(scores) == [f"best.pt {steps['best.pt']}", "last.pt 4"], out
        for name, step in steps.items():
            row = validate_model(load_trained_model(run / name)[0], data)
            expected = [*(f"{row[k]:.3g}" for k in KEYS), f"{position_gain(row) * 100:.0f}% lower"]
            assert scores[f"{name} {step}"][2:] == expected, (option, name)
        rollouts = _rows(out, 5)
        starts = {h: (5 - h + 1) * len(files) for h in (1, 2, 3, 5)}  # every start t <= 5 - h of each episode
        for name in steps:
            assert [rollouts[f"{name} {h}"][4] for h in starts] == [str(n) for n in starts.values()], out
    assert _code(["--run", str(run / "last.pt"), "--data", str(blocks32)]) == 0  # a .pt file: that one alone
    assert sorted(_rows(capsys.readouterr().out, 3 + len(KEYS))) == ["last.pt 4"]


def test_keypoints_tell_where_each_keypoint_sits(run, blocks32, capsys):
    assert _code(["--run", str(run / "last.pt"), "--test", str(blocks32), "--keypoints"]) == 0
    out = capsys.readouterr().out
    data = PushTransitions(blocks32, camera="top", with_states=True)
    model = load_trained_model(run / "last.pt")[0]
    row = validate_model(model, data)
    assert f"last.pt: keypoints on object {row['on_object']:.3f} of {len(data)} frames" in out  # learn.metrics' share
    found = placement(model, data)
    d = found["distance_px"]
    assert d.shape == (len(data), 4) and found["peak"].shape == (len(data), 4)
    assert np.mean(d <= 3.0) == pytest.approx(row["on_object"])
    per_keypoint = {k: cells for k, cells in _rows(out, 5).items() if cells[0].isdigit()}  # not the rollouts'
    assert sorted(int(cells[0]) for cells in per_keypoint.values()) == [0, 1, 2, 3]
    shares = [float(cells[1]) for cells in per_keypoint.values()]
    assert shares == sorted(shares, reverse=True)  # most often on an object first
    for cells in per_keypoint.values():
        k = int(cells[0])
        assert cells[1:] == [
            f"{np.mean(d[:, k] <= 3.0):.2f}",
            f"{np.median(d[:, k]):.1f}",
            f"{np.percentile(d[:, k], 90):.1f}",
            f"{found['peak'][:, k].mean():.3f}",
        ]
    per_object = found["per_object"]
    assert per_object.shape == (len(data), 3) and np.all(np.diff(per_object, axis=1) <= 0)
    bare, moved = found["moved_bare"]
    assert 0 <= bare <= moved <= 3 * len(data)
    assert f"carry no keypoint: {bare} of {moved} " in out


def test_bad_input_exits_2_with_one_line(run, blocks32, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    no_config = tmp_path / "no_config"
    no_config.mkdir()
    shutil.copy(run / "last.pt", no_config / "last.pt")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "episode_000000.mcap").write_bytes(b"not an episode")
    cases = [
        (["--run", str(tmp_path / "missing"), "--test", str(blocks32)], "--run"),
        (["--run", str(run), "--test", str(tmp_path / "missing")], "--test"),
        (["--run", str(run), "--test", str(empty)], "holds no episode files"),
        (["--run", str(run), "--test", str(junk)], "NotMCAP"),
        (["--run", str(run), "--data", str(empty)], f"--data {empty} lacks 1 of the 1 episodes"),
        (["--run", str(run), "--data", str(tmp_path / "missing")], "--data"),
        (["--run", str(empty), "--test", str(blocks32)], "no checkpoint at"),
        (["--run", str(blocks32), "--test", str(blocks32)], "is a dataset folder, not a training run"),
        (["--run", str(no_config), "--test", str(blocks32)], "no config.json"),
        (["--run", str(run), "--data", str(blocks32), "--test", str(blocks32)], "not allowed with argument --data"),
        (["--run", str(run)], "one of the arguments --data --test is required"),
    ]
    for argv, expected in cases:
        code = _code(argv)
        captured = capsys.readouterr()
        assert code == 2, (argv, captured.err)
        err = captured.err
        assert err.count("\n") == 1 and expected in err and "Traceback" not in err, (argv, err)
        assert err.startswith("python -m kinet_manip.score: error: ") and captured.out == "", (argv, captured.out)


def test_an_exported_model_scores_on_a_test_collection_in_its_own_camera(run, blocks32, tmp_path, capsys):
    from kinet_manip.export import export_model

    model = export_model(run, tmp_path / "models" / "kinet.pt")  # outside any run folder, as assets/models
    assert _code(["--run", str(model), "--test", str(blocks32)]) == 0
    scores = _rows(capsys.readouterr().out, 3 + len(KEYS))
    step = load_checkpoint(model)["step"]
    data = PushTransitions(sorted(blocks32.glob("episode_*.mcap")), camera="top", with_states=True)
    row = validate_model(load_trained_model(model)[0], data)
    assert scores[f"kinet.pt {step}"][2:] == [
        *(f"{row[k]:.3g}" for k in KEYS),
        f"{position_gain(row) * 100:.0f}% lower",
    ]
    assert _code(["--run", str(model), "--data", str(blocks32)]) == 2  # its run's held-out episodes are unknown
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scores on --test only" in err
