# Two commands for a fresh machine: `make demo` and `make test`; each sets itself up.
PYTHON ?= python3
VENV ?= .venv
# torch is installed first, as the pinned build, so that pip does not pull a several-GB CUDA build
# as a dependency (docs/design.md). Override with e.g. TORCH=torch==2.9.1.
TORCH ?= torch==2.13.0
# robosuite is installed without its dependencies: it pins mink==0.0.5, which pins numpy<2 and with
# it an old rerun-sdk. What we use of it (models, arenas, camera utilities) needs only what
# pyproject.toml lists (README.md, set-up).
ROBOSUITE ?= robosuite==1.5.2
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl

.PHONY: demo model test test-fast lint bench bench-quick install clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q --no-deps "$(ROBOSUITE)"
	$(PY) -m pip install -q -e '.[viz,ray,dev]'
	touch $@

install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(PY) -m kinet_manip.demo

# A blocks model from nothing: the shipped model's data, KINet trained for 4 minutes, exported.
model: $(VENV)/.installed
	$(PY) -m kinet_manip.recipe

# One worker per core; a module's tests stay on one worker, so its shared fixtures are built once.
PYTEST_WORKERS ?= auto
PYTEST := $(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadscope

test: $(VENV)/.installed
	$(PYTEST)

test-fast: $(VENV)/.installed
	$(PYTEST) -m "not slow"

# ruff's lint and format check, configured in pyproject.toml; `ruff format .` applies the format.
lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# Every benchmark in bench/ at its full size (docs/benchmarks.md). The two that train read BENCH_DATA,
# collected on the first run (completed if cut short) with BENCH_COLLECT: the shipped blocks model's
# data. Another dataset: BENCH_DATA=DIR with the BENCH_COLLECT it was collected with.
BENCH_DATA ?= logs/blocks3to5
BENCH_COLLECT ?= --episodes 60 --pushes 30 --objects 3-5 --cameras top --seed 1
bench: $(VENV)/.installed
	$(PY) -m kinet_manip.collect $(BENCH_COLLECT) --resume --out $(BENCH_DATA)
	$(PY) bench/arm_pushes.py
	$(PY) bench/collect_logging.py
	$(PY) bench/ik_step.py
	$(PY) bench/loader_throughput.py
	$(PY) bench/plan_latency.py --checkpoint assets/models/kinet-blocks.pt
	$(PY) bench/push_throughput.py
	$(PY) bench/render_frame.py
	$(PY) bench/scale_out.py --data $(BENCH_DATA)
	$(PY) bench/train_throughput.py --data $(BENCH_DATA)

# Every benchmark at its --quick size: a check that each still runs (about two minutes in all on two
# busy cores), not numbers to keep. tests/test_bench.py runs the same.
bench-quick: $(VENV)/.installed
	$(PY) bench/arm_pushes.py --quick
	$(PY) bench/collect_logging.py --quick
	$(PY) bench/ik_step.py --quick
	$(PY) bench/loader_throughput.py --quick
	$(PY) bench/plan_latency.py --quick
	$(PY) bench/push_throughput.py --quick
	$(PY) bench/render_frame.py --quick
	$(PY) bench/scale_out.py --quick
	$(PY) bench/train_throughput.py --quick

clean:
	rm -rf $(VENV) logs/demo-* logs/model-* logs/collect
