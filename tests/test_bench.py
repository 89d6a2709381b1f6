"""Every benchmark in bench/ runs at its --quick size and prints the numbers it is meant to report.

Each script runs as `python bench/<script> --quick`, as `make bench-quick` runs it, with its temporary
files in the test's own folder; it must exit 0 and print its headline lines, the patterns in
HEADLINES. A new benchmark is picked up from the folder: it needs its entry there, and a line in the
Makefile's bench and bench-quick targets.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from conftest import REPO

pytestmark = pytest.mark.slow

BENCHES = sorted((REPO / "bench").glob("*.py"))
N = r"\d+\.\d+"  # a number as the benchmarks print them; nan and inf do not match
# Per script: lines its output must hold (re.MULTILINE, so ^ and $ are a line's ends).
HEADLINES = {
    "arm_pushes.py": (
        r"^sawyer: robot pixels at home \{'top': \d+, 'angled': \d+\}$",
        rf"^\| 0 \| {N} / {N} \| {N} \| {N} \| [^|]+ \|$",
    ),
    "collect_logging.py": (
        rf"^\| logging overhead, median of episode pairs \| [+-]{N}% \(target at most 5%\) \|$",
        rf"^\| collection with logging against those pushes, median of triples \| [+-]{N}% \(target: within 10%\) \|$",
        rf"^\| collect, 2 x 5 pushes, 2 workers \| {N} pushes/s \({N}x 1 worker, median of the rounds\) \|$",
    ),
    "ik_step.py": (
        rf"^\| full scene \| \d+ \| {N} \|$",
        rf"^\| arm alone \| \d+ \| {N} \|$",
        r"^largest joint difference at the end: \d\.\d\de[+-]\d+ rad$",
    ),
    "loader_throughput.py": (
        r"^reference: training at 80 samples/s; target >= 20x = 1600/s$",
        rf"^\| cached \(second pass\) \| \d+ \| {N} \| (yes|NO) \|$",
        rf"^\| DataLoader, the trainer's batches \(runs of 4\), 0 workers \| [1-9]\d* \| {N} \| (yes|NO) \|$",
    ),
    "plan_latency.py": (
        rf"^\| encode one image \(floor\) \| - \| {N} \| 1\.0x \|$",
        rf"^\| graphmpc \| 256 \| {N} \| {N}x \|$",
        rf"^\| whole step \| {N} \| 100% \|$",
    ),
    "push_throughput.py": (
        r"^\| executed \| [1-9]\d* \|$",
        rf"^\| pushes_per_s \| {N} \|$",
        rf"^\| ratio_to_floor \| {N} \|$",
    ),
    "render_frame.py": (
        rf"^colour: the calling thread alone takes {N}x the threaded time \(median of adjacent pairs\)$",
        rf"^segmentation: the calling thread alone takes {N}x the threaded time \(median of adjacent pairs\)$",
    ),
    "scale_out.py": (
        rf"^\| local \| 1 \| {N} \| 1\.00x \|$",
        rf"^\| local \| 2 \| {N} \| {N}x \|$",
    ),
    "train_throughput.py": (
        rf"^\| this tree \| \w+ \| autoencoder \(floor\) \| {N} \| {N} \| {N} \| \d+% \| 1\.00x \|  \|$",
        rf"^\| this tree \| \w+ \| whole KINet \| {N} \| {N} \| {N} \| \d+% \| {N}x \(target at most 1\.5x\) "
        rf"\| {N}x \|$",
    ),
}


def _recipe(makefile: str, target: str) -> str:
    match = re.search(rf"^{re.escape(target)}:.*\n((?:\t.*\n)+)", makefile, re.MULTILINE)
    assert match, f"no {target} target in the Makefile"
    return match.group(1)


def test_every_benchmark_has_its_headlines_and_make_targets():
    names = [path.name for path in BENCHES]
    assert sorted(HEADLINES) == names
    makefile = (REPO / "Makefile").read_text()
    full, quick = _recipe(makefile, "bench"), _recipe(makefile, "bench-quick")
    assert "--quick" not in full
    for name in names:
        assert f"bench/{name}" in full, f"make bench does not run bench/{name}"
        assert f"bench/{name} --quick" in quick, f"make bench-quick does not run bench/{name} --quick"


@pytest.mark.parametrize("script", BENCHES, ids=lambda path: path.name)
def test_benchmark_runs_quick_and_prints_its_headlines(script, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(script), "--quick"],
        cwd=REPO,
        env=dict(os.environ, TMPDIR=str(tmp_path)),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"{script.name} exited {proc.returncode}:\n{proc.stderr[-4000:]}"
    for pattern in HEADLINES[script.name]:
        assert re.search(pattern, proc.stdout, re.MULTILINE), (
            f"{script.name}: no line like {pattern!r} in\n{proc.stdout}"
        )
