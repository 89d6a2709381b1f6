"""Every model `train --model` knows, by name: its config class, its module, what its training reads.

train's options, the configs' checks, checkpoint loading, the experiments' budgets and tables all read
this table. A model is one module (its nn.Module, and a config class if it has settings of its own)
and one entry here; a model from another package registers through the `kinet_manip.models` entry
point group, each entry point naming a ModelEntry:

    [project.entry-points."kinet_manip.models"]
    toy = "toy_model:ENTRY"

Listing models imports no torch: a model's module is imported when the model is built.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, fields
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from kinet_manip.errors import ConfigError
from kinet_manip.model.config import BaselineConfig, KINetConfig, ModelConfig

if TYPE_CHECKING:
    from torch import nn

FAMILIES = ("keypoints", "video", "state")
ENTRY_POINTS = "kinet_manip.models"


@dataclass(frozen=True)
class ModelEntry:
    """One model.

    name: its --model value
    config: its config class (a ModelConfig), whose fields beyond ModelConfig's become its options
    module: "package.module:Class", the nn.Module built from a config
    family: what it learns from, which sets its training budget in the experiments: keypoints (a
        keypoint detector on the frames), video (an encoder of whole frames), state (object ground truth)
    supervision: what its training reads, as the paper's Table 1 says it: Img, GT state, GT state + Img
    reads_states: its batches carry object ground truth (positions), it predicts object positions
        (predict_objects) and its checkpoints are chosen by their position error (the paper's baselines);
        otherwise it is a keypoint model trained and chosen on images and pushes alone
    summary: one line for --help
    """

    name: str
    config: type[ModelConfig]
    module: str
    family: str
    supervision: str
    reads_states: bool
    summary: str

    def __post_init__(self) -> None:
        if not (isinstance(self.config, type) and issubclass(self.config, ModelConfig)):
            raise ConfigError(f"model {self.name!r}: config must be a ModelConfig class, got {self.config!r}")
        if self.family not in FAMILIES:
            raise ConfigError(f"model {self.name!r}: family must be one of {', '.join(FAMILIES)}, got {self.family!r}")
        if ":" not in self.module:
            raise ConfigError(f"model {self.name!r}: module must be 'package.module:Class', got {self.module!r}")


_KINET = "kinet_manip.model.kinet:KINet"
_BUILT_IN = (
    ModelEntry("kinet", KINetConfig, _KINET, "keypoints", "Img", False, "probabilistic edges and the contrastive loss"),
    ModelEntry("kinet-deterministic", KINetConfig, _KINET, "keypoints", "Img", False, "KINet, every edge weight 1"),
    ModelEntry("kinet-no-ctr", KINetConfig, _KINET, "keypoints", "Img", False, "KINet without the contrastive loss"),
    ModelEntry(
        "vcdn",
        KINetConfig,
        _KINET,
        "keypoints",
        "Img",
        False,
        "the paper's V-CDN adaptation: keypoint positions alone, the push added to every node",
    ),
    ModelEntry(
        "forw",
        BaselineConfig,
        "kinet_manip.model.baselines.forw:Forw",
        "video",
        "Img",
        True,
        "action-conditioned forward model in a conv encoder's feature space",
    ),
    ModelEntry(
        "forwinv",
        BaselineConfig,
        "kinet_manip.model.baselines.forwinv:ForwInv",
        "video",
        "Img",
        True,
        "forw with an inverse model trained jointly",
    ),
    ModelEntry(
        "in",
        BaselineConfig,
        "kinet_manip.model.baselines.state_in:StateIN",
        "state",
        "GT state",
        True,
        "Interaction Network on ground-truth object positions and velocities",
    ),
    ModelEntry(
        "visin",
        BaselineConfig,
        "kinet_manip.model.baselines.visin:VisIN",
        "state",
        "GT state + Img",
        True,
        "Interaction Network on features of crops centred on ground-truth objects",
    ),
)
_ENTRIES: dict[str, ModelEntry] = {}
_LOADED = False


def register(entry: ModelEntry) -> ModelEntry:
    """Add a model; a name already taken is refused."""
    _load()
    if entry.name in _ENTRIES:
        raise ConfigError(f"model {entry.name!r} is registered already ({_ENTRIES[entry.name].module})")
    _ENTRIES[entry.name] = entry
    return entry


def _load() -> None:
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    for entry in _BUILT_IN:
        _ENTRIES[entry.name] = entry
    for point in entry_points(group=ENTRY_POINTS):
        found = point.load()
        if not isinstance(found, ModelEntry):
            raise ConfigError(f"entry point {point.name} = {point.value}: names {found!r}, not a ModelEntry")
        register(found)


def entries() -> dict[str, ModelEntry]:
    """Every registered model, by name, in registration order."""
    _load()
    return dict(_ENTRIES)


def names(config: type[ModelConfig] | None = None) -> tuple[str, ...]:
    """The registered names (those built from `config` or a subclass of it, if given)."""
    return tuple(n for n, e in entries().items() if config is None or issubclass(e.config, config))


def entry(model: str) -> ModelEntry:
    """The entry of `model`; ConfigError naming the registered ones otherwise."""
    found = entries().get(model)
    if found is None:
        raise ConfigError(f"model must be one of {', '.join(entries())}, got {model!r}")
    return found


def config_classes() -> tuple[type[ModelConfig], ...]:
    """The distinct config classes of the registered models, in registration order."""
    return tuple(dict.fromkeys(e.config for e in entries().values()))


def config_class(model: str) -> type[ModelConfig]:
    """The config class of model `model` (ConfigError for an unknown name)."""
    return entry(model).config


def model_config(model: str, **values: Any) -> ModelConfig:
    """The config of model `model` with `values` set."""
    return config_class(model)(model=model, **values)


def has_setting(model: str, name: str) -> bool:
    """Whether model `model`'s config has a field `name` (e.g. keypoints)."""
    return name in {f.name for f in fields(config_class(model))}


def model_class(model: str) -> type[nn.Module]:
    """The nn.Module class of `model`, imported now."""
    module, _, name = entry(model).module.partition(":")
    return getattr(importlib.import_module(module), name)


def fixed_objects(model: str) -> bool:
    """Whether `model` is built for one object count (its class says so: visin's object slots), so that it
    trains on and plans for scenes of that count alone."""
    return bool(getattr(model_class(model), "fixed_objects", False))


def build_model(config: ModelConfig) -> nn.Module:
    """The model `config` describes, freshly initialised."""
    return model_class(config.model)(config)
