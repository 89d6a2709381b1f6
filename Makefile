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

.PHONY: demo model test test-fast lint bench install clean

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

bench: $(VENV)/.installed
	$(PY) bench/push_throughput.py
	$(PY) bench/collect_logging.py
	$(PY) bench/loader_throughput.py

clean:
	rm -rf $(VENV) logs/demo-* logs/model-* logs/collect
