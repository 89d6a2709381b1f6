"""A short push demo: a 3-block world, a few random pushes, what each did, and the images.

    python -m kinet_manip.demo [--pushes N] [--seed S] [--out DIR]

A quick look at the push primitive; `make demo` runs `python -m kinet_manip.collect`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from kinet_manip.errors import KinetError


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m kinet_manip.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--pushes", type=int, default=5, help="random pushes to execute (default 5)")
    parser.add_argument("--objects", type=int, default=3, help="blocks on the table, 1-5 (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="world and policy seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("logs/demo"), help="where the PNGs go (default logs/demo)")
    return parser.parse_args(argv)


def run(pushes: int, objects: int, seed: int, out: Path) -> None:
    from PIL import Image

    from kinet_manip.config import WorldConfig
    from kinet_manip.control.policy import RandomPushPolicy
    from kinet_manip.control.pusher import Pusher
    from kinet_manip.errors import ConfigError, PushRejected
    from kinet_manip.sim.world import PushWorld

    if pushes < 1:
        raise ConfigError(f"--pushes must be at least 1, got {pushes}")
    config = WorldConfig(objects=objects, image_size=64)
    t0 = time.perf_counter()
    with PushWorld(config, seed=seed) as world:
        pusher = Pusher(world)
        pusher.reset()
        print(f"world: {objects} blocks, seed {seed}, built in {time.perf_counter() - t0:.1f} s")
        for spec in world.objects:
            d = spec.describe()
            print(f"  {d['name']}: {d['kind']} {d['size'][0] * 100:.1f} x {d['size'][1] * 100:.1f} x {d['size'][2] * 100:.1f} cm, {d['mass'] * 1000:.0f} g")
        frames = [[world.render(c) for c in world.cameras]]
        policy, rng = RandomPushPolicy(), np.random.default_rng(seed)
        executed = 0
        t_push = time.perf_counter()
        for i in range(pushes):
            push = policy.sample(rng, world.objects, world.object_poses())
            try:
                result = pusher.push(push)
            except PushRejected as exc:
                print(f"push {i}: rejected: {exc.reason} ({exc.detail})")
                continue
            executed += 1
            moved = np.linalg.norm(result.objects_after[:, :2] - result.objects_before[:, :2], axis=1)
            track = result.tracking_mm()
            print(
                f"push {i}: {np.round(push.start * 100, 1).tolist()} -> {np.round(push.end * 100, 1).tolist()} cm "
                f"({push.length * 100:.1f} cm); objects moved {np.round(moved * 100, 1).tolist()} cm; "
                f"line error median {track['median']:.1f} mm, max {track['max']:.1f} mm"
            )
            frames.append([world.render(c) for c in world.cameras])
        elapsed = time.perf_counter() - t_push
        print(f"{executed}/{pushes} pushes executed in {elapsed:.2f} s ({pushes / elapsed:.2f} pushes/s, images included)")
        out.mkdir(parents=True, exist_ok=True)
        sheet = np.concatenate([np.concatenate(row, axis=0) for row in frames], axis=1)
        path = out / f"pushes_seed{seed}.png"
        Image.fromarray(np.kron(sheet, np.ones((3, 3, 1), dtype=np.uint8))).save(path)
        print(f"images (rows: {', '.join(world.cameras)}; one column per push): {path}")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    try:
        run(args.pushes, args.objects, args.seed, args.out)
    except KinetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
