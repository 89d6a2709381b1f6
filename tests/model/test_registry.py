"""The model registry: every name, its config class and module in one table; a model from another
package is one module and one entry point, and trains, loads and is refused like the built-in ones."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from kinet_manip.errors import ConfigError
from kinet_manip.model import registry
from kinet_manip.model.config import BaselineConfig, KINetConfig, ModelConfig
from kinet_manip.model.registry import ModelEntry

REPO = Path(__file__).resolve().parents[2]

TOY = '''
"""A toy model: each object moves by a learned linear map of the push."""
from dataclasses import dataclass

import torch

from kinet_manip.model.baselines.common import BaselineModel, object_mask, position_loss
from kinet_manip.model.config import ModelConfig
from kinet_manip.model.registry import ModelEntry


@dataclass(frozen=True)
class ToyConfig(ModelConfig):
    """A toy's settings.

    gain: the initial scale of the push-to-motion map
    """

    model: str = "toy"
    gain: float = 0.5


class Toy(BaselineModel):
    def __init__(self, config):
        super().__init__(config)
        self.motion = torch.nn.Linear(4, 2)
        with torch.no_grad():
            self.motion.weight.mul_(config.gain)

    def predict_objects(self, batch):
        return batch["uv_t"] + self.motion(batch["u"])[:, None, :]

    def training_losses(self, batch):
        loss = position_loss(self.predict_objects(batch), batch["uv_t1"], object_mask(batch))
        return {"position": loss, "total": self.config.w_fwd * loss}, {}


ENTRY = ModelEntry("toy", ToyConfig, "toy_model:Toy", "state", "GT state", True, "a toy: motion linear in the push")
'''


def test_every_built_in_model_has_its_config_class_and_builds_what_its_entry_names():
    assert registry.names(KINetConfig) == ("kinet", "kinet-deterministic", "kinet-no-ctr", "vcdn")
    assert registry.names(BaselineConfig) == ("forw", "forwinv", "in", "visin")
    assert registry.config_classes()[:2] == (KINetConfig, BaselineConfig)
    for name, entry in registry.entries().items():
        config = registry.model_config(name, image_size=32)
        assert type(config) is entry.config and config.baseline == entry.reads_states
        assert registry.model_class(name).__name__ == entry.module.split(":")[1]
    assert registry.has_setting("kinet", "keypoints") and not registry.has_setting("forw", "keypoints")
    with pytest.raises(ConfigError, match=r"^model must be one of kinet, .*, visin, got 'forv'$"):
        registry.entry("forv")
    with pytest.raises(ConfigError, match="model must be one of kinet, kinet-deterministic, kinet-no-ctr, vcdn"):
        KINetConfig(model="forw")


def test_a_name_taken_or_an_entry_that_is_not_a_model_is_refused():
    kinet = registry.entry("kinet")
    with pytest.raises(ConfigError, match="model 'kinet' is registered already"):
        registry.register(kinet)
    with pytest.raises(ConfigError, match="config must be a ModelConfig class"):
        ModelEntry("x", dict, "m:C", "state", "GT state", True, "x")
    with pytest.raises(ConfigError, match="family must be one of keypoints, video, state, got 'audio'"):
        ModelEntry("x", ModelConfig, "m:C", "audio", "GT state", True, "x")
    with pytest.raises(ConfigError, match="module must be 'package.module:Class'"):
        ModelEntry("x", ModelConfig, "m.C", "state", "GT state", True, "x")


@pytest.fixture
def toy_plugin(tmp_path, monkeypatch) -> dict:
    """An installed package's view of a toy model: its module and an entry point, on the path of this
    process (the registry read afresh) and of the processes it starts (PYTHONPATH)."""
    site = tmp_path / "site"
    (site / "toy_plugin-0.1.dist-info").mkdir(parents=True)
    (site / "toy_model.py").write_text(TOY)
    (site / "toy_plugin-0.1.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: toy-plugin\nVersion: 0.1\n"
    )
    (site / "toy_plugin-0.1.dist-info" / "entry_points.txt").write_text("[kinet_manip.models]\ntoy = toy_model:ENTRY\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(registry, "_ENTRIES", {})
    monkeypatch.setattr(registry, "_LOADED", False)
    yield {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO)]), "MUJOCO_GL": "egl"}
    sys.modules.pop("toy_model", None)


def test_a_toy_model_from_its_own_package_gets_its_options_and_refuses_another_family(toy_plugin, capsys):
    from kinet_manip import train

    assert registry.names()[-1] == "toy" and registry.model_config("toy", gain=2.0).gain == 2.0
    help_text = " ".join(train.parser().format_help().split())  # unwrapped
    assert "A toy's settings (--model toy)" in help_text and "--gain GAIN" in help_text
    assert "toy: a toy: motion linear in the push (trained with object ground truth)" in help_text
    assert train.main(["--data", "d", "--out", "o", "--model", "toy", "--keypoints", "4"]) == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith(
            "keypoints is a setting of --model kinet, kinet-deterministic, kinet-no-ctr, vcdn, not of --model toy"
        )
    )
    assert train.main(["--data", "d", "--out", "o", "--model", "kinet", "--gain", "4"]) == 2
    assert capsys.readouterr().err.strip().endswith("gain is a setting of --model toy, not of --model kinet")


@pytest.mark.slow
def test_a_toy_model_from_its_own_package_trains_resumes_and_loads_through_the_cli(toy_plugin, blocks32, tmp_path):
    from kinet_manip.learn.inference import load_trained_model

    run = tmp_path / "run"
    common = ["--data", str(blocks32), "--out", str(run), "--batch-size", "4", "--val-fraction", "0.34"]
    train = ["-m", "kinet_manip.train", *common, "--model", "toy", "--gain", "0.25", "--max-steps", "6"]
    trained = subprocess.run([sys.executable, *train], env=toy_plugin, cwd=REPO, capture_output=True, text=True)
    assert trained.returncode == 0, trained.stderr
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r for r in rows if r["split"] == "val"][-1]["position_error_mm"] > 0
    model, config = load_trained_model(run)
    assert type(model).__name__ == "Toy" and config["model"]["model"] == "toy" and config["model"]["gain"] == 0.25
    resume = ["-m", "kinet_manip.train", "--out", str(run), "--resume", "--max-steps", "8"]
    resumed = subprocess.run([sys.executable, *resume], env=toy_plugin, cwd=REPO, capture_output=True, text=True)
    assert resumed.returncode == 0 and "from step 6 to 8" in resumed.stdout, resumed.stderr
