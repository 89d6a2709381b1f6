"""Collection benchmark: logging overhead, bytes per push, and throughput with 1 and 2 workers.

Floors, each measured in the same run: for the logging overhead, the same episodes recorded into a
NullSink (no logging); for collection with logging, bench/push_throughput.py's push loop on each
episode's own world and pushes (target: within 10%); for 2 workers, a 1-worker `collect` command
(target: at least 1.8x). Bytes per push are absolute.

    .venv/bin/python bench/collect_logging.py [--episodes 2] [--pushes 90] [--repeats 2] [--worker-episodes 8]
    .venv/bin/python bench/collect_logging.py --parts [--repeats 2]   # where a logged episode's time goes, by part
    .venv/bin/python bench/collect_logging.py --workers-only [--repeats 6]   # only 1 against 2 workers
    .venv/bin/python bench/collect_logging.py --quick   # --episodes 1 --pushes 5 --repeats 1 --worker-episodes 2

Both cameras at 64x64, 3 blocks. Logging overhead: the same episodes (same seeds) recorded into a
NullSink and into MCAP files, alternating, in this process; the no-logging time is the floor, and
pushes/s of each is collection's rate on one core, each episode's world built as collect builds it.
Interleaved with those, bench/push_throughput.py's push loop on each episode's own world and pushes
(the same seeds, so the same physics), the rate collection with logging is held to (target: within 10%).
Workers: whole collect commands (process start included) of --worker-episodes x --pushes pushes into
fresh folders with 1 and 2 worker processes; the 1-worker rate is the floor of the 2-worker ratio
(target: at least 1.8x on two cores); beside them, two independent 1-worker commands of half the
episodes each, started together: what two processes that share nothing reach on this machine.
--parts times each part of one logged episode where it is called; collection's own work (all but the
parts the push loop does too) is reported against those shared parts, in the same episode.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
from push_throughput import measure as push_rate  # bench/ is this script's folder

import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
from kinet_manip.collection.config import CollectConfig
from kinet_manip.collection.episode import NullSink, episode_seed, record_episode, write_episode
from kinet_manip.data import schema as S
from kinet_manip.data.episodes import episode_files
from kinet_manip.data.reader import read_raw
from kinet_manip.sim.config import WorldConfig


def overhead(config: CollectConfig, repeats: int, tmp: Path) -> dict:
    """Per episode, back to back: the push loop on the episode's own world and pushes (its seeds), the
    episode into a NullSink and into MCAP (those two in alternating order). Ratios are taken within each
    triple and their median reported, since this machine's speed drifts by more than the effects measured."""
    record_episode(config, 0, lambda meta: NullSink())  # first calls and imports out of the timings
    null, logged, pushed = [], [], []
    for r in range(repeats):
        out = tmp / f"overhead_{r}"
        out.mkdir(exist_ok=True)
        for i in range(config.episodes):
            seed = episode_seed(config.seed, i)  # the episode's own world and pushes, with no episode around them
            pushed.append(
                config.pushes
                / push_rate(config.pushes, seed=seed, policy_seed=[seed, 2], warm_up=False)["pushes_per_s"]
            )
            for which in (0, 1) if (r + i) % 2 == 0 else (1, 0):
                t0 = time.perf_counter()
                if which == 0:
                    record_episode(config, i, lambda meta: NullSink())
                    null.append(time.perf_counter() - t0)
                else:
                    write_episode(config, i, out)
                    logged.append(time.perf_counter() - t0)
    null, logged, pushed = np.array(null), np.array(logged), np.array(pushed)
    per_push = config.pushes  # attempts; the random policy's are all executed here
    return {
        "null_s": float(null.sum()),
        "logged_s": float(logged.sum()),
        "overhead": float(np.median(logged / null) - 1),
        "null_rate": per_push / float(np.median(null)),
        "logged_rate": per_push / float(np.median(logged)),
        "push_rate": per_push / float(np.median(pushed)),
        "logged_vs_push": float(np.median(pushed / logged) - 1),
    }


def sizes(folder: Path, cameras: tuple[str, ...]) -> dict:
    pushes = image_bytes = files = 0
    for path in episode_files(folder):
        raw = read_raw(path)
        pushes += sum(1 for m in raw.messages if m.topic == S.PUSH_TOPIC and json.loads(m.data)["executed"])
        image_bytes += sum(len(m.data) for m in raw.messages if m.topic in {S.image_topic(c) for c in cameras})
        files += path.stat().st_size
    return {"png_per_push_per_camera": image_bytes / pushes / len(cameras), "file_per_push": files / pushes}


def _collect_command(args: list[str], out: Path, err) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "kinet_manip.collect", *args, "--out", str(out)], stdout=subprocess.DEVNULL, stderr=err
    )


def timed_collect(args: list[str], out: Path) -> dict[str, float]:
    """Run one `collect` command into `out`, watching the folder every 10 ms: seconds from the command's
    start to its first episode file (process start), to the last episode's end, and to the command's
    end; the tail, from the second-to-last episode's end to the last's (with two workers, the time
    one process was left working alone); and each episode's wall time, from its .partial file to its
    final name."""
    seen: dict[str, float] = {}
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = _collect_command(args, out, err)
        while proc.poll() is None:
            if out.is_dir():
                for name in os.listdir(out):
                    seen.setdefault(name, time.perf_counter() - t0)
            time.sleep(0.01)
        total = time.perf_counter() - t0
        _check(proc, err)
    starts = sorted(t for name, t in seen.items() if name.endswith(".partial"))
    ends = sorted(t for name, t in seen.items() if fnmatch(name, S.EPISODE_GLOB))
    episodes = [
        seen[S.episode_name(i)] - seen[S.partial_name(i)]
        for i in range(len(ends))
        if S.episode_name(i) in seen and S.partial_name(i) in seen
    ]
    return {
        "start": starts[0],
        "end": ends[-1],
        "total": total,
        "tail": ends[-1] - ends[-2] if len(ends) > 1 else 0.0,
        "episodes": episodes,
    }


def timed_pair(args: list[list[str]], outs: list[Path]) -> float:
    """Seconds until two independent one-worker `collect` commands, started together, have both ended."""
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        procs = [_collect_command(a, o, err) for a, o in zip(args, outs)]
        for proc in procs:
            proc.wait()
        total = time.perf_counter() - t0
        for proc in procs:
            _check(proc, err)
    return total


def _check(proc: subprocess.Popen, err) -> None:
    if proc.returncode != 0:
        err.seek(0)
        raise SystemExit(f"collect failed: {err.read().decode()}")


def _episodes(out: Path) -> list[dict]:
    return json.loads((out / S.DATASET_INDEX).read_text())["episodes"]


def workers(config: CollectConfig, tmp: Path, episodes: int, repeats: int) -> dict:
    """pushes/s of whole `python -m kinet_manip.collect` runs (process start included): 1 worker, 2
    workers, and two independent 1-worker commands of half the episodes each, started together (no
    pool, no shared episodes, no bookkeeping between them; the halves use seeds --seed and --seed + 1,
    so as much work, not the same episodes). Rotated `repeats` times; the median of each, of the
    ratios within each round, and the medians of each side's process start, tail and exit
    (timed_collect), with the one-worker episodes' wall and simulated times."""
    rates: dict[int | str, list[float]] = {1: [], 2: [], "pair": []}
    simulated: list[float] = []
    times: dict[int, list[dict]] = {1: [], 2: []}
    base = ["--pushes", str(config.pushes), "--cameras", ",".join(config.world.cameras)]
    kinds: list[int | str] = [1, 2, "pair"]
    for r in range(repeats):
        for n in kinds[r % 3 :] + kinds[: r % 3]:
            out = tmp / f"workers_{n}_{r}"
            if n == "pair":
                halves = [out / "a", out / "b"]
                args = [
                    [*base, "--episodes", str(k), "--seed", str(config.seed + j)]
                    for j, k in enumerate((episodes - episodes // 2, episodes // 2))
                ]
                total = timed_pair(args, halves)
                rates[n].append(sum(e["executed"] for h in halves for e in _episodes(h)) / total)
                continue
            t = timed_collect(
                [*base, "--episodes", str(episodes), "--seed", str(config.seed), "--workers", str(n)], out
            )
            times[n].append(t)
            episodes_done = _episodes(out)
            rates[n].append(sum(e["executed"] for e in episodes_done) / t["total"])
            if n == 1:
                simulated += [e["sim_seconds"] for e in episodes_done]
    pairs = np.array(rates[2]) / np.array(rates[1])
    bound = np.array(rates["pair"]) / np.array(rates[1])
    phases = {
        n: {k: float(np.median([t[k] for t in times[n]])) for k in ("start", "tail")}
        | {"exit": float(np.median([t["total"] - t["end"] for t in times[n]]))}
        for n in (1, 2)
    }
    return {
        1: float(np.median(rates[1])),
        2: float(np.median(rates[2])),
        "ratio": float(np.median(pairs)),
        "pairs": pairs.tolist(),
        "bound": float(np.median(bound)),
        "bounds": bound.tolist(),
        "phases": phases,
        "episode_s": [e for t in times[1] for e in t["episodes"]],
        "simulated_s": simulated,
    }


# --quick: these instead of the defaults (options given still win); 2 episodes, so 2 workers have one each.
QUICK = {"episodes": 1, "pushes": 5, "repeats": 1, "worker_episodes": 2}
SAMPLE = "sample the push (policy)"
# What the push loop does too; the rest of a logged episode is collection's own work.
SHARED_PARTS = ("execute (physics)", "plan (IK, contact checks)", "render colour", SAMPLE)


def parts(config: CollectConfig, tmp: Path) -> dict[str, float]:
    """ms per push of each part of one logged episode (the second of two, so first calls are out):
    each method below timed where it is called, the rest of the episode as "other"."""
    import functools

    from kinet_manip.control.policy import RandomPushPolicy
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.data.writer import EpisodeWriter
    from kinet_manip.sim.world import PushWorld

    spent: dict[str, float] = {}
    timed = [
        (PushWorld, "__init__", "build the world"),
        (Pusher, "plan", "plan (IK, contact checks)"),
        (Pusher, "execute", "execute (physics)"),
        (PushWorld, "render", "render colour"),
        (PushWorld, "segmentation", "render segmentation"),
        (RandomPushPolicy, "sample", SAMPLE),
    ]
    # The writer queues each message and writes them together (EpisodeWriter.flush, at finish; a
    # 64 px episode's queue stays under FLUSH_BYTES, so no flush is timed inside a queueing call too).
    timed += [(EpisodeWriter, name, "queue messages") for name in ("control", "objects", "image", "push")]
    timed += [(EpisodeWriter, "flush", "write messages (build, PNG, MCAP)")]
    originals = [(cls, name, getattr(cls, name)) for cls, name, _ in timed]

    def timer(f, label):
        @functools.wraps(f)
        def wrapped(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                spent[label] = spent.get(label, 0.0) + time.perf_counter() - t0

        return wrapped

    one = CollectConfig(config.world, episodes=1, pushes=config.pushes, seed=config.seed)
    write_episode(one, 0, tmp)
    try:
        for cls, name, label in timed:
            setattr(cls, name, timer(getattr(cls, name), label))
        t0 = time.perf_counter()
        write_episode(one, 1, tmp)
        total = time.perf_counter() - t0
    finally:
        for cls, name, f in originals:
            setattr(cls, name, f)
    spent["other"] = total - sum(spent.values())
    return {label: 1e3 * v / one.pushes for label, v in sorted(spent.items(), key=lambda kv: -kv[1])} | {
        "total": 1e3 * total / one.pushes
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--pushes", type=int, default=90, help="pushes per episode (default 90, collect's)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument(
        "--worker-episodes", type=int, default=8, help="episodes of --pushes pushes per worker comparison (default 8)"
    )
    p.add_argument("--parts", action="store_true", help="only: time each part of one logged episode")
    p.add_argument("--workers-only", action="store_true", help="only: whole collect commands with 1 and 2 workers")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a check in seconds: --episodes 1 --pushes 5 --repeats 1 --worker-episodes 2 (with --parts too)",
    )
    args = p.parse_args()
    if args.quick:
        args = p.parse_args(namespace=argparse.Namespace(**QUICK))
    config = CollectConfig(
        WorldConfig(cameras=("top", "angled"), image_size=64), episodes=args.episodes, pushes=args.pushes, seed=11
    )
    if args.parts:
        with tempfile.TemporaryDirectory() as tmp_name:
            runs = [parts(config, Path(tmp_name)) for _ in range(args.repeats)]
        ms = {label: float(np.median([r[label] for r in runs])) for label in runs[0]}
        print(
            f"logged episodes of {config.pushes} pushes, 3 blocks, both cameras at 64x64, "
            f"{args.repeats} repeats (medians)\n\n"
            "| part | ms / push | share |\n|---|---|---|"
        )
        for label, v in ms.items():
            print(f"| {label} | {v:.2f} | {100 * v / ms['total']:.0f}% |")
        # Both sides timed in the same episode, a push at a time, so the machine's drift cancels.
        own = [r["total"] - sum(r[k] for k in SHARED_PARTS) for r in runs]
        against = [r["total"] / (r["total"] - o) for r, o in zip(runs, own)]
        print(
            f"\ncollection's own work (all but {', '.join(SHARED_PARTS)}): "
            f"{', '.join(f'{o:.2f}' for o in own)} ms a push;"
            f" collection against those pushes alone: {', '.join(f'{1 / a - 1:+.1%}' for a in against)}"
            f" (median {float(np.median([1 / a - 1 for a in against])):+.1%}; target: within 10%)"
        )
        return
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if not args.workers_only:
            o = overhead(config, args.repeats, tmp)
            s2 = sizes(tmp / "overhead_0", config.world.cameras)
            one_cam = CollectConfig(
                WorldConfig(cameras=("top",), image_size=64), episodes=1, pushes=args.pushes, seed=11
            )
            write_episode(one_cam, 0, tmp)
            s = sizes(tmp, one_cam.world.cameras)
        w = workers(config, tmp, args.worker_episodes, args.repeats)
    shown = (
        f"{args.worker_episodes} x {config.pushes}-push collect commands"
        if args.workers_only
        else f"{config.episodes} episodes x {config.pushes} pushes"
    )
    print(f"{shown}, 3 blocks, both cameras at 64x64, {args.repeats} repeats\n")
    print("| measure | value |\n|---|---|")
    if not args.workers_only:
        print(f"| episode time without logging (floor) | {o['null_s']:.1f} s (median {o['null_rate']:.2f} pushes/s) |")
        print(f"| episode time with MCAP logging | {o['logged_s']:.1f} s (median {o['logged_rate']:.2f} pushes/s) |")
        print(f"| logging overhead, median of episode pairs | {o['overhead'] * 100:+.1f}% (target at most 5%) |")
        print(f"| pushes on one world, no episodes (push_throughput) | median {o['push_rate']:.2f} pushes/s |")
        print(
            "| collection with logging against those pushes, median of triples | "
            f"{o['logged_vs_push'] * 100:+.1f}% (target: within 10%) |"
        )
        print(
            "| PNG bytes per push per camera (top only / top + angled) | "
            f"{s['png_per_push_per_camera']:.0f} / {s2['png_per_push_per_camera']:.0f} |"
        )
        print(
            "| file bytes per push, all topics (1 camera / 2 cameras) | "
            f"{s['file_per_push']:.0f} / {s2['file_per_push']:.0f} |"
        )
    print(f"| collect, {args.worker_episodes} x {config.pushes} pushes, 1 worker | {w[1]:.2f} pushes/s |")
    print(
        f"| collect, {args.worker_episodes} x {config.pushes} pushes, 2 workers | "
        f"{w[2]:.2f} pushes/s ({w['ratio']:.2f}x 1 worker, median of the rounds) |"
    )
    print(f"| the rounds, 2 workers against 1 | {', '.join(f'{r:.2f}x' for r in w['pairs'])} |")
    print(
        "| two independent 1-worker commands of "
        f"{args.worker_episodes - args.worker_episodes // 2} + {args.worker_episodes // 2} episodes at once, "
        "against 1 worker | "
        f"{w['bound']:.2f}x (median; rounds {', '.join(f'{r:.2f}x' for r in w['bounds'])}) |"
    )
    ph = w["phases"]
    print(f"| to the first episode file, 1 / 2 workers (medians) | {ph[1]['start']:.2f} / {ph[2]['start']:.2f} s |")
    print(f"| 2 workers: one process left working alone at the end (median) | {ph[2]['tail']:.2f} s |")
    print(
        "| from the last episode's end to the command's end, 1 / 2 workers | "
        f"{ph[1]['exit']:.2f} / {ph[2]['exit']:.2f} s |"
    )
    e, sim = np.array(w["episode_s"]), np.array(w["simulated_s"])
    print(
        f"| an episode's wall time, 1 worker, min / median / max (simulated {sim.min():.0f}-{sim.max():.0f} s each) | "
        f"{e.min():.2f} / {float(np.median(e)):.2f} / {e.max():.2f} s |"
    )


if __name__ == "__main__":
    main()
