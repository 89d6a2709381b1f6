"""`python -m kinet_manip.collect`: bad input, kill -9 at any moment, --resume, workers."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kinet_manip.collect import main as collect_main
from kinet_manip.collection.episode import EpisodeStats
from kinet_manip.collection.local_pool import PARENT_POLL_S
from kinet_manip.collection.progress import Progress
from kinet_manip.data import schema as S
from kinet_manip.data.reader import iter_decoded, read_raw

pytestmark = pytest.mark.slow  # simulates, trains or starts processes for more than a few seconds

REPO = Path(__file__).resolve().parents[2]
RUN = ["--episodes", "3", "--pushes", "2", "--seed", "4"]


def run_collect(args: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "kinet_manip.collect", *args],
        check=False,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def decoded(folder: Path) -> dict[str, list]:
    """Every message of every episode, decoded, per file (what 'equal content' means)."""
    out = {}
    for path in sorted(folder.glob(S.EPISODE_GLOB)):
        msgs = []
        for topic, t, msg in iter_decoded(path, seeking=False):
            msgs.append((topic, t, msg if isinstance(msg, dict) else msg.SerializeToString()))
        out[path.name] = (msgs, read_raw(path).metadata)
    return out


def index_episodes(folder: Path) -> list[dict]:
    return json.loads((folder / S.DATASET_INDEX).read_text())["episodes"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted run with two workers."""
    out = tmp_path_factory.mktemp("reference") / "data"
    done = run_collect([*RUN, "--workers", "2", "--out", str(out)])
    assert done.returncode == 0, done.stderr
    return out


def test_kill_9_then_resume_equals_an_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "data"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.collect", *RUN, "--out", str(out)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 180
        # Kill while episode 1 is being written: its .partial file exists, episode 0 is final. Kill at
        # once: a two-push episode takes about 0.2 s, and one that finished would leave nothing to test.
        while not (out / S.partial_name(1)).exists():
            assert proc.poll() is None and time.monotonic() < deadline, "collect ended before episode 1 started"
            time.sleep(0.005)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finals = sorted(p.name for p in out.glob(S.EPISODE_GLOB))
    assert finals[:1] == [S.episode_name(0)] and S.episode_name(2) not in finals
    for name in finals:  # every file under a final name reads completely, every CRC checked
        read_raw(out / name)
    listed = [e["file"] for e in index_episodes(out)]
    assert set(listed) <= set(finals) and S.episode_name(0) in listed
    refused = run_collect([*RUN, "--out", str(out)])
    assert refused.returncode == 2 and "--resume" in refused.stderr
    resumed = run_collect([*RUN, "--out", str(out), "--resume"])
    assert resumed.returncode == 0, resumed.stderr
    assert not list(out.glob(S.PARTIAL_GLOB))
    assert decoded(out) == decoded(reference)  # workers 2 vs 1, and killed + resumed vs not
    assert index_episodes(out) == index_episodes(reference)
    assert json.loads((out / S.DATASET_INDEX).read_text())["complete"] is True


def _workers_of(pid: int) -> list[int]:
    """Worker processes of process `pid` (its children but multiprocessing's resource tracker), from /proc."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"resource_tracker" not in cmdline:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_workers_stop_when_the_collecting_process_is_killed(tmp_path):
    """kill -9 of `collect --workers 3` (itself and two forked workers) while all three write an episode
    leaves no worker writing on, so a resume is the only writer."""
    out = tmp_path / "data"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "kinet_manip.collect",
            "--episodes",
            "6",
            "--pushes",
            "40",
            "--seed",
            "4",
            "--workers",
            "3",
            "--out",
            str(out),
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 180
        # Kill as soon as every process has an episode in progress: a 40-push episode takes seconds, far
        # longer than a worker takes to notice that its parent is gone.
        while len(list(out.glob(S.PARTIAL_GLOB))) < 3:
            assert proc.poll() is None and time.monotonic() < deadline, (
                "collect ended before three episodes ran at once"
            )
            time.sleep(0.01)
        workers = _workers_of(proc.pid)
        assert len(workers) == 2
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()  # a killed process can take seconds to be gone; its workers go on meanwhile
    gone = time.time()
    deadline = time.monotonic() + 5
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)
    time.sleep(1.0)  # a worker that had lived on would be writing on, or have finished, by now
    # A worker may finish the episode it was ending while it notices; nothing is written after that.
    last_write = max(p.stat().st_mtime for p in out.iterdir())
    assert last_write < gone + PARENT_POLL_S + 0.5, f"written {last_write - gone:.2f} s after the parent was gone"
    assert list(out.glob(S.PARTIAL_GLOB))  # the episodes in progress were left unfinished, for the resume to remove


def test_resume_adopts_a_finished_unlisted_episode_and_drops_partials(reference, tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    for name in (S.episode_name(0), S.episode_name(1), S.DATASET_INDEX):
        (out / name).write_bytes((reference / name).read_bytes())
    index = json.loads((out / S.DATASET_INDEX).read_text())
    index["episodes"] = index["episodes"][:1]  # killed between rename and index update
    (out / S.DATASET_INDEX).write_text(json.dumps(index))
    (out / S.partial_name(2)).write_bytes(b"\x89MCAP0\r\nhalf")
    resumed = run_collect([*RUN, "--out", str(out), "--resume"])
    assert resumed.returncode == 0, resumed.stderr
    assert "1 found finished" in resumed.stdout and "wrote 1 episodes" in resumed.stdout
    assert decoded(out) == decoded(reference)


def test_resume_with_other_settings_is_refused(reference, tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    (out / S.DATASET_INDEX).write_bytes((reference / S.DATASET_INDEX).read_bytes())
    done = run_collect(["--episodes", "3", "--pushes", "5", "--seed", "4", "--out", str(out), "--resume"])
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "pushes: 2 there, 5 now" in done.stderr


BAD = [
    (["--episodes", "0"], "--episodes"),
    (["--episodes", "-1"], "--episodes"),
    (["--objects", "0"], "--objects"),
    (["--objects", "9"], "--objects"),
    (["--objects", "4-2"], "--objects"),
    (["--objects", "many"], "--objects"),
    (["--cameras", "top,left"], "--cameras"),
    (["--image-size", "0"], "--image-size"),
    (["--image-size", "65"], "--image-size: image_size must be a multiple of 4"),
    (
        ["--arena", "ycb", "--ycb-root", str(REPO.parent / "shared" / "ycb"), "--geometry", "ood"],
        "--geometry: geometry 'ood' shapes blocks only",
    ),
    (["--pushes", "zero"], "--pushes"),
    (["--arena", "ycb", "--ycb-root", "/nonexistent/ycb"], "--ycb-root"),
    (["--arena", "moon"], "--arena"),
    (["--workers", "0"], "--workers"),
    (["--ray-address", "auto"], "--ray-address"),
    (["--backend", "mars"], "--backend"),
]


@pytest.mark.parametrize("args, option", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(args, option, tmp_path, capsys):
    out = tmp_path / "new"
    try:
        code = collect_main([*args, "--out", str(out)])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and option in err and "Traceback" not in err, err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_out_that_is_a_file_or_not_empty(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("mine")
    assert collect_main(["--out", str(a_file)]) == 2
    assert "is a file" in capsys.readouterr().err and a_file.read_text() == "mine"
    full = tmp_path / "full"
    full.mkdir()
    (full / "notes.txt").write_text("mine")
    assert collect_main(["--out", str(full)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not empty" in err and "--resume" in err
    assert [p.name for p in full.iterdir()] == ["notes.txt"]


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path):
    done = run_collect(["--objects", "9", "--out", str(tmp_path / "x")], timeout=60)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert done.stdout == "" and not (tmp_path / "x").exists()


def test_progress_bar_on_a_terminal_and_lines_otherwise():
    stats = EpisodeStats(index=0, seed=1, objects=3, attempts=12, executed=10, sim_seconds=30.0, wall_seconds=3.0)

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    plain, tty = io.StringIO(), Terminal()
    for stream in (plain, tty):
        progress = Progress(total=4, already_done=1, pushes_per_episode=10, stream=stream)
        progress.update(stats)
        progress.close()
    line = plain.getvalue()
    assert line.count("\n") == 1 and "2/4 episodes" in line and "10 pushes (2 rejected)" in line and "ETA 0:00:" in line
    bar = tty.getvalue()
    assert bar.startswith("\r[############------------] 2/4 episodes") and "pushes/s" in bar and bar.endswith("\n")


@pytest.mark.parametrize(("sent", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_or_sigterm_keeps_finished_episodes_and_prints_the_command_that_continues(
    reference, tmp_path, sent, code
):
    """SIGTERM (what a scheduler or `timeout` sends) is answered as Ctrl-C is, with its own exit code."""
    out = tmp_path / "data"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.collect", *RUN, "--out", str(out)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as at a terminal: a shell without job control starts background jobs with SIGINT ignored,
        # which the child would inherit, and then no Ctrl-C reaches it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 180
    while not (out / S.partial_name(1)).exists():
        assert proc.poll() is None and time.monotonic() < deadline, "collect ended before episode 1 started"
        time.sleep(0.02)
    proc.send_signal(sent)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and not list(out.glob(S.PARTIAL_GLOB))
    assert [e["file"] for e in index_episodes(out)] == [S.episode_name(0)]
    command = err.strip().splitlines()[-1].split()
    assert command == ["python", "-m", "kinet_manip.collect", "--out", str(out), "--resume"]
    again = run_collect(command[3:])
    assert again.returncode == 0, again.stderr
    assert decoded(out) == decoded(reference)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_ctrl_c_at_a_terminal_with_workers_stops_every_process_and_keeps_what_finished(tmp_path):
    """Ctrl-C reaches the whole process group: the collecting process and its forked worker."""
    out = tmp_path / "data"
    args = ["--episodes", "6", "--pushes", "20", "--seed", "4", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.collect", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 180
    while not (list(out.glob(S.EPISODE_GLOB)) and list(out.glob(S.PARTIAL_GLOB))):  # one finished, one in progress
        assert proc.poll() is None and time.monotonic() < deadline, "collect ended before the signal"
        time.sleep(0.02)
    workers = _workers_of(proc.pid)
    assert len(workers) == 1
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].split()[3:] == ["--out", str(out), "--resume"]
    deadline = time.monotonic() + 5
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers)
    finals = sorted(p.name for p in out.glob(S.EPISODE_GLOB))
    for name in finals:  # every file under a final name reads completely; one may be unlisted (the resume adopts it)
        read_raw(out / name)
    assert finals and {e["file"] for e in index_episodes(out)} <= set(finals)
    resumed = run_collect(["--out", str(out), "--resume"])
    assert resumed.returncode == 0, resumed.stderr
    assert len(index_episodes(out)) == 6 and not list(out.glob(S.PARTIAL_GLOB))
    assert {e["file"] for e in index_episodes(out)} >= set(finals)  # nothing that finished was lost


def test_resume_reads_the_settings_back_and_refuses_an_option_that_disagrees(reference, tmp_path, capsys):
    out = tmp_path / "data"
    shutil.copytree(reference, out)
    before = decoded(out)
    assert collect_main(["--out", str(out), "--resume"]) == 0  # nothing but the folder: its settings are read back
    assert "collecting 3 episodes x 2 pushes" in capsys.readouterr().out and decoded(out) == before
    assert collect_main(["--out", str(out), "--resume", "--pushes", "6"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pushes: 2 there, 6 now" in err
    assert len(index_episodes(out)) == 3 and decoded(out) == before


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads /proc")
def test_the_collecting_process_has_one_thread_when_it_forks_its_workers_unless_the_user_chose():
    """Forking is sound from a process with one thread (collection.local_pool); numpy's and scipy's
    OpenBLAS would start a pool each at import."""
    code = (
        "import os; import kinet_manip.collect;"
        "from kinet_manip.collection.episode import import_episode_code; import_episode_code();"
        "print(os.environ['OPENBLAS_NUM_THREADS'], len(os.listdir('/proc/self/task')))"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    assert subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout.split() == ["1", "1"]
    env["OPENBLAS_NUM_THREADS"] = "2"
    threads = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    assert threads[0] == "2" and int(threads[1]) > 1
