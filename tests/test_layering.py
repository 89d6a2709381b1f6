"""Rules of the house: data/ stays free of torch and robosuite, except the dataset."""

from __future__ import annotations

import subprocess
import sys

import pytest

LIGHT = ["schema", "writer", "reader", "check", "dataset_index", "episodes", "coords", "camera"]


def _loaded_after(imports: str) -> set[str]:
    code = f"import sys; {imports}; print(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120)
    return set(done.stdout.split())


def test_data_modules_import_neither_torch_nor_robosuite():
    loaded = _loaded_after("; ".join(f"import kinet_manip.data.{m}" for m in LIGHT))
    assert "kinet_manip" in loaded and "mcap" in loaded
    assert "torch" not in loaded and "robosuite" not in loaded and "mujoco" not in loaded


def test_the_file_contract_reads_without_the_simulator():
    """What a reader of an episode needs (the schema, the table, the camera model) lives in data/: the
    episode modules import nothing of kinet_manip.sim (dataset.json's index, dataset_index and check, reads
    the collection's config, whose world settings are sim.config's)."""
    episode = ["schema", "writer", "reader", "episodes", "coords", "camera", "table", "dataset"]
    code = (
        "import sys; "
        + "; ".join(f"import kinet_manip.data.{m}" for m in episode)
        + "; print(' '.join(m for m in sys.modules if m.startswith('kinet_manip.sim')))"
    )
    done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == [], done.stdout


def test_the_dataset_imports_torch_but_not_robosuite():
    loaded = _loaded_after("import kinet_manip.data.dataset")
    assert "torch" in loaded and "robosuite" not in loaded


def test_every_model_and_baseline_knows_nothing_of_robosuite():
    loaded = _loaded_after("import kinet_manip.model.registry, kinet_manip.model.baselines")
    assert "torch" in loaded and "robosuite" not in loaded and "mujoco" not in loaded


@pytest.mark.slow
def test_every_module_imports_in_a_fresh_interpreter():
    """Each module on its own (no import cycle leaves one half-initialised), and the lightweight ones
    (every config beside its module, errors, run folders, the sim package itself) pull in neither torch nor
    robosuite."""
    import pkgutil

    import kinet_manip

    names = sorted(
        m.name for m in pkgutil.walk_packages(kinet_manip.__path__, "kinet_manip.") if not m.name.endswith("__main__")
    )
    assert len(names) > 50
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "    for other in [m for m in sys.modules if m.startswith('kinet_manip')]:\n"
        "        del sys.modules[other]\n"
        "print('ok')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
    light = _loaded_after(
        "import kinet_manip.errors, kinet_manip.cli, kinet_manip.runfolder, kinet_manip.settings, "
        "kinet_manip.sim, kinet_manip.sim.config, kinet_manip.collection.config, kinet_manip.model.config, "
        "kinet_manip.learn.config, kinet_manip.planning.config, kinet_manip.sim.workspace, kinet_manip.sim.objects"
    )
    assert "torch" not in light and "robosuite" not in light and "mujoco" not in light


@pytest.mark.parametrize("module", ["arena", "cameras", "finger_world", "models", "scene"])
def test_robosuite_is_imported_quietly_by_every_module_that_uses_it(module):
    """robosuite's warnings about extras we do not use stay off the terminal whichever module loads it
    first (each imports sim.robosuite_quiet before robosuite itself)."""
    done = subprocess.run(
        [sys.executable, "-c", f"import kinet_manip.sim.{module}"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stderr == "" and done.stdout == "", done.stderr
