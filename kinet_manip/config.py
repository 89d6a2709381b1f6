"""Validated configuration dataclasses; every CLI builds one of these and nothing else parses input."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from kinet_manip.errors import ArenaError, CameraError, ConfigError

ARENAS = ("blocks", "ycb")
GEOMETRIES = ("train", "ood")
BACKGROUNDS = ("fixed", "random")
CAMERAS = ("top", "angled")
MAX_OBJECTS = 5


@dataclass(frozen=True)
class WorldConfig:
    """What one push world holds and how it is simulated.

    arena: "blocks" (sampled blocks) or "ycb" (objects from a YCB root).
    objects: how many objects (1-5).
    geometry: "train" (moderate cuboids) or "ood" (bars, L, T and prism shapes); blocks only.
    background: "fixed" (white table; wood for YCB) or "random" (one of 10 table textures).
    cameras: which of "top" and "angled" to render.
    image_size: square image side in pixels, a multiple of 4 from 16 to 512; 64 is what KINet learns from.
    ycb_root: YCB root (None: $KINET_YCB_ROOT); ycb_objects: restrict the draw to these ids.
    kp: joint-position gain; 1000 tracks a push to about 1 mm (control/pusher.py).
    control_freq: IK and controller update rate in Hz; 20 keeps mink under 10% of a push.
    """

    arena: str = "blocks"
    objects: int = 3
    geometry: str = "train"
    background: str = "fixed"
    cameras: tuple[str, ...] = ("top", "angled")
    image_size: int = 64
    ycb_root: Path | None = None
    ycb_objects: tuple[str, ...] | None = None
    kp: float = 1000.0
    control_freq: int = 20

    def __post_init__(self) -> None:
        if self.arena not in ARENAS:
            raise ArenaError(f"arena must be one of {', '.join(ARENAS)}, got {self.arena!r}")
        if isinstance(self.objects, bool) or not isinstance(self.objects, int) or not 1 <= self.objects <= MAX_OBJECTS:
            raise ArenaError(f"objects must be an integer from 1 to {MAX_OBJECTS}, got {self.objects!r}")
        if self.geometry not in GEOMETRIES:
            raise ArenaError(f"geometry must be one of {', '.join(GEOMETRIES)}, got {self.geometry!r}")
        if self.arena != "blocks" and self.geometry != "train":
            raise ArenaError(f"geometry {self.geometry!r} shapes blocks only; arena {self.arena!r} takes its shapes from its objects")
        if self.background not in BACKGROUNDS:
            raise ArenaError(f"background must be one of {', '.join(BACKGROUNDS)}, got {self.background!r}")
        cams = tuple(self.cameras)
        if not cams or len(set(cams)) != len(cams) or any(c not in CAMERAS for c in cams):
            raise CameraError(f"cameras must be distinct names from {', '.join(CAMERAS)}, got {list(cams)!r}")
        object.__setattr__(self, "cameras", cams)
        if isinstance(self.image_size, bool) or not isinstance(self.image_size, int) or not 16 <= self.image_size <= 512 \
                or self.image_size % 4:
            raise ConfigError(f"image_size must be a multiple of 4 from 16 to 512 (KINet's maps are a quarter of the "
                              f"side), got {self.image_size!r}")
        if not 50.0 <= float(self.kp) <= 2000.0:
            raise ConfigError(f"kp must be between 50 and 2000, got {self.kp!r}")
        if not isinstance(self.control_freq, int) or self.control_freq not in (10, 20, 25, 50, 100):
            raise ConfigError(f"control_freq must be one of 10, 20, 25, 50, 100 Hz, got {self.control_freq!r}")
        if self.ycb_root is not None:
            object.__setattr__(self, "ycb_root", Path(self.ycb_root))


@dataclass(frozen=True)
class CollectConfig:
    """A random-push dataset: what `python -m kinet_manip.collect` writes.

    arena, geometry, background, cameras, image_size, ycb_root: as in WorldConfig.
    objects: (min, max) objects per episode, drawn uniformly per episode (min == max: fixed).
    episodes: episode files to write. pushes: executed pushes per episode (the paper: 90 blocks, 60 YCB);
        rejected attempts are logged too and do not count.
    seed: run seed; episode i's seed derives from (seed, i), so content never depends on workers or resume.
    """

    arena: str = "blocks"
    objects: tuple[int, int] = (3, 3)
    episodes: int = 10
    pushes: int = 25
    geometry: str = "train"
    background: str = "fixed"
    cameras: tuple[str, ...] = ("top",)
    image_size: int = 64
    ycb_root: Path | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.objects
        if any(isinstance(v, bool) or not isinstance(v, int) for v in (lo, hi)) or not 1 <= lo <= hi <= MAX_OBJECTS:
            raise ArenaError(f"objects must be N or A-B with 1 <= A <= B <= {MAX_OBJECTS}, got {lo}-{hi}")
        for name, value, top in (("episodes", self.episodes, 1_000_000), ("pushes", self.pushes, 10_000)):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ConfigError(f"{name} must be an integer from 1 to {top}, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        # Validates arena, geometry, background, cameras and image size with WorldConfig's rules.
        object.__setattr__(self, "cameras", self.world(lo).cameras)
        if self.ycb_root is not None:
            object.__setattr__(self, "ycb_root", Path(self.ycb_root))

    def world(self, objects: int) -> WorldConfig:
        """The world config of an episode with `objects` objects."""
        return WorldConfig(
            arena=self.arena,
            objects=objects,
            geometry=self.geometry,
            background=self.background,
            cameras=tuple(self.cameras),
            image_size=self.image_size,
            ycb_root=self.ycb_root,
        )

    def to_json(self) -> dict:
        return {
            "arena": self.arena,
            "objects": list(self.objects),
            "episodes": self.episodes,
            "pushes": self.pushes,
            "geometry": self.geometry,
            "background": self.background,
            "cameras": list(self.cameras),
            "image_size": self.image_size,
            "ycb_root": None if self.ycb_root is None else str(self.ycb_root),
            "seed": self.seed,
        }

    @classmethod
    def from_json(cls, d: dict) -> CollectConfig:
        d = dict(d)
        d["objects"] = tuple(d["objects"])
        d["cameras"] = tuple(d["cameras"])
        return cls(**d)


KINET_MODELS = ("kinet", "kinet-deterministic", "kinet-no-ctr")
BASELINE_MODELS = ("forw", "forwinv", "in", "visin")
MODELS = KINET_MODELS + BASELINE_MODELS
NEGATIVES = ("episode", "others", "both")
# Removed ModelConfig options, each with the value under which a checkpoint trained with it is this
# version's model: the bottleneck drew consecutive frames, and no repulsion acted on the keypoints.
RETIRED = {"pairs": "consecutive", "w_separation": 0.0}


@dataclass(frozen=True)
class ModelConfig:
    """KINet's architecture and loss weights; each default with the reason it has that value
    (docs/notes/keypoint-detector.md has the sweeps behind them).

    model: "kinet" (probabilistic edges + contrastive loss), "kinet-deterministic" (every edge weight 1),
        "kinet-no-ctr" (no contrastive loss), or a baseline of the paper: "forw", "forwinv", "in",
        "visin" (model/baselines; these read object ground truth in training).
    keypoints: K. 6 for 3 blocks, two per block; 9 for YCB.
    image_size: square frame side; set from the data, never by hand.
    feature_channels, map_size: Transporter's feature map, C channels on a map_size x map_size grid
        (the image side over 2, 4 or 8; None: over 4). 32 channels at 16 x 16 for 64 px frames: a
        32 x 32 map with 16 channels put fewer keypoints on the objects.
    sigma: std of the keypoints' Gaussian maps in normalised units (0.1: about 3 px at 64 px, a third
        of a block).
    channels: encoder widths of the forw, forwinv and visin baselines at H, H/2 and H/4.
    node_dim, hidden: graph embedding and MLP widths. 64 / 128 keep the graph under a tenth of the
        encoder's cost.
    w_rec, w_fwd, w_infer, w_ctr: the loss weights. The image and graph losses train disjoint parameters,
        so only the three graph weights trade off. w_fwd = 100 puts a 1 px error (0.03 normalised) near 0.1
        per keypoint. w_infer = 0.01 keeps the KL from closing every edge. w_ctr = 0.1 keeps InfoNCE
        (about log B) from drowning the forward loss.
    w_spread: weight of the heatmap spread term (losses.spread), which charges a heatmap for its width
        beyond sqrt(2) sigma. Without it, a keypoint that found no object to take keeps a flat heatmap
        and sits on the table. On seeds 1 and 2 of blocks3k, 0.001 gave coverage 1.0 and 1.0, on object
        0.99 and 0.98; 0 gave coverage 0.93 and 0.97, on object 0.99 and 0.85; 0.01 made the heatmaps
        peak before the keypoints had found what moves (coverage below 0.1).
    temperature: of the cosine graph similarity in InfoNCE. 0.1 is the usual contrastive choice.
    negatives: InfoNCE's negatives for a sample's G_t+1 (model/losses.candidates): the batch's other
        frames of the same episode ("episode", the paper's: they differ from the positive only in where
        things are, so S must learn positions), of other episodes ("others"), or both.
    w_rollout: weight of L_rollout, the forward error of predictions fed back over the following
        pushes of the same episode (TrainConfig.window of them in a batch); the same per step as w_fwd.
    w_feature, w_inverse: forw / forwinv only: the feature-space forward loss (mean squared, features of
        order 1, so 1.0 sets it level with L_rec) and the inverse model's push error (normalised units,
        1.0 likewise). w_fwd weighs the baselines' object position loss as it weighs KINet's L_fwd.
    crop_px: visin only: the side of the crop around each object, 16 px at 64 px: a block (about 9 px)
        and a margin where contacts happen.
    """

    model: str = "kinet"
    keypoints: int = 6
    image_size: int = 64
    feature_channels: int = 32
    map_size: int | None = None
    sigma: float = 0.1
    channels: tuple[int, int, int] = (16, 32, 64)
    node_dim: int = 64
    hidden: int = 128
    w_rec: float = 1.0
    w_spread: float = 0.001
    w_fwd: float = 100.0
    w_infer: float = 0.01
    w_ctr: float = 0.1
    temperature: float = 0.1
    negatives: str = "episode"
    w_rollout: float = 100.0
    w_feature: float = 1.0
    w_inverse: float = 1.0
    crop_px: int = 16

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.negatives not in NEGATIVES:
            raise ConfigError(f"negatives must be one of {', '.join(NEGATIVES)}, got {self.negatives!r}")
        if isinstance(self.keypoints, bool) or not isinstance(self.keypoints, int) or not 1 <= self.keypoints <= 64:
            raise ConfigError(f"keypoints must be an integer from 1 to 64, got {self.keypoints!r}")
        if not isinstance(self.image_size, int) or self.image_size < 16 or self.image_size % 4:
            raise ConfigError(f"image_size must be a multiple of 4 from 16, got {self.image_size!r}")
        sides = [self.image_size // 2**n for n in (1, 2, 3) if self.image_size % 2**n == 0]
        if self.map_size is not None and (isinstance(self.map_size, bool) or self.map_size not in sides):
            raise ConfigError(f"map_size must be the image side over 2, 4 or 8 (for {self.image_size} px: "
                              f"{', '.join(map(str, sides))}), got {self.map_size!r}")
        if isinstance(self.feature_channels, bool) or not isinstance(self.feature_channels, int) or not 2 <= self.feature_channels <= 512 \
                or self.feature_channels % 2:
            raise ConfigError(f"feature_channels must be an even integer from 2 to 512, got {self.feature_channels!r}")
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        for name in ("sigma", "temperature"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)!r}")
        if isinstance(self.crop_px, bool) or not isinstance(self.crop_px, int) or not 4 <= self.crop_px <= self.image_size:
            raise ConfigError(f"crop_px must be an integer from 4 to the image size {self.image_size}, got {self.crop_px!r}")
        for name in ("w_rec", "w_spread", "w_fwd", "w_rollout", "w_infer", "w_ctr", "w_feature", "w_inverse"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0):
                raise ConfigError(f"{name} must be a non-negative number, got {value!r}")

    @property
    def map_cells(self) -> int:
        """The feature map's side: map_size, or a quarter of the image side."""
        return self.map_size or self.image_size // 4

    @property
    def baseline(self) -> bool:
        """A model of model/baselines (reads object ground truth in training), not a KINet variant."""
        return self.model in BASELINE_MODELS

    @property
    def probabilistic(self) -> bool:
        return self.model != "kinet-deterministic"

    @property
    def contrastive(self) -> bool:
        return self.model != "kinet-no-ctr"

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}

    @classmethod
    def from_json(cls, d: dict) -> "ModelConfig":
        """The config a checkpoint recorded. Options removed since then load when they hold the value
        that behaves as this version does (RETIRED); any other unknown setting is refused."""
        d = {k: v for k, v in d.items() if not (k in RETIRED and v == RETIRED[k])}
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise ConfigError(f"model settings {', '.join(unknown)} belong to an earlier keypoint detector that this version "
                              "no longer builds; train the model again")
        return cls(**{**d, "channels": tuple(d["channels"])})


DEVICES = ("cpu", "cuda", "auto")


@dataclass(frozen=True)
class TrainConfig:
    """One training run: `python -m kinet_manip.train`.

    data: a collect dataset folder. out: the run folder (checkpoints, metrics.jsonl, curves).
    model: the KINet config; its image_size comes from the data.
    epochs / max_steps: train `epochs` passes over the training episodes, or exactly `max_steps` steps
        when it is given (epochs are then only counted).
    batch_size: 32, the size the training benchmarks measure at.
    window: a batch is batch_size / window runs of `window` consecutive pushes of one episode each
        (learn.trainer.epoch_order): the same-episode negatives of L_ctr and the fed-back steps of
        L_rollout come from these runs. 4: four negatives per sample, eight episodes per batch.
    lr: Adam's step, 1e-3, the usual rate for conv autoencoders of this size; warmup_steps ramp it linearly.
    val_fraction: share of episodes held out, chosen by seed (never split an episode).
    checkpoint_every: steps between checkpoints (one is also written every epoch and at the end).
    camera: which camera's frames the model learns from.
    time_limit_min: stop (validate, save, plot) after this many minutes of this process's training.
    clip_image, clip_graph: gradient-norm limits of the image part (f_kp, f_rec) and of the graph part
        (node encoder, IN), clipped apart because their typical norms differ by orders of magnitude; None
        leaves a part unclipped. The graph's limit of 100 is a guard against single bad steps.
    best.pt is the validation with the lowest L_rec (images only; for a baseline, which trains on object
    ground truth, the lowest object position error): learn.evaluate.selection_score says why.
    """

    data: Path
    out: Path
    model: ModelConfig = ModelConfig()
    epochs: int = 20
    max_steps: int | None = None
    batch_size: int = 32
    window: int = 4
    lr: float = 1e-3
    warmup_steps: int = 100
    device: str = "auto"
    seed: int = 0
    val_fraction: float = 0.1
    checkpoint_every: int = 200
    camera: str = "top"
    time_limit_min: float | None = None
    clip_image: float | None = None
    clip_graph: float | None = 100.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "data", Path(self.data))
        for name in ("clip_image", "clip_graph"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ConfigError(f"{name} must be positive, got {value!r}")
        if self.time_limit_min is not None and not self.time_limit_min > 0:
            raise ConfigError(f"time_limit_min must be positive, got {self.time_limit_min!r}")
        object.__setattr__(self, "out", Path(self.out))
        for name, low in (("epochs", 1), ("batch_size", 2), ("window", 1), ("checkpoint_every", 1), ("warmup_steps", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{name} must be an integer of at least {low}, got {value!r}")
        if self.batch_size % self.window:
            raise ConfigError(f"batch_size must be a multiple of window {self.window}, got {self.batch_size!r}")
        if self.max_steps is not None and (not isinstance(self.max_steps, int) or self.max_steps < 1):
            raise ConfigError(f"max_steps must be a positive integer, got {self.max_steps!r}")
        if not (isinstance(self.lr, (int, float)) and 0 < self.lr < 1):
            raise ConfigError(f"lr must be between 0 and 1, got {self.lr!r}")
        if self.device not in DEVICES:
            raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction must be in [0, 1), got {self.val_fraction!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.camera not in CAMERAS:
            raise CameraError(f"camera must be one of {', '.join(CAMERAS)}, got {self.camera!r}")

    def to_json(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "model"}
        d.update(data=str(self.data), out=str(self.out), model=self.model.to_json())
        return d


PLANNER_NAMES = ("graphmpc", "cem", "random", "oracle")
PLAN_SCORES = ("graph", "keypoints")


@dataclass(frozen=True)
class PlanConfig:
    """Closed-loop rearrangement: `python -m kinet_manip.plan`.

    checkpoint: a train run folder or .pt file; its image size and camera fix the world's.
    arena, objects, geometry, background, ycb_root: the world, as in WorldConfig (objects fixed per run).
    camera: the view the planner sees and plans in; must be the one the model was trained on.
    steps: pushes per episode, 40 as in the paper. episodes: closed-loop episodes per planner.
    planners: which to run, each on the same seeded scenes (episode i's scene depends on seed and i).
    candidates: pushes scored per decision; None: 256 for the model planners, 16 for the oracle,
        which simulates every one (about 0.3 s each here).
    score: how graphmpc and cem compare a predicted graph with the goal's: "keypoints", the mean distance
        between matched keypoints (87% closer over 40 steps on 3 blocks), or "graph", the paper's
        embedding similarity, which moved the objects away from their goals with every choice of
        contrastive negatives (planning.scoring, docs/planning.md).
    horizon, iterations: CEM's sequence length and refits (3 and 3: a few pushes ahead, cheap).
    """

    checkpoint: Path
    out: Path
    arena: str = "blocks"
    objects: int = 3
    geometry: str = "train"
    background: str = "fixed"
    camera: str = "top"
    image_size: int = 64
    steps: int = 40
    episodes: int = 5
    planners: tuple[str, ...] = ("graphmpc",)
    candidates: int | None = None
    score: str = "keypoints"
    horizon: int = 3
    iterations: int = 3
    seed: int = 0
    ycb_root: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "checkpoint", Path(self.checkpoint))
        if self.score not in PLAN_SCORES:
            raise ConfigError(f"score must be one of {', '.join(PLAN_SCORES)}, got {self.score!r}")
        object.__setattr__(self, "out", Path(self.out))
        planners = tuple(self.planners)
        if not planners or any(p not in PLANNER_NAMES for p in planners) or len(set(planners)) != len(planners):
            raise ConfigError(f"planner must be distinct names from {', '.join(PLANNER_NAMES)}, got {','.join(planners)!r}")
        object.__setattr__(self, "planners", planners)
        for name, top in (("steps", 10_000), ("episodes", 100_000), ("horizon", 50), ("iterations", 100)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ConfigError(f"{name} must be an integer from 1 to {top}, got {value!r}")
        if self.candidates is not None and (isinstance(self.candidates, bool) or not isinstance(self.candidates, int)
                                            or not 1 <= self.candidates <= 65536):
            raise ConfigError(f"candidates must be an integer from 1 to 65536, got {self.candidates!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.ycb_root is not None:
            object.__setattr__(self, "ycb_root", Path(self.ycb_root))
        self.world()  # validates arena, objects, geometry, background, camera and image size

    def world(self) -> WorldConfig:
        return WorldConfig(arena=self.arena, objects=self.objects, geometry=self.geometry, background=self.background,
                           cameras=(self.camera,), image_size=self.image_size, ycb_root=self.ycb_root)

    def candidates_for(self, planner: str) -> int:
        if self.candidates is not None:
            return self.candidates
        return 16 if planner == "oracle" else 256

    def to_json(self) -> dict:
        d = dict(self.__dict__)
        d.update(checkpoint=str(self.checkpoint), out=str(self.out), planners=list(self.planners),
                 ycb_root=None if self.ycb_root is None else str(self.ycb_root))
        return d
