"""One config per model family: KINetConfig for the KINet variants, BaselineConfig for the paper's
baselines, both ModelConfigs (what every model shares). Which name takes which class is the
registry's (model/registry.py). Imports no torch.

    config = model_config("visin", image_size=64, crop_px=16)    # registry: the right class for a name
    config = ModelConfig.from_json(checkpoint["config"]["model"])  # likewise, from what a checkpoint recorded
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from kinet_manip.errors import ConfigError
from kinet_manip.settings import integer, number, one_of, option, set_field, to_json

NEGATIVES = ("episode", "others", "both")
DECODERS = ("subpixel", "upsample")
# Removed options, each with the value under which a checkpoint trained with it is this version's
# model: the bottleneck drew consecutive frames, no repulsion acted on the keypoints, no std head sat on the dynamics.
RETIRED = {"pairs": "consecutive", "w_separation": 0.0, "w_uncertainty": 0.0}
# Options added since, each with the value that a checkpoint recorded before it existed was trained with.
ADDED = {"w_cover": 0.0, "decoder": "upsample", "feature_norm": False, "push_messages": False}


@dataclass(frozen=True)
class ModelConfig:
    """What every model has; each default with the reason it has that value
    (docs/notes/keypoint-detector.md has the sweeps behind them).

    model: the model's registered name (model/registry.py), which picks its config class and module
    image_size: square frame side; set from the data, never by hand
    sigma: std of the Gaussian maps drawn at keypoints (and at a baseline's push ends), in normalised
        units (0.1: about 3 px at 64 px, a third of a block)
    node_dim: graph node embedding width; 64 keeps the graph under a tenth of the encoder's cost
    hidden: MLP width (128)
    w_rec: weight of the image reconstruction loss, the scale the other weights are set against
    w_fwd: weight of the keypoint (or object position) forward loss; 100 puts a 1 px error (0.03
        normalised) near 0.1 per keypoint
    """

    model: str = field(default="kinet", metadata=option(choices=lambda: _registry().names()))
    image_size: int = field(default=64, metadata=option(internal="set from the data's frames"))
    sigma: float = 0.1
    node_dim: int = 64
    hidden: int = 128
    w_rec: float = 1.0
    w_fwd: float = 100.0

    def __post_init__(self) -> None:
        one_of("model", self.model, _registry().names(type(self)))
        if (
            isinstance(self.image_size, bool)
            or not isinstance(self.image_size, int)
            or self.image_size < 16
            or self.image_size % 4
        ):
            raise ConfigError(f"image_size must be a multiple of 4 from 16, got {self.image_size!r}")
        number("sigma", self.sigma, above=0)
        integer("node_dim", self.node_dim, 1, 4096)
        integer("hidden", self.hidden, 1, 4096)
        for name in ("w_rec", "w_fwd"):
            number(name, getattr(self, name), 0)

    @property
    def baseline(self) -> bool:
        """A model that reads object ground truth in training and predicts object positions (the paper's
        baselines), not a keypoint model (the registry's reads_states)."""
        return _registry().entry(self.model).reads_states

    def to_json(self) -> dict:
        return to_json(self)

    @classmethod
    def from_json(cls, d: dict) -> ModelConfig:
        """The config a checkpoint recorded, as the class of its model. Settings of the other family (earlier
        versions recorded every field for every model) and removed options at the value that behaves as this
        version does (RETIRED) are dropped, options added since (ADDED) take the value the model was trained
        with, and any other unknown setting is refused."""
        registry = _registry()
        kind = registry.config_class(str(d.get("model", "kinet")))
        other = {f.name for c in registry.config_classes() for f in fields(c)} - {f.name for f in fields(kind)}
        d = {k: v for k, v in d.items() if k not in other and not (k in RETIRED and v == RETIRED[k])}
        d = {**{k: v for k, v in ADDED.items() if k in {f.name for f in fields(kind)}}, **d}
        unknown = sorted(set(d) - {f.name for f in fields(kind)})
        if unknown:
            raise ConfigError(
                f"model settings {', '.join(unknown)} belong to an earlier keypoint detector that this version "
                "no longer builds; train the model again"
            )
        return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass(frozen=True)
class KINetConfig(ModelConfig):
    """KINet's detector, graph and losses.

    keypoints: K. 6 for 3 blocks, two per block; 9 for YCB
    feature_channels: channels C of Transporter's feature map. 32 channels at 16 x 16 for 64 px frames:
        a 32 x 32 map with 16 channels put fewer keypoints on the objects
    map_size: side of the feature map in cells: the image side over 2, 4 or 8
    decoder: how f_rec reaches full resolution: subpixel (its last conv runs at half resolution and
        draws each pixel's 2 x 2 block, a pixel shuffle: a faster step, keypoints as good; docs/training.md)
        or upsample (a bilinear upsampling and a conv block at full resolution: the models before)
    w_spread: weight of the heatmap spread term (losses.spread), which charges a heatmap for its width
        beyond sqrt(2) sigma, so a keypoint that found no object does not keep a flat heatmap on the table;
        0.001 lets the keypoints find what moves before the heatmaps peak (docs/notes/keypoint-detector.md)
    w_cover: weight of the change-coverage term (losses.cover): each cell that changed between the two
        frames pulls the keypoint nearest to it, so a moved object no keypoint explains draws one over;
        0.1 is what random tables and YCB objects need (docs/notes/keypoint-detector.md)
    w_infer: weight of the edge KL; 0.01 keeps it from closing every edge
    w_ctr: weight of InfoNCE; 0.1 keeps it (about log B) from drowning the forward loss
    temperature: of the cosine graph similarity in InfoNCE; 0.1 is the usual contrastive choice
    negatives: InfoNCE's negatives for a sample's G_t+1 (model/losses.candidates): the batch's other
        frames of the same episode (episode, the paper's: they differ from the positive only in where
        things are, so S must learn positions), of other episodes (others), or both
    w_rollout: weight of L_rollout, the forward error of predictions fed back over the following
        pushes of the same episode (TrainConfig.window of them in a batch); the same per step as w_fwd
    push_messages: the interaction network's messages read the push relative to both keypoints of an
        edge (model/interaction.py), not only the node update; the paper's messages do not

    The image losses (rec, spread, cover) and the graph losses (fwd, rollout, infer, ctr) train disjoint
    parameters, so only the graph weights trade off against each other.
    """

    keypoints: int = 6
    feature_channels: int = 32
    map_size: int | None = field(default=None, metadata=option(show="the image side over 4"))
    decoder: str = field(default="subpixel", metadata=option(choices=DECODERS))
    w_spread: float = 0.001
    w_cover: float = 0.1
    w_infer: float = 0.01
    w_ctr: float = 0.1
    temperature: float = 0.1
    negatives: str = field(default="episode", metadata=option(choices=NEGATIVES))
    w_rollout: float = 100.0
    push_messages: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        one_of("negatives", self.negatives, NEGATIVES)
        one_of("decoder", self.decoder, DECODERS)
        integer("keypoints", self.keypoints, 1, 64)
        sides = [self.image_size // 2**n for n in (1, 2, 3) if self.image_size % 2**n == 0]
        if self.map_size is not None and (isinstance(self.map_size, bool) or self.map_size not in sides):
            raise ConfigError(
                f"map_size must be the image side over 2, 4 or 8 (for {self.image_size} px: "
                f"{', '.join(map(str, sides))}), got {self.map_size!r}"
            )
        integer("feature_channels", self.feature_channels, 2, 512)
        if self.feature_channels % 2:
            raise ConfigError(f"feature_channels must be an even integer from 2 to 512, got {self.feature_channels!r}")
        number("temperature", self.temperature, above=0)
        for name in ("w_spread", "w_cover", "w_infer", "w_ctr", "w_rollout"):
            number(name, getattr(self, name), 0)

    @property
    def map_cells(self) -> int:
        """The feature map's side: map_size, or a quarter of the image side."""
        return self.map_size or self.image_size // 4

    @property
    def probabilistic(self) -> bool:
        return self.model != "kinet-deterministic"

    @property
    def contrastive(self) -> bool:
        return self.model not in ("kinet-no-ctr", "vcdn")

    @property
    def visual_nodes(self) -> bool:
        """Nodes carry the pooled visual features (KINet) or positions alone (V-CDN)."""
        return self.model != "vcdn"

    @property
    def push_embedding(self) -> bool:
        """The push enters as an encoding added to every node before message passing (V-CDN), not
        beside each node in the node update (KINet)."""
        return self.model == "vcdn"


@dataclass(frozen=True)
class BaselineConfig(ModelConfig):
    """The paper's baselines (model/baselines).

    channels: encoder widths of forw, forwinv and visin at H, H/2 and H/4
    w_feature: forw / forwinv: weight of the feature-space forward loss (mean squared, features of order 1,
        so 1.0 sets it level with L_rec)
    feature_norm: forw / forwinv: the encoder's feature map normalised to mean 0 and variance 1 over the
        map (one-group GroupNorm, no affine), so its features stay of order 1; without it they can grow
        until the decoder's sigmoid saturates and the run diverges (docs/notes/paper-experiments.md)
    w_inverse: forwinv: weight of the inverse model's push error (normalised units; 1.0 likewise)
    crop_px: visin: the side of the crop around each object, 16 px at 64 px: a block (about 9 px) and a
        margin where contacts happen
    """

    model: str = field(default="forw", metadata=option(choices=lambda: _registry().names(BaselineConfig)))
    channels: tuple[int, int, int] = (16, 32, 64)
    w_feature: float = 1.0
    w_inverse: float = 1.0
    feature_norm: bool = True
    crop_px: int = 16

    def __post_init__(self) -> None:
        super().__post_init__()
        set_field(self, "channels", tuple(int(c) for c in self.channels))
        if len(self.channels) != 3 or any(c < 1 for c in self.channels):
            raise ConfigError(f"channels must be three positive widths, got {list(self.channels)!r}")
        integer("crop_px", self.crop_px, 4, self.image_size)
        for name in ("w_feature", "w_inverse"):
            number(name, getattr(self, name), 0)


def _registry():
    from kinet_manip.model import registry  # it imports this module's classes

    return registry
