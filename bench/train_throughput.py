"""Training throughput: samples/s, FLOPs and the share of this machine's peak, where a step's time
goes, and the same measured for older code in the same run.

Floor, measured in the same rounds of the same process: a step of the keypoint autoencoder alone; the
whole KINet step's cost is reported as a multiple of it (target: at most 1.5x). Beside it, each
version's samples/s against the last version named (--against; this tree without it), measured in
the same run, and GFLOP/s against a dense-kernel peak measured between the rounds.

    .venv/bin/python bench/train_throughput.py --data logs/blocks3to5 [--against REV ...] [--threads 1]
    .venv/bin/python bench/train_throughput.py --data logs/blocks3to5 --against .@float32 HEAD~3
    .venv/bin/python bench/train_throughput.py --quick   # --batch-size 8 --steps 2 --rounds 1; without
                                                         # --data, on 3 small episodes it collects

Each code version runs in its own process (`--serve`, this file with that version's package first on
the path; older versions come from `git archive REV`, `.` is this tree, `@float32` or `@bfloat16`
after it sets that version's --precision), holding its model and batches; the parent asks
each in turn for one round, so machine noise hits every version alike. A round is --steps optimizer
steps on the trainer's batches (runs of TrainConfig.window consecutive pushes, so that L_ctr's
negatives, L_rollout and the frames two transitions share cost what they cost in training) of:

- the whole model (KINet's full loss), and
- the floor, the keypoint autoencoder alone (f_kp, the transport bottleneck, the decoder): the part any
  keypoint model pays. The target is that the whole model costs at most 1.5x it.

FLOPs per step are torch's FlopCounterMode over one forward and backward (convolutions and matrix
products; elementwise work is not counted). The peak is the best rate this process reaches on dense
kernels of the model's shapes (a 3x3 convolution of 32 channels on 32 x 32 maps, channels-last, and a
1024 x 1024 matrix product) in the version's precision, measured between the rounds on the same threads.
The profile sorts the version's own step (torch.profiler, self time per operator) into what it is spent
on; what the operators do not account for is Python and the autograd engine. Data loading is the
trainer's DataLoader over the same batches, timed apart.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent
# Written out, not imported: `--serve` runs this file against older packages, which may lack them.
KINET_MODELS = ("kinet", "kinet-deterministic", "kinet-no-ctr", "vcdn")
PRECISIONS = ("auto", "float32", "bfloat16")

# Operator name fragments per category of the profile, first match wins.
CATEGORIES = (
    ("convolutions", ("convolution", "conv2d")),
    ("normalisation", ("group_norm", "batch_norm", "instance_norm")),
    ("replicate padding", ("replication_pad",)),
    ("upsampling", ("upsample",)),
    ("linear layers (graph, IN)", ("aten::mm", "aten::addmm", "aten::bmm", "aten::linear")),
    ("optimizer", ("optimizer", "adam", "_foreach")),
    ("copies and indexing", ("copy_", "aten::cat", "index", "clone", "gather", "scatter", "unique", "repeat")),
)
# --quick: these instead of the defaults (options given still win).
QUICK = {"batch_size": 8, "steps": 2, "rounds": 1}


def dense_peak(threads: int, dtype: torch.dtype) -> float:
    """GFLOP/s of the best dense kernel of the model's shapes on `threads` threads, in `dtype`."""
    torch.set_num_threads(threads)
    x = torch.randn(40, 32, 32, 32).contiguous(memory_format=torch.channels_last).to(dtype)
    conv = torch.nn.Conv2d(32, 32, 3, padding=1).to(memory_format=torch.channels_last).to(dtype)
    a, b = torch.randn(1024, 1024, dtype=dtype), torch.randn(1024, 1024, dtype=dtype)
    rates = []
    with torch.no_grad():
        for f, flops in ((lambda: conv(x), 2 * 40 * 32 * 32 * 9 * 32 * 32), (lambda: a @ b, 2 * 1024**3)):
            f()
            t0 = time.perf_counter()
            for _ in range(5):
                f()
            rates.append(5 * flops / (time.perf_counter() - t0) / 1e9)
    return max(rates)


# --- one code version, serving rounds (`--serve`) ---------------------------------------------------
class Version:
    """A model, optimizer and fixed batches of the package that is first on sys.path."""

    def __init__(
        self, data: str, batch_size: int, steps: int, keypoints: int, threads: int, model: str, precision: str
    ) -> None:
        from kinet_manip.data.dataset import PushTransitions
        from kinet_manip.data.episodes import episode_files
        from kinet_manip.learn import trainer
        from kinet_manip.learn.config import TrainConfig
        from kinet_manip.learn.trainer import epoch_order
        from kinet_manip.model.config import KINetConfig
        from kinet_manip.model.kinet import KINet

        torch.set_num_threads(threads)
        torch.set_flush_denormal(True)
        window = TrainConfig.window
        files = episode_files(data, require=True, what="--data")
        per_episode = PushTransitions(files[:1], camera="top").lengths[0]
        needed = -(-steps * batch_size // max(1, per_episode - per_episode % window)) + 1
        self.dataset = PushTransitions(files[:needed], camera="top")
        self.order = epoch_order(self.dataset.lengths, seed=0, epoch=0, batch_size=batch_size, window=window)[:steps]
        if len(self.order) < steps:
            raise SystemExit(f"--data {data}: {len(self.order)} batches of {batch_size}, fewer than --steps {steps}")
        self.batches = [self._batch(idx) for idx in self.order]
        torch.manual_seed(0)
        self.model = KINet(KINetConfig(model=model, keypoints=keypoints, image_size=self.dataset.image_size[0]))
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=1e-4)
        # Versions before the floor took episode and t detected every frame of both halves.
        self.floor_takes_runs = len(inspect.signature(self.model.autoencoder_step).parameters) >= 4
        self.batch_size = batch_size
        # The trainer's arithmetic: versions from before TrainConfig.precision trained in float32.
        resolve = getattr(trainer, "resolve_precision", None)
        self.precision = resolve(precision, torch.device("cpu"), False) if resolve else "float32"
        self.rate(True, self.batches[:2])  # warm-up: the allocator and the kernels' first calls
        self.rate(False, self.batches[:2])

    def _batch(self, idx: list[int]) -> tuple[torch.Tensor, ...]:
        items = [self.dataset[i] for i in idx]
        tensors = [torch.stack([it[k] for it in items]) for k in ("It", "It1", "u")]
        return (*tensors, *(torch.tensor([it[k] for it in items]) for k in ("episode", "t")))

    def step(self, whole: bool, batch: tuple[torch.Tensor, ...]) -> None:
        It, It1, u, episode, t = batch
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.precision == "bfloat16"):
            if whole:
                loss = self.model(It, It1, u, episode, t).losses["total"]
            elif self.floor_takes_runs:
                loss = self.model.autoencoder_step(It, It1, episode, t)
            else:
                loss = self.model.autoencoder_step(It, It1)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()

    def rate(self, whole: bool, batches: list | None = None) -> float:
        batches = self.batches if batches is None else batches
        self.model.train()
        t0 = time.perf_counter()
        for batch in batches:
            self.step(whole, batch)
        return len(batches) * self.batch_size / (time.perf_counter() - t0)

    def flops(self, whole: bool) -> int:
        from torch.utils.flop_counter import FlopCounterMode

        with FlopCounterMode(display=False) as counter:
            self.step(whole, self.batches[0])
        return counter.get_total_flops()

    def profile(self, steps: int = 3) -> dict[str, float]:
        """Milliseconds per whole step by category (module docstring), and the wall time per step."""
        from torch.profiler import ProfilerActivity, profile

        batches = self.batches[:steps]
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            t0 = time.perf_counter()
            for batch in batches:
                self.step(True, batch)
            wall = time.perf_counter() - t0
        spent: dict[str, float] = {name: 0.0 for name, _ in CATEGORIES}
        spent["other operators (Gaussian maps, transport, softmax, losses)"] = 0.0
        for event in prof.key_averages():
            name = event.key.lower()
            if "profilerstep" in name or name.startswith("autograd::engine"):
                continue
            category = next(
                (c for c, parts in CATEGORIES if any(p in name for p in parts)),
                "other operators (Gaussian maps, transport, softmax, losses)",
            )
            spent[category] += event.self_cpu_time_total / 1e3 / len(batches)
        wall_ms = 1e3 * wall / len(batches)
        spent["Python and the autograd engine (wall minus operators)"] = max(0.0, wall_ms - sum(spent.values()))
        return {"wall_ms": wall_ms, **spent}

    def loading_ms(self) -> float:
        """Milliseconds per batch of the trainer's DataLoader over the same batches (cache warm)."""
        from torch.utils.data import DataLoader

        from kinet_manip.data.dataset import collate_transitions

        loader = DataLoader(self.dataset, batch_sampler=self.order, collate_fn=collate_transitions)
        t0 = time.perf_counter()
        for _ in loader:
            pass
        return 1e3 * (time.perf_counter() - t0) / len(self.order)


def serve(args: argparse.Namespace) -> None:
    """Answer the parent's commands on stdin with one JSON line each."""
    version = Version(args.data, args.batch_size, args.steps, args.keypoints, args.threads, args.model, args.precision)
    size = version.dataset.image_size[0]
    print(
        json.dumps(
            {
                "flops_whole": version.flops(True),
                "flops_floor": version.flops(False),
                "image_size": size,
                "precision": version.precision,
                "parameters": sum(p.numel() for p in version.model.parameters()),
            }
        ),
        flush=True,
    )
    for line in sys.stdin:
        command = line.strip()
        if command == "round":
            answer = {"whole": version.rate(True), "floor": version.rate(False)}
        elif command == "profile":
            answer = version.profile()
        elif command == "loading":
            answer = {"loading_ms": version.loading_ms()}
        else:
            break
        print(json.dumps(answer), flush=True)


# --- the parent ---------------------------------------------------------------------------------------
class Child:
    def __init__(self, label: str, tree: Path, args: argparse.Namespace, precision: str) -> None:
        self.label = label
        env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": str(args.threads)}
        command = [
            sys.executable,
            str(HERE),
            "--serve",
            "--data",
            str(Path(args.data).resolve()),
            "--batch-size",
            str(args.batch_size),
            "--steps",
            str(args.steps),
            "--keypoints",
            str(args.keypoints),
            "--threads",
            str(args.threads),
            "--model",
            args.model,
            "--precision",
            precision,
        ]
        self.process = subprocess.Popen(
            command, cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.info = self._answer()
        self.rounds: list[dict] = []

    def _answer(self) -> dict:
        line = self.process.stdout.readline()
        if not line:
            raise SystemExit(f"{self.label}: the benchmark process ended (exit code {self.process.wait()})")
        return json.loads(line)

    def ask(self, command: str) -> dict:
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        return self._answer()

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait()


def extract(revision: str, into: Path) -> Path:
    """The package (kinet_manip/) of `revision` in a folder of its own (git archive)."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", revision, "kinet_manip"], capture_output=True, check=False
    )
    if archive.returncode != 0:
        raise SystemExit(f"--against {revision}: {archive.stderr.decode().strip()}")
    tree = Path(tempfile.mkdtemp(dir=into))
    archive_file = tree / "archive.tar"
    archive_file.write_bytes(archive.stdout)
    with tarfile.open(archive_file) as tar:
        tar.extractall(tree, filter="data")
    archive_file.unlink()
    return tree


def small_dataset(out: Path) -> Path:
    """--quick without --data: 3 episodes of 8 pushes (3 blocks, top camera, 32 px) written into `out`,
    as many as 2 steps of batch 8 in runs of 4 take (Version)."""
    import kinet_manip  # noqa: F401  (MUJOCO_GL before mujoco)
    from kinet_manip.collection.config import CollectConfig
    from kinet_manip.collection.episode import write_episode
    from kinet_manip.sim.config import WorldConfig

    config = CollectConfig(WorldConfig(cameras=("top",), image_size=32), episodes=3, pushes=8, seed=2)
    out.mkdir(parents=True, exist_ok=True)
    for index in range(config.episodes):
        write_episode(config, index, out)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="a dataset to train on (required, except with --quick)")
    p.add_argument(
        "--against",
        nargs="*",
        default=[],
        metavar="REV[@PRECISION]",
        help="other versions measured in the same run: git revisions, or . for this tree",
    )
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--keypoints", type=int, default=10, help="10, the shipped models'")
    p.add_argument("--model", default="kinet", choices=KINET_MODELS)
    p.add_argument(
        "--precision",
        default="auto",
        choices=PRECISIONS,
        help="the image part's arithmetic, as train --precision (versions without that option: float32)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a check in seconds: --batch-size 8 --steps 2 --rounds 1; without --data, 3 small episodes "
        "are collected to train on",
    )
    p.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.quick:
        args = p.parse_args(namespace=argparse.Namespace(**QUICK))
    if args.serve:
        serve(args)
        return
    if args.data is None and not args.quick:
        p.error("--data is required (a dataset to train on), except with --quick")
    with tempfile.TemporaryDirectory() as tmp:
        if args.data is None:
            args.data = str(small_dataset(Path(tmp) / "data"))
        children = [Child("this tree", ROOT, args, args.precision)]
        for spec in args.against:
            rev, _, precision = spec.partition("@")
            if precision and precision not in PRECISIONS:
                raise SystemExit(f"--against {spec}: the precision after @ must be one of {', '.join(PRECISIONS)}")
            tree = ROOT if rev == "." else extract(rev, Path(tmp))
            children.append(Child("this tree" if rev == "." else rev, tree, args, precision or args.precision))
        dtypes = {"float32": torch.float32, "bfloat16": torch.bfloat16}
        peaks: dict[str, list[float]] = {c.info["precision"]: [] for c in children}
        for _ in range(args.rounds):
            for name in peaks:
                peaks[name].append(dense_peak(args.threads, dtypes[name]))
            for child in children:
                child.rounds.append(child.ask("round"))
        peak = {name: max(rates) for name, rates in peaks.items()}
        profile = children[0].ask("profile")
        loading = children[0].ask("loading")["loading_ms"]
        for child in children:
            child.close()
    info = children[0].info
    print(
        f"{args.model}, {info['image_size']} px, batch {args.batch_size}, {args.keypoints} keypoints, "
        f"{info['parameters']:,} parameters, "
        f"CPU, {args.threads} thread(s); median of {args.rounds} rounds of {args.steps} steps; dense peak "
        + ", ".join(f"{v:.1f} GFLOP/s in {k}" for k, v in peak.items())
        + "\n"
    )
    base = statistics.median(r["whole"] for r in children[-1].rounds)
    print(
        "| code | precision | step | samples/s | GFLOP per step | GFLOP/s | share of peak | cost vs autoencoder | vs "
        + children[-1].label
        + " |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for child in children:
        whole, floor = (statistics.median(r[k] for r in child.rounds) for k in ("whole", "floor"))
        for name, rate, flops in (
            ("autoencoder (floor)", floor, child.info["flops_floor"]),
            ("whole KINet", whole, child.info["flops_whole"]),
        ):
            gflops = flops / args.batch_size * rate / 1e9
            ratio = f"{floor / whole:.2f}x (target at most 1.5x)" if name == "whole KINet" else "1.00x"
            speed = f"{whole / base:.2f}x" if name == "whole KINet" else ""
            precision = child.info["precision"]
            print(
                f"| {child.label} | {precision} | {name} | {rate:.1f} | {flops / 1e9:.2f} | {gflops:.1f} "
                f"| {gflops / peak[precision]:.0%} "
                f"| {ratio} | {speed} |"
            )
    print(
        "\nWhere a whole step of this tree goes "
        f"(torch.profiler, {profile['wall_ms']:.0f} ms per step under the profiler; "
        f"data loading timed apart):\n"
    )
    print("| part | ms per step | share |\n|---|---|---|")
    for name, ms in profile.items():
        if name != "wall_ms":
            print(f"| {name} | {ms:.1f} | {ms / profile['wall_ms']:.0%} |")
    print(
        f"| data loading (the trainer's DataLoader, cache warm) | {loading:.1f} | {loading / profile['wall_ms']:.0%} |"
    )


if __name__ == "__main__":
    main()
