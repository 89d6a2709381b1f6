"""python -m kinet_manip.evaluate at tiny scale: every table and figure, finite numbers, reuse on rerun,
and clear refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from kinet_manip.evaluate import main as evaluate_main
from kinet_manip.experiments.tables import EXPERIMENTS, TABLE1_MODELS, TABLE2_MODELS, mean_std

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
    assert set(table2["cells"]["angled"]["ood"]) == {"1", "2"}
    assert set(table2["cells"]["angled"]["ood"]["2"]) == {*TABLE2_MODELS, "oracle"}
    assert (
        "| objects | geometry | steps | start | " + " | ".join(TABLE2_MODELS) in (evaluation / "table2.md").read_text()
    )
    figure6 = json.loads((evaluation / "figure6.json").read_text())["lines"]
    assert set(figure6) == {f"{m}, {n}" for m in ("kinet", "vcdn") for n in ("1 object", "2 objects")}
    results = (evaluation / "results.md").read_text()
    assert all(f"![{n}]({n}.png)" in results for n in ("figure3a", "figure3b", "figure6")) and "Table 1" in results


def test_a_rerun_reuses_every_part(evaluation, ycb_root, capsys):
    before = {p: p.stat().st_mtime_ns for p in evaluation.rglob("*.pt")}
    seconds = {n: json.loads((evaluation / f"{n}.json").read_text())["seconds"] for n in ("table1", "figure3b")}
    assert (
        _code(["--scale", "tiny", "--out", str(evaluation), "--ycb-root", str(ycb_root), "--only", "table1,figure3b"])
        == 0
    )
    out = capsys.readouterr().out
    assert "training" not in out and "collecting" not in out and "MPC" not in out
    assert {p: p.stat().st_mtime_ns for p in evaluation.rglob("*.pt")} == before
    # the compute a table states still counts the datasets behind its reused runs
    assert {n: json.loads((evaluation / f"{n}.json").read_text())["seconds"] for n in seconds} == seconds


def test_mean_and_sample_std_skip_missing_values():
    assert mean_std([1.0, 3.0, None, math.nan]) == (2.0, pytest.approx(math.sqrt(2.0)))
    assert mean_std([5.0]) == (5.0, 0.0)
    assert all(math.isnan(v) for v in mean_std([]))


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--only", "table9"], "--only must name experiments"),
        (["--scale", "huge"], "--scale"),
        (["--threads", "0"], "--threads"),
    ],
)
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
    for out, needle in (
        (evaluation, "at other settings (name: 'tiny' there, 'small' now"),
        (file, "is a file"),
        (foreign, "not an evaluation folder"),
    ):
        assert _code(["--scale", "small", "--out", str(out), "--only", "table1"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


def _small_world(tmp_path: Path, **changes):
    from dataclasses import replace

    from kinet_manip.experiments.scales import SCALES
    from kinet_manip.experiments.work import Workspace

    return Workspace(replace(SCALES["tiny"], **changes), tmp_path / "ws", log=lambda line: None)


def test_the_stated_compute_does_not_depend_on_the_order_the_units_were_used_in(tmp_path):
    import itertools

    ws = _small_world(tmp_path)
    seconds = {"runs/a": 0.47, "runs/b": 0.14, "data/c": 4.18, "mpc/d": 2.16}  # 6.95: a float sum rounds either way
    for key, value in seconds.items():
        ws._record(key, value)
    totals = set()
    for order in itertools.permutations(seconds):
        ws.used = list(order)
        totals.add(ws.seconds_used())
    assert len(totals) == 1 and totals <= {6.9, 7.0}


def test_a_training_budget_holds_over_sittings(tmp_path, monkeypatch):
    from kinet_manip.learn import trainer as trainer_module
    from kinet_manip.learn.checkpoint import load_checkpoint
    from kinet_manip.learn.trainer import LAST, Trainer

    clock = [0.0]  # every training step takes 10 s of a scripted clock
    monkeypatch.setattr(trainer_module.time, "monotonic", lambda: clock[0])
    real_step, calls = Trainer._train_step, [0]

    def step(self, batch):
        calls[0] += 1
        if calls[0] == 3:
            raise KeyboardInterrupt  # the first sitting ends by Ctrl-C during its third step
        clock[0] += 10.0
        return real_step(self, batch)

    monkeypatch.setattr(Trainer, "_train_step", step)
    ws = _small_world(tmp_path, minutes={"keypoints": 0.5, "video": 0.5, "state": 0.5}, kinet_steps=10**6)
    with pytest.raises(KeyboardInterrupt):
        ws.trained("kinet")
    run = ws.out / "runs" / "kinet-blocks-top-s0"
    assert (load_checkpoint(run / LAST)["step"], load_checkpoint(run / LAST)["seconds"]) == (2, 20.0)
    assert ws._pending("trained", {"model": "kinet"})
    ws.trained("kinet")  # 10 s of the 30 are left: the step that passes them is the last
    last = load_checkpoint(run / LAST)
    assert (last["step"], last["stopped"], last["seconds"]) == (4, "time", 40.0)
    assert not ws._pending("trained", {"model": "kinet"})
    assert ws.trained("kinet") == run and load_checkpoint(run / LAST)["step"] == 4


def test_units_run_two_at_a_time_in_workers_and_are_then_reused(tmp_path):
    ws = _small_world(tmp_path, jobs=2)
    calls = [{"model": "in"}, {"model": "forw", "view": "angled"}]
    lines = []
    ws.log = lines.append
    ws.run_all("trained", [*calls, *calls])  # a run several lines share is trained once, not by two workers at once
    trained = sorted(line.split(" (")[0] for line in lines if line.startswith("training"))
    assert trained == ["training forw-blocks-angled-s0", "training in-blocks-top-s0"]
    ledger = ws.ledger()
    assert {"runs/in-blocks-top-s0", "runs/forw-blocks-angled-s0", "data/blocks"} <= set(ledger)
    assert not any(ws._pending("trained", c) for c in calls)
    mtimes = {p: p.stat().st_mtime_ns for p in ws.out.rglob("*.pt")}
    ws.run_all("trained", calls)
    assert {p: p.stat().st_mtime_ns for p in ws.out.rglob("*.pt")} == mtimes and ws.ledger() == ledger


def test_the_dev_split_scores_on_its_own_collection_and_scenes(tmp_path):
    from kinet_manip.experiments.work import MPC_SEEDS, SEEDS

    dev, test = _small_world(tmp_path), _small_world(tmp_path)
    dev.split = "dev"
    assert dev.dataset_config("blocks-dev").seed != test.dataset_config("blocks-test").seed
    assert len({SEEDS[k] for k in SEEDS}) == len(SEEDS) and MPC_SEEDS["dev"] != MPC_SEEDS["test"]
    assert dev.result_name("table1") == "table1-dev" and test.result_name("table1") == "table1"
    run = tmp_path / "ws" / "runs" / "kinet-blocks-top-s0"
    assert dev._mpc_setup(run)[0].seed == MPC_SEEDS["dev"] and test._mpc_setup(run)[0].seed == MPC_SEEDS["test"]
    assert dev._mpc_setup(run)[0].out != test._mpc_setup(run)[0].out


def test_the_paper_scale_commands_build_the_configs_the_evaluation_reuses(tmp_path, capsys, ycb_root):
    import shlex
    from dataclasses import replace

    from kinet_manip import collect, train
    from kinet_manip.experiments.cluster import DATASETS, training_runs
    from kinet_manip.experiments.scales import SCALES
    from kinet_manip.experiments.work import Workspace

    out = tmp_path / "paper"
    assert (
        _code(
            [
                "--scale",
                "paper",
                "--commands",
                "--out",
                str(out),
                "--gpus",
                "4",
                "--jobs",
                "32",
                "--ycb-root",
                str(ycb_root),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "| all |" in printed and "commands.sh" in printed
    lines = [
        line for line in (out / "commands.sh").read_text().splitlines() if line and not line.startswith(("#", "set"))
    ]
    ws = Workspace(SCALES["paper"], out, ycb_root)
    runs = training_runs(ws)
    assert (
        len(lines) == len(DATASETS) + len(runs) + 1 and len(runs) == len(set(runs)) == 42 + 6 + 1 + 1 + 2
    )  # Table 1; on the planning collections Table 2's six, Figure 3(a)'s forwinv, random tables, two YCB
    for name, line in zip(DATASETS, lines):
        argv = shlex.split(line)
        assert argv[:3] == ["python", "-m", "kinet_manip.collect"] and "--backend" in argv and "ray" in argv
        config, folder = collect.build(collect.parse(argv[3:]))
        assert config == ws.dataset_config(name) and folder == out / "data" / name
    for (model, view, seed, data), line in zip(runs, lines[len(DATASETS) :]):
        argv = shlex.split(line)
        assert argv[:5] == ["torchrun", "--nproc_per_node", "4", "-m", "kinet_manip.train"]
        config = train.build(train.parse(argv[5:]))
        expected = ws.train_config(
            model, view, seed, data, out / "data" / data, out / "runs" / ws.run_name(model, data, view, seed)
        )
        assert config == replace(expected, device="cuda")
    assert shlex.split(lines[-1]) == [
        "python",
        "-m",
        "kinet_manip.evaluate",
        "--scale",
        "paper",
        "--out",
        str(out),
        "--jobs",
        "32",
    ]


def test_table_2_and_the_figures_plan_with_models_of_the_shipped_recipe(tmp_path):
    """Table 1 keeps the paper's 3 blocks and K; the planners train on the planning collections as the
    shipped models were made: 3-5 blocks (2-4 YCB objects), ten keypoints, the recipe's steps without a
    budget or plateau; a baseline there keeps its family's budget."""
    from kinet_manip.experiments.cluster import training_runs
    from kinet_manip.experiments.scales import SCALES
    from kinet_manip.experiments.work import Workspace

    ws = Workspace(SCALES["small"], tmp_path / "small", None)
    assert ws.dataset_config("blocks").objects == (3, 3) and ws.dataset_config("blocks-plan").objects == (3, 5)
    plan = ws.dataset_config("blocks-plan")
    assert (plan.episodes, plan.world.cameras, plan.world.objects) == (300, ("top", "angled"), 5)
    assert ws.dataset_config("ycb-plan").objects == (2, 4) and ws.dataset_config("ycb-plan").world.arena == "ycb"
    assert ws.dataset_config("blocks-random-plan").world.background == "random"

    def config(model, data, view="top"):
        return ws.train_config(model, view, 0, data, tmp_path / "d", tmp_path / "r", ws.budget(model, data))

    recipe = config("kinet", "blocks-plan", "angled")
    assert (recipe.model.keypoints, recipe.max_steps, recipe.plateau, recipe.time_limit_min) == (10, 2400, None, None)
    assert config("vcdn", "ycb-plan").model.keypoints == 10
    # the YCB recipe's messages read the push; the blocks recipes' and V-CDN's do not
    assert config("kinet", "ycb-plan").model.push_messages and not recipe.model.push_messages
    assert not config("vcdn", "ycb-plan").model.push_messages
    paper = config("kinet", "blocks")
    assert (paper.model.keypoints, paper.plateau, paper.time_limit_min) == (6, 6, SCALES["small"].minutes["keypoints"])
    forw = config("forw", "blocks-plan")
    assert (forw.plateau, forw.time_limit_min) == (6, SCALES["small"].minutes["video"])
    planners = {r for r in training_runs(ws) if r[3] != "blocks"}
    assert {("kinet", v, 0, "blocks-plan") for v in ("top", "angled")} <= planners
    assert {("kinet", "top", 0, "blocks-random-plan"), ("vcdn", "top", 0, "ycb-plan")} <= planners
    assert ("forwinv", "top", 0, "blocks-plan") in planners and not any(r[0] in ("in", "visin") for r in planners)


def test_scores_and_plans_made_with_another_best_pt_are_made_again_and_the_old_plans_kept(tmp_path):
    import torch

    from kinet_manip.learn.checkpoint import load_checkpoint

    lines: list[str] = []
    ws = _small_world(tmp_path)
    ws.log = lines.append
    run = ws.trained("in")
    score, plan = ws.test_score("in", "top", 0), ws.mpc(run, objects=1)
    assert (
        ws.test_score("in", "top", 0) == score
        and ws.mpc(run, objects=1) == plan
        and not any("again" in x or "kept" in x for x in lines)
    )
    best = load_checkpoint(run / "best.pt")
    best["model"] = {k: v + 0.5 if v.is_floating_point() else v for k, v in best["model"].items()}  # as if retrained
    torch.save(best, run / "best.pt")
    rescored = ws.test_score("in", "top", 0)
    assert rescored["checkpoint"] != score["checkpoint"] and any("scoring again" in x for x in lines)
    ws.mpc(run, objects=1)
    unit = ws._mpc_setup(run, objects=1)[0].out
    assert any("kept as" in x for x in lines) and len(list(unit.parent.glob(unit.name + ".earlier-*"))) == 1
    assert ws._mpc_summary(*ws._mpc_setup(run, objects=1)) is not None


SITTING = """
import sys
from dataclasses import replace
from pathlib import Path
from kinet_manip.cli import terminate_as_interrupt
from kinet_manip.experiments.scales import SCALES
from kinet_manip.experiments.work import Workspace

if __name__ == "__main__":
    terminate_as_interrupt()  # as evaluate's main does
    scale = replace(
        SCALES["tiny"], jobs=2, minutes={"keypoints": 5.0, "video": 5.0, "state": 5.0}, baseline_steps=10**6
    )
    Workspace(scale, Path(sys.argv[1]), log=lambda line: None).run_all(
        "trained", [{"model": "forw"}, {"model": "forwinv"}, {"model": "visin"}]
    )  # the third is handed to a worker before either of the first two ends
"""


def test_sigterm_to_the_evaluation_alone_saves_the_runs_in_its_workers_and_starts_nothing_more(tmp_path):
    """SIGTERM (what a scheduler sends; Ctrl-C takes the same path, as KeyboardInterrupt)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from kinet_manip.learn.checkpoint import load_checkpoint

    script = tmp_path / "sitting.py"
    script.write_text(SITTING)
    out = tmp_path / "ws"
    proc = subprocess.Popen([sys.executable, str(script), str(out)], env={**os.environ, "PYTHONPATH": str(Path.cwd())})
    metrics = [out / "runs" / f"{m}-blocks-top-s0" / "metrics.jsonl" for m in ("forw", "forwinv")]
    deadline = time.monotonic() + 240
    while not all(m.is_file() and m.read_text().count('"train"') >= 3 for m in metrics):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)  # to the evaluating process only, as a scheduler or a kill would
    assert proc.wait(timeout=180) != 0
    from kinet_manip.errors import RunFolderBusy
    from kinet_manip.runfolder import refuse_if_busy

    deadline = time.monotonic() + 120
    for m in metrics:  # each worker holds its run's lock until it has saved
        while True:
            try:
                refuse_if_busy(m.parent)
                break
            except RunFolderBusy:
                assert time.monotonic() < deadline, f"{m.parent} still in use"
                time.sleep(0.2)
    for m in metrics:
        last = load_checkpoint(m.parent / "last.pt")
        assert last["step"] >= 3 and last["stopped"] == ""  # saved where it was, to be resumed
    time.sleep(3)
    assert not (out / "runs" / "visin-blocks-top-s0").exists()  # nothing more started
