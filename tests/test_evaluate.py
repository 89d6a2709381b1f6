"""python -m kinet_manip.evaluate at tiny scale: every table and figure, finite numbers, reuse on rerun,
and clear refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from kinet_manip.evaluate import main as evaluate_main
from kinet_manip.experiments.tables import EXPERIMENTS, TABLE1_MODELS, mean_std

pytestmark = pytest.mark.slow  # simulates, trains or starts processes for more than a few seconds


def _code(argv: list[str]) -> int:
    try:
        return evaluate_main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _numbers(value) -> list[float]:
    if isinstance(value, dict):
        return [x for v in value.values() for x in _numbers(v)]
    if isinstance(value, list):
        return [x for v in value for x in _numbers(v)]
    return [float(value)] if isinstance(value, (int, float)) and not isinstance(value, bool) else []


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory, ycb_root) -> Path:
    out = tmp_path_factory.mktemp("evaluate") / "tiny"
    assert _code(["--scale", "tiny", "--out", str(out), "--ycb-root", str(ycb_root)]) == 0
    return out


def test_tiny_scale_writes_every_table_and_figure_with_finite_numbers(evaluation):
    for name in EXPERIMENTS:
        result = json.loads((evaluation / f"{name}.json").read_text())
        assert result["experiment"] == name and result["scale"] == "tiny" and result["seconds"] > 0
        numbers = _numbers(result)
        assert numbers and all(math.isfinite(x) for x in numbers), name
        assert (evaluation / f"{name}.md").read_text().count("|") > 10
    for name in ("figure3a", "figure3b", "figure6"):
        assert (evaluation / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table1 = json.loads((evaluation / "table1.json").read_text())
    for model in TABLE1_MODELS:
        for view in ("top", "angled"):
            cell = table1["rows"][model][view]
            assert len(cell["per_seed_mm"]) == 2 and all(math.isfinite(v) for v in cell["per_seed_mm"])
            assert cell["mean_mm"] == pytest.approx(sum(cell["per_seed_mm"]) / 2)
    table2 = json.loads((evaluation / "table2.json").read_text())
    assert set(table2["cells"]["angled"]["forw"]["ood"]) == {"1", "2"}
    assert "| objects | start train | start ood | kinet train |" in (evaluation / "table2.md").read_text()
    figure6 = json.loads((evaluation / "figure6.json").read_text())["lines"]
    assert set(figure6) == {f"{m}, {n}" for m in ("kinet", "vcdn") for n in ("1 object", "2 objects")}
    results = (evaluation / "results.md").read_text()
    assert all(f"![{n}]({n}.png)" in results for n in ("figure3a", "figure3b", "figure6")) and "Table 1" in results


def test_a_rerun_reuses_every_part(evaluation, ycb_root, capsys):
    before = {p: p.stat().st_mtime_ns for p in evaluation.rglob("*.pt")}
    seconds = {n: json.loads((evaluation / f"{n}.json").read_text())["seconds"] for n in ("table1", "figure3b")}
    assert _code(["--scale", "tiny", "--out", str(evaluation), "--ycb-root", str(ycb_root), "--only", "table1,figure3b"]) == 0
    out = capsys.readouterr().out
    assert "training" not in out and "collecting" not in out and "MPC" not in out
    assert {p: p.stat().st_mtime_ns for p in evaluation.rglob("*.pt")} == before
    # the compute a table states still counts the datasets behind its reused runs
    assert {n: json.loads((evaluation / f"{n}.json").read_text())["seconds"] for n in seconds} == seconds


def test_mean_and_sample_std_skip_missing_values():
    assert mean_std([1.0, 3.0, None, math.nan]) == (2.0, pytest.approx(math.sqrt(2.0)))
    assert mean_std([5.0]) == (5.0, 0.0)
    assert all(math.isnan(v) for v in mean_std([]))


@pytest.mark.parametrize(("argv", "needle"), [
    (["--only", "table9"], "--only must name experiments"),
    (["--scale", "huge"], "--scale"),
    (["--threads", "0"], "--threads"),
])
def test_bad_input_exits_2_with_one_line(argv, needle, tmp_path, capsys):
    out = tmp_path / "eval"
    assert _code([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert not out.exists()


def test_a_folder_of_another_scale_or_a_file_is_refused(evaluation, tmp_path, capsys):
    file = tmp_path / "file"
    file.write_text("x")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    for out, needle in ((evaluation, "at other settings (name: 'tiny' there, 'small' now"), (file, "is a file"),
                        (foreign, "not an evaluation folder")):
        assert _code(["--scale", "small", "--out", str(out), "--only", "table1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
