"""Planning: pixel pushes on the table, the planners on a small real model, the closed loop and its CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from kinet_manip.data.coords import pixels_to_normalised
from kinet_manip.data.table import TABLE_TOP_Z
from kinet_manip.learn.checkpoint import make_state, save_checkpoint
from kinet_manip.model.config import KINetConfig
from kinet_manip.model.kinet import KINet
from kinet_manip.plan import main as plan_main
from kinet_manip.planning.candidates import PushSampler
from kinet_manip.planning.closed_loop import run_episode
from kinet_manip.planning.config import PlanConfig
from kinet_manip.planning.planners import CEMPlanner, PlannerSettings, make_planner
from kinet_manip.planning.scoring import GraphScorer, match
from kinet_manip.sim.workspace import PUSH_REGION

SMALL = KINetConfig(keypoints=4, feature_channels=8, map_size=8, node_dim=16, hidden=32)


@pytest.fixture(scope="module")
def model() -> KINet:
    torch.manual_seed(0)
    return KINet(SMALL).eval()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, model) -> Path:
    """A run folder holding the small model as `train` saves it (trained on the top camera)."""
    run = tmp_path_factory.mktemp("run")
    save_checkpoint(
        run / "last.pt",
        make_state(model=model.state_dict(), step=0, epoch=0, config={"model": SMALL.to_json(), "camera": "top"}),
    )
    return run


class NullSink:
    def __getattr__(self, name):
        return lambda *a, **k: None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


def test_a_pixel_push_moves_the_block_along_its_table_line(one_block):
    world, pusher = one_block
    pusher.reset()
    spec = world.objects[0]
    world.set_object_poses(np.r_[PUSH_REGION.centre, TABLE_TOP_Z + spec.bottom_offset, 1, 0, 0, 0][None])
    world.settle(pusher.home_q, 0.2)
    cam = world.cameras["top"]
    centre = cam.project(np.r_[world.object_poses()[0, :2], TABLE_TOP_Z])
    direction = np.array([np.cos(0.6), np.sin(0.6)])
    start_px, end_px = centre - 6.0 * direction, centre + 6.0 * direction
    push = pusher.push_from_pixels("top", start_px, end_px)
    result = pusher.push(push)
    aimed = cam.pixel_to_table(start_px)[:2]
    t0, _ = result.plan.trajectory.window("push")
    at_start = result.site_path[np.argmin(np.abs(result.site_times - t0))]
    assert np.linalg.norm(at_start[:2] - aimed) < 0.01  # the executed push starts within 1 cm of the pixel's point
    line = (cam.pixel_to_table(end_px) - cam.pixel_to_table(start_px))[:2]
    moved = result.objects_after[0, :2] - result.objects_before[0, :2]
    assert np.linalg.norm(moved) > 0.02
    assert np.degrees(np.arccos(moved @ line / np.linalg.norm(moved) / np.linalg.norm(line))) < 30.0


def test_the_sampler_pushes_through_anchors_inside_the_image_and_the_check():
    sampler = PushSampler(explore=0.0)
    rng = np.random.default_rng(0)
    anchors = np.array([[20.0, 30.0], [40.0, 12.0]])
    pushes = sampler.sample(rng, anchors, 500)
    assert pushes.shape == (500, 4) and pushes.min() >= 0 and pushes.max() <= 63
    # the line through start and end passes (near) an anchor, start behind it
    start, end = pushes[:, :2], pushes[:, 2:]
    d = (end - start) / np.linalg.norm(end - start, axis=1, keepdims=True)
    offsets = anchors[None] - start[:, None]
    across = np.abs(offsets[..., 0] * d[:, None, 1] - offsets[..., 1] * d[:, None, 0]).min(axis=1)
    assert np.mean(across < 1e-6) > 0.9  # clipping at the border bends a few
    left = sampler.sample(rng, anchors, 200, valid=lambda p: p[:, 0] < 25.0)
    assert np.all(left[:, 0] < 25.0)
    # through a keypoint at the image's edge: a start behind it may lie beyond the image, the end does not
    edge = sampler.sample(rng, np.array([[63.0, 32.0]]), 500)
    assert edge[:, 2:].min() >= 0 and edge[:, 2:].max() <= 63
    assert edge[:, :2].max() > 63 + sampler.min_gap and edge[:, :2].max() <= 63 + sampler.max_gap


@pytest.fixture(scope="module")
def scene(three_blocks):
    world, pusher = three_blocks
    pusher.reset()
    goal = world.render("top")
    pusher.reset()
    return world, goal, world.render("top")


@pytest.mark.parametrize("score", ["keypoints", "graph"])
def test_graphmpc_executes_its_best_candidate_scored_in_one_batch(model, scene, score):
    _, goal, image = scene
    planner = make_planner("graphmpc", model, goal, PlannerSettings(candidates=64, score=score))
    decision = planner.decide(image, np.random.default_rng(1))
    assert decision.scores[0] == decision.scores.max() and np.all(np.diff(decision.scores) <= 0)
    scorer = GraphScorer(model, goal, score)
    graph = scorer.encode(image)
    one_by_one = np.array([scorer.score(graph, c[None])[0] for c in decision.candidates[:8]])
    np.testing.assert_allclose(one_by_one, decision.scores[:8], rtol=1e-5, atol=1e-6)


def test_the_keypoint_score_is_the_distance_of_matched_keypoints(model, scene):
    _, goal, image = scene
    """The score is minus the mean distance from each predicted keypoint to the goal keypoint matched to it."""
    scorer = GraphScorer(model, goal, "keypoints")
    here = scorer.encode(image)
    columns = match(here, scorer.goal)
    assert sorted(columns) == list(range(SMALL.keypoints))
    pushes = np.random.default_rng(0).uniform(0, 63, (16, 4))
    with torch.no_grad():
        xy = model.predict(here, torch.from_numpy(pixels_to_normalised(pushes, 64, 64)).float()).xy_next
    expected = -(xy - scorer.goal.xy[:, columns]).norm(dim=-1).mean(dim=-1).numpy()
    np.testing.assert_allclose(scorer.score(here, pushes), expected, rtol=1e-5, atol=1e-7)
    assert len(set(np.round(expected, 6))) > 1  # pushes differ in how close they bring the keypoints


@pytest.mark.parametrize("score", ["keypoints", "graph"])
def test_a_swap_of_the_goal_keypoint_indices_changes_no_score(model, scene, score):
    _, goal, image = scene
    scorer = GraphScorer(model, goal, score)
    here = scorer.encode(image)
    pushes = np.random.default_rng(2).uniform(0, 63, (16, 4))
    before = scorer.score(here, pushes)
    perm = torch.tensor([2, 0, 3, 1])
    g = scorer.goal
    scorer.goal = type(g)(g.xy[:, perm], g.visual[:, perm], g.nodes[:, perm], g.edges[:, perm][:, :, perm])
    np.testing.assert_allclose(scorer.score(here, pushes), before, rtol=1e-6, atol=1e-7)


def test_every_planner_draws_the_same_candidates(model, scene):
    _, goal, image = scene
    sets = []
    for name in ("graphmpc", "random", "cem"):
        d = make_planner(name, model, goal, PlannerSettings(candidates=32, iterations=1, horizon=1)).decide(
            image, np.random.default_rng(7)
        )
        sets.append({tuple(np.round(c, 6)) for c in d.candidates})
    assert sets[0] == sets[1] and sets[2] <= sets[0]  # CEM's: the sampler's, without starts closer than 2 px


@pytest.mark.parametrize("score", ["keypoints", "graph"])
def test_a_sequence_is_scored_after_each_of_its_pushes(model, scene, score):
    _, goal, image = scene
    scorer = GraphScorer(model, goal, score)
    graph = scorer.encode(image)
    sequences = PushSampler().sample(np.random.default_rng(2), scorer.keypoints_px(graph), 3 * 24).reshape(24, 3, 4)
    stages = scorer.score_sequences(graph, sequences)
    assert stages.shape == (24, 3)
    np.testing.assert_allclose(stages[:, 0], scorer.score(graph, sequences[:, 0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        stages[:, 1], scorer.score_sequences(graph, sequences[:, :2])[:, 1], rtol=1e-5, atol=1e-6
    )
    assert not np.allclose(stages[:, 2], stages[:, 0])  # the later pushes count


def test_a_sequence_is_worth_the_mean_of_its_best_score_so_far():
    stages = np.array([[-3.0, -1.0, -2.0], [-1.0, -5.0, -5.0], [-2.0, -2.0, -2.0]])
    np.testing.assert_allclose(CEMPlanner.value(stages), [-5 / 3, -1.0, -2.0])  # never below its first push


def test_cem_ranks_sequences_by_their_value(model, scene):
    _, goal, image = scene
    planner = make_planner("cem", model, goal, PlannerSettings(candidates=64, horizon=3, iterations=3))
    decision = planner.decide(image, np.random.default_rng(5))
    m = len(decision.candidates)
    assert 16 < m <= 2 * 64 and decision.sequences.shape == (m, 3, 4)
    np.testing.assert_array_equal(decision.sequences[:, 0], decision.candidates)
    starts = decision.candidates[:, :2]
    gaps = np.abs(starts[:, None] - starts[None]).max(axis=-1) + np.diag(np.full(m, np.inf))
    assert gaps.min() > 2.0  # no near-copies for the closed loop to fall back on when the arm refuses one
    stages = planner.scorer.score_sequences(planner.scorer.encode(image), decision.sequences)
    np.testing.assert_allclose(decision.scores, CEMPlanner.value(stages), rtol=1e-5, atol=1e-6)
    assert np.all(np.diff(decision.scores) <= 0)


def test_cem_elite_score_never_falls(model, scene):
    _, goal, image = scene
    decision = make_planner("cem", model, goal, PlannerSettings(candidates=64, horizon=3, iterations=5)).decide(
        image, np.random.default_rng(3)
    )
    assert len(decision.history) == 5
    assert all(b >= a - 1e-6 for a, b in zip(decision.history, decision.history[1:])), decision.history
    assert decision.scores[0] == decision.scores.max()


@pytest.mark.slow
def test_the_oracle_beats_random_and_its_trials_replay_exactly(model, tmp_path):
    config = PlanConfig(checkpoint=tmp_path, out=tmp_path, steps=3, candidates=12, seed=4)
    oracle = run_episode(config, model, "oracle", 0, lambda meta: NullSink())
    rand = run_episode(config, model, "random", 0, lambda meta: NullSink())
    np.testing.assert_allclose(oracle.distances[0], rand.distances[0])  # the same start and goal
    assert oracle.distances[-1].mean() < rand.distances[-1].mean()
    assert oracle.distances[-1].mean() < oracle.distances[0].mean()


def test_nothing_the_planner_decides_changes_when_the_objects_state_is_withheld(model, tmp_path):
    """Planning runs inside PushWorld.withheld(), where reading the objects' poses or geometry raises: the
    episode runs, and its pushes, distances and touches are those of a run where nothing is withheld."""
    config = PlanConfig(checkpoint=tmp_path, out=tmp_path, steps=4, candidates=32, seed=4)
    withheld = run_episode(config, model, "graphmpc", 0, lambda meta: NullSink(), withhold=True)
    seen = run_episode(config, model, "graphmpc", 0, lambda meta: NullSink(), withhold=False)
    assert withheld.pushes == seen.pushes and None not in withheld.pushes
    assert withheld.touched == seen.touched
    np.testing.assert_array_equal(withheld.distances, seen.distances)


def test_the_ycb_height_bound_the_planner_knows_holds_every_object_of_the_default_draw(ycb_root):
    from kinet_manip.sim import ycb
    from kinet_manip.sim.workspace import OBJECT_HEIGHT_BOUND

    specs = {o: ycb.load_object(ycb_root, o, o) for o in ycb.list_objects(ycb_root)}
    pool = {o for n in range(1, 5) for o in ycb.default_pool(specs, n)}
    assert len(pool) >= 4
    assert max(specs[o].height for o in pool) <= OBJECT_HEIGHT_BOUND["ycb"]


def test_a_push_cut_short_by_touch_is_logged_executed_with_its_reason_and_an_image_follows(one_block, tmp_path):
    from kinet_manip.collection.episode import episode_metadata, execute_logged, log_boundary, log_start, push_record
    from kinet_manip.control.pusher import Push, Pusher
    from kinet_manip.data.check import inspect
    from kinet_manip.data.reader import open_episode
    from kinet_manip.data.schema import TOUCHED
    from kinet_manip.data.writer import EpisodeWriter

    world, pusher = one_block
    pusher.reset()
    blind = Pusher(world, knows_objects=False)
    block = world.object_poses()[0]
    metadata = episode_metadata(world, 0, world.seed, 0, list(world.cameras), "top")
    with EpisodeWriter(tmp_path, 0, metadata) as sink:
        log_start(sink, world)
        push = Push(block[:2].copy(), block[:2] + [0.06, 0.0])
        result, t_ns = execute_logged(
            sink,
            blind,
            blind.plan(push),
            world.time,
            list(world.arm_joints),
            (0, push_record(0, "top", world.cameras["top"], push)),
        )
        log_boundary(sink, world, t_ns)
    assert result.touched is not None
    report = inspect(tmp_path / "episode_000000.mcap", check_index=False)
    assert report.ok, report.problems
    ep = open_episode(tmp_path / "episode_000000.mcap")
    assert ep.pushes.executed.tolist() == [True] and ep.pushes.reasons == [TOUCHED]
    assert len(ep.boundary_poses) == 2


def _cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = plan_main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--image-size", "32"], "--image-size"),
        (["--camera", "angled"], "--camera"),
        (["--planner", "greedy"], "planner"),
        (["--candidates", "0"], "--candidates"),
        (["--steps", "0"], "--steps"),
        (["--arena", "ycb", "--ycb-root", "/nonexistent/ycb"], "--ycb-root"),
    ],
)
def test_bad_input_exits_2_with_one_line(checkpoint, tmp_path, capsys, extra, needle):
    out = tmp_path / "out"
    code, _, err = _cli(["--checkpoint", str(checkpoint), "--out", str(out), *extra], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err, err
    assert not out.exists()


def test_a_missing_checkpoint_or_a_used_folder_is_refused(checkpoint, tmp_path, capsys):
    code, _, err = _cli(["--checkpoint", str(tmp_path / "nothing"), "--out", str(tmp_path / "a")], capsys)
    assert code == 2 and "nothing" in err and len(err.strip().splitlines()) == 1
    used = tmp_path / "used"
    used.mkdir()
    (used / "keep.txt").write_text("mine")
    code, _, err = _cli(["--checkpoint", str(checkpoint), "--out", str(used)], capsys)
    assert code == 2 and "--resume" in err and sorted(p.name for p in used.iterdir()) == ["keep.txt"]


@pytest.mark.slow
def test_plan_writes_episodes_summary_plot_and_recording_and_resumes(checkpoint, tmp_path, capsys):
    from kinet_manip.data.check import inspect
    from kinet_manip.data.reader import open_episode
    from kinet_manip.viz.rerun_readback import Readback

    out, rrd = tmp_path / "plan", tmp_path / "plan.rrd"
    args = [
        "--checkpoint",
        str(checkpoint),
        "--planner",
        "graphmpc,random",
        "--episodes",
        "1",
        "--steps",
        "2",
        "--candidates",
        "32",
        "--out",
        str(out),
        "--threads",
        "1",
    ]
    import rerun as rr

    rr.set_strict_mode(True)  # a value rerun cannot convert raises instead of being dropped with a warning
    try:
        code, stdout, err = _cli([*args, "--rerun", str(rrd)], capsys)
    finally:
        rr.set_strict_mode(False)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    for name in ("graphmpc", "random"):
        s = summary["planners"][name]
        assert len(s["mean_distance_mm"]) == 3 and all(np.isfinite(s["mean_distance_mm"]))
        report = inspect(out / name)
        assert report.ok, report.problems
        ep = open_episode(out / name / "episode_000000.mcap")
        steps = ep.planning.steps
        assert len(steps) == 2 and all(len(st["candidates"]) == 32 for st in steps)
        assert ep.planning.goal_image.shape == (64, 64, 3)
        chosen = [st for st in steps if st["chosen"] is not None]
        np.testing.assert_allclose(
            ep.executed_pushes("top"), [st["candidates"][st["chosen"]] for st in chosen], atol=0.02
        )
    assert (
        summary["planners"]["graphmpc"]["mean_distance_mm"][0] == summary["planners"]["random"]["mean_distance_mm"][0]
    )
    assert (out / "distance.png").stat().st_size > 1000
    verify = subprocess.run(
        [str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(rrd)], capture_output=True, text=True
    )
    assert verify.returncode == 0, verify.stderr
    rec = Readback(rrd)  # episode 0 is graphmpc's, episode 1 random's
    entities = rec.entities()
    plan = "/episode_0/world/camera/top/image/plan"
    assert {
        "/episode_0/planning/goal",
        "/episode_0/planning/goal/keypoints",
        f"{plan}/candidates",
        f"{plan}/chosen",
        f"{plan}/keypoints",
        f"{plan}/goal_keypoints",
        f"{plan}/predicted",
        "/episode_1/planning/goal",
    } <= entities
    first = rec.column("push", f"{plan}/candidates", "Arrows2D:vectors")[0]
    step0 = open_episode(out / "graphmpc" / "episode_000000.mcap").planning.steps[0]
    np.testing.assert_allclose(
        first, np.asarray(step0["candidates"])[:, 2:] - np.asarray(step0["candidates"])[:, :2], atol=1e-4
    )
    code, stdout, err = _cli([*args, "--resume"], capsys)
    assert code == 0 and stdout.count("found finished") == 2, stdout
    again = json.loads((out / "summary.json").read_text())["planners"]
    for name, s in summary["planners"].items():  # read back from the files: the same numbers
        for key in ("mean_distance_mm", "std_distance_mm", "final_mm", "success_rate", "plan_ms_mean"):
            assert again[name][key] == s[key], (name, key)
        assert [e["distances_mm"] for e in again[name]["per_episode"]] == [e["distances_mm"] for e in s["per_episode"]]
        assert [e["pushes"] for e in again[name]["per_episode"]] == [e["pushes"] for e in s["per_episode"]]
    # the folder's settings are adopted: --out and --resume alone continue; a differing option is refused
    code, stdout, err = _cli(["--out", str(out), "--resume", "--threads", "1"], capsys)
    assert code == 0 and stdout.count("found finished") == 2 and "planning with graphmpc, random" in stdout, err
    code, stdout, err = _cli(["--out", str(out), "--resume", "--steps", "3"], capsys)
    assert code == 2 and err.count("\n") == 1 and "steps: 2 there, 3 now" in err, err
    # one planner resumed alone: the summary keeps the other's finished episodes beside it, read back
    code, stdout, err = _cli([*args[:2], "--planner", "random", *args[4:], "--resume"], capsys)
    assert code == 0 and stdout.count("found finished") == 1, err
    alone = json.loads((out / "summary.json").read_text())["planners"]
    assert sorted(alone) == ["graphmpc", "random"]
    assert alone["graphmpc"]["mean_distance_mm"] == summary["planners"]["graphmpc"]["mean_distance_mm"]


@pytest.mark.slow
def test_sigterm_keeps_finished_episodes_and_resume_alone_finishes_the_run(checkpoint, tmp_path):
    """What a scheduler sends first: plan stops with exit code 143, keeps what finished, prints the
    command that continues, and that command, alone, plans the rest."""
    import signal
    import time

    out = tmp_path / "plan"
    args = ["--checkpoint", str(checkpoint), "--planner", "random", "--episodes", "4", "--steps", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.plan", *args, "--out", str(out), "--threads", "1"],
        cwd=Path(__file__).resolve().parents[2],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 180
    while not list(out.glob("random/episode_*.mcap")):
        assert proc.poll() is None and time.monotonic() < deadline, "plan ended before its first episode"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    kept = sorted(p.name for p in (out / "random").glob("episode_*.mcap"))
    assert 1 <= len(kept) < 4
    command = err.strip().splitlines()[-1].split()
    assert command == ["python", "-m", "kinet_manip.plan", "--out", str(out), "--resume"], err
    done = subprocess.run(
        [sys.executable, "-m", "kinet_manip.plan", *command[3:]],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert len(json.loads((out / "summary.json").read_text())["planners"]["random"]["per_episode"]) == 4
    assert kept == sorted(p.name for p in (out / "random").glob("episode_*.mcap"))[: len(kept)]


def test_the_region_check_lets_a_push_start_in_the_wider_start_region_and_end_in_the_push_region(scene):
    from kinet_manip.sim.workspace import START_REGION

    world = scene[0]
    camera = world.cameras["top"]

    def px(x, y):
        return camera.project(np.array([x, y, TABLE_TOP_Z]))

    check = PushSampler().in_region(camera, PUSH_REGION, START_REGION)
    edge = PUSH_REGION.x_max
    pushes = np.array(
        [
            [*px(edge + 0.03, 0.0), *px(edge - 0.05, 0.0)],  # starts outside the push region, ends inside
            [*px(edge - 0.05, 0.0), *px(edge + 0.03, 0.0)],  # the other way round: ends outside
            [*px(START_REGION.x_max + 0.01, 0.0), *px(0.0, 0.0)],  # starts beyond the start region
            [*px(0.0, 0.0), *px(-0.05, 0.05)],  # inside both
        ]
    )
    assert check(pushes).tolist() == [True, False, False, True]
    assert PushSampler().in_workspace(camera)(pushes).tolist() == [True, False, False, True]  # the planners' check
    assert PushSampler().in_region(camera, PUSH_REGION)(pushes).tolist() == [False, False, False, True]


def test_an_episode_whose_planner_never_pushes_is_a_readable_episode(tmp_path):
    """One block that starts 7 mm from its goal (plan seed 0, episode 2) is settled from the first image:
    GraphMPC pushes nothing, and the episode, with no /push message, passes the checks and reads back."""
    from kinet_manip.data.check import inspect
    from kinet_manip.data.reader import open_episode
    from kinet_manip.export import SHIPPED
    from kinet_manip.learn.inference import load_trained_model
    from kinet_manip.planning.closed_loop import write_episode
    from kinet_manip.sim.config import WorldConfig

    shipped = load_trained_model(SHIPPED, kinet_only=True)[0]
    config = PlanConfig(checkpoint=SHIPPED, out=tmp_path, world=WorldConfig(objects=1, cameras=("top",)), steps=3)
    outcome = write_episode(config, shipped, "graphmpc", 2, tmp_path)
    assert outcome.distances[0].max() < 0.01  # the premise: it starts within the settled tolerance
    assert outcome.pushes == [None, None, None]
    report = inspect(Path(outcome.path), check_index=False)
    assert report.ok, report.problems
    episode = open_episode(outcome.path)
    assert len(episode.pushes) == 0 and len(episode.planning.steps) == 3
    assert len(episode.images["top"]) == 1
