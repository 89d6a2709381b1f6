"""The generalisation suite: its conditions, the shipped model each plans with, one table and one figure."""

from __future__ import annotations

import json

import pytest

from kinet_manip.errors import CheckpointError
from kinet_manip.export import SHIPPED, SHIPPED_MODELS, shipped_for
from kinet_manip.plan import main as plan_main
from kinet_manip.planning.suite import CONDITIONS, condition_row, markdown


def test_every_condition_names_a_kind_of_scene_with_a_shipped_model_slot():
    names = [c.name for c in CONDITIONS]
    assert len(names) == len(set(names))
    for c in CONDITIONS:
        assert c.model_kind() in SHIPPED_MODELS, c.name
        assert c.steps == (80 if c.world.get("objects", 3) >= 4 else 40), c.name


def test_the_fitting_shipped_model_is_picked_and_an_absent_one_falls_back_to_blocks_with_the_same_camera():
    path, fits = shipped_for("blocks", "fixed", "top")
    assert path == SHIPPED and fits
    for arena, background, camera in SHIPPED_MODELS:
        try:
            path, fits = shipped_for(arena, background, camera)
        except CheckpointError as exc:
            assert camera != "top" and camera in str(exc)
            continue
        assert path.is_file() and (fits or (path == SHIPPED and camera == "top"))


def test_a_condition_row_reports_each_planner_and_the_share_of_the_oracle():
    def run(curves, success):
        return {
            "planners": {
                p: {
                    "per_episode": [
                        {"mean_distance_mm": c, "success": s, "touched": []} for c, s in zip(curves[p], success[p])
                    ]
                }
                for p in curves
            }
        }

    runs = [
        run({"graphmpc": [[100, 40, 20]], "oracle": [[100, 50, 10]]}, {"graphmpc": [False], "oracle": [True]}),
        run({"graphmpc": [[100, 30, 20]], "oracle": [[100, 20, 10]]}, {"graphmpc": [True], "oracle": [True]}),
    ]
    row = condition_row("blocks-3", "3 blocks", runs, "kinet-blocks.pt", True)
    g, o = row["planners"]["graphmpc"], row["planners"]["oracle"]
    assert g["closer"] == pytest.approx(0.8) and o["closer"] == pytest.approx(0.9)
    assert (g["solved"], o["solved"], g["episodes"]) == (1, 2, 2)
    assert row["oracle_cut"] == pytest.approx(0.8 / 0.9, abs=1e-3)
    assert "| 0.889 (met the target 0.8) |" in markdown([row], {})
    assert "| 90% closer, 2 / 2 | 0.889" in markdown([row], {})  # the oracle's cut and its solved scenes
    # 3 blocks asks for 85% and 9 solved: a cut under the target reads as missed, unrounded
    assert "| 80% closer | >= 85%, >= 9 solved: missed (80.0%) | 1 / 2 |" in markdown([row], {})
    close = {**row, "planners": {**row["planners"], "graphmpc": {**g, "closer": 0.8496, "solved": 9}}}
    assert ">= 85%, >= 9 solved: missed (84.9%) |" in markdown([close], {})
    close["planners"]["graphmpc"]["closer"] = 0.85
    assert ">= 85%, >= 9 solved: met |" in markdown([close], {})
    close["planners"]["graphmpc"]["solved"] = 8
    assert ">= 85%, >= 9 solved: missed |" in markdown([close], {})
    # a cut just under the target reads as under it, not rounded up to it
    row["oracle_cut"] = 0.795
    assert "| 0.795 (below the target 0.8) |" in markdown([row], {})
    # without the oracle, its share is bounded by GraphMPC's own cut (no planner removes more than all)
    alone = condition_row(
        "blocks-3",
        "3 blocks",
        [{"planners": {"graphmpc": r["planners"]["graphmpc"]}} for r in runs],
        "kinet-blocks.pt",
        True,
    )
    assert "oracle_cut" not in alone and alone["oracle_cut_at_least"] == pytest.approx(0.8)
    assert "| at least 0.800, whatever the oracle does (met the target 0.8) |" in markdown([alone], {})
    alone["oracle_cut_at_least"] = 0.52
    assert "| not run |  |" in markdown([alone], {})


@pytest.mark.slow
def test_the_suite_writes_its_table_and_figure_and_continues_its_folder(tmp_path, capsys):
    out = tmp_path / "suite"
    args = [
        "--suite",
        "generalisation",
        "--out",
        str(out),
        "--conditions",
        "blocks-1",
        "--seeds",
        "0",
        "--episodes",
        "1",
        "--steps",
        "2",
    ]
    assert plan_main(args) == 0
    table = (out / "generalisation.md").read_text()
    assert "| 1 block | kinet-blocks.pt |" in table
    result = json.loads((out / "generalisation.json").read_text())
    assert [r["condition"] for r in result["conditions"]] == ["blocks-1"]
    assert (out / "generalisation.png").stat().st_size > 0 and (
        out / "blocks-1" / "seed0" / "graphmpc" / "episode_000000.mcap"
    ).is_file()
    capsys.readouterr()
    assert plan_main(args) == 0  # a second call reads the finished episode back
    assert "found finished" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--conditions", "blocks-9"], "condition"),
        (["--planner", "greedy"], "planner"),
        (["--episodes", "0"], "--episodes"),
        (["--seeds", "a"], "--seeds"),
    ],
)
def test_bad_suite_input_exits_2_with_one_line(tmp_path, capsys, extra, needle):
    out = tmp_path / "suite"
    assert plan_main(["--suite", "generalisation", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err, err
    assert not out.exists()


def test_the_table_alone_reads_the_runs_a_folder_holds_each_planner_where_it_ran(tmp_path, capsys):
    def summary(planners):
        return {
            "config": {"checkpoint": str(SHIPPED)},
            "planners": {
                p: {"per_episode": [{"mean_distance_mm": [100, 10], "success": True, "touched": []}]} for p in planners
            },
        }

    out = tmp_path / "suite"
    for seed, planners in ((0, ("graphmpc", "oracle")), (1, ("graphmpc", "oracle"))):
        run = out / "blocks-3" / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps(summary(planners)))
    for seed, planners in ((0, ("graphmpc", "oracle")), (1, ("graphmpc",))):  # the oracle ran on one seed only
        run = out / "blocks-5" / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps(summary(planners)))
    assert plan_main(["--suite", "generalisation", "--out", str(out), "--table"]) == 0
    result = json.loads((out / "generalisation.json").read_text())
    rows = {r["condition"]: r for r in result["conditions"]}
    assert sorted(rows) == ["blocks-3", "blocks-5"]
    assert sorted(rows["blocks-3"]["planners"]) == ["graphmpc", "oracle"] and rows["blocks-3"][
        "oracle_cut"
    ] == pytest.approx(1.0)
    assert sorted(rows["blocks-5"]["planners"]) == ["graphmpc"] and "oracle_cut" not in rows["blocks-5"]
    assert rows["blocks-3"]["fits"] and rows["blocks-3"]["planners"]["graphmpc"]["episodes"] == 2
    assert "blocks-1" in result["not_run"]  # nothing planned there
    assert not (out / "blocks-1").exists()  # and nothing planned by the table
    assert "| 3 blocks | kinet-blocks.pt |" in (out / "generalisation.md").read_text()
    capsys.readouterr()


def test_an_interrupted_suite_prints_the_command_that_continues_it(tmp_path, capsys, monkeypatch):
    import kinet_manip.planning.suite as suite

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(suite, "run_suite", interrupted)
    out = tmp_path / "suite"
    args = ["--suite", "generalisation", "--out", str(out), "--conditions", "blocks-1", "--seeds", "0"]
    assert plan_main(args) == 130
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.endswith("Continue with: python -m kinet_manip.plan " + " ".join(args)), last
