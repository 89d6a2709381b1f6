"""TrainConfig: one training run, what `python -m kinet_manip.train` does. Imports no torch."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from kinet_manip.errors import CameraError, ConfigError
from kinet_manip.model.config import KINetConfig, ModelConfig
from kinet_manip.settings import integer, number, one_of, option, set_field, to_json
from kinet_manip.sim.config import CAMERAS

DEVICES = ("cpu", "cuda", "auto")
PRECISIONS = ("auto", "float32", "bfloat16")


@dataclass(frozen=True)
class TrainConfig:
    """One training run: `python -m kinet_manip.train`.

    data: a dataset folder written by python -m kinet_manip.collect
    out: the run folder (checkpoints, metrics.jsonl, curves); must be new unless --resume
    model: the model's config; its image_size comes from the data
    epochs: passes over the training episodes
    max_steps: train exactly this many optimizer steps, however many epochs that takes
    batch_size: transitions per step; 32, the size the training benchmarks measure at
    window: consecutive pushes of one episode per run; a batch is batch-size / window runs
        (learn.trainer.epoch_order). The same-episode negatives of L_ctr and the fed-back steps of
        L_rollout come from these runs; 4 gives four negatives per sample, eight episodes per batch
    lr: Adam learning rate; 1e-3, the usual rate for conv autoencoders of this size
    warmup_steps: steps over which the learning rate ramps up linearly
    device: cpu, cuda or auto
    seed: initialisation, split and batch order
    val_fraction: share of episodes held out for validation, chosen by seed (an episode is never split)
    checkpoint_every: steps between checkpoints (one is also written every epoch and at the end)
    camera: which camera's frames to learn from
    skip_bad: train on the other episodes when some episode files are truncated, corrupt or not episodes
        (each is named in a warning); without it such a file stops the run before it starts
    time_limit_min: stop after this many minutes of training, then validate, save and plot
    plateau: stop once this many validations in a row have not bettered, by more than 1%, the best
        selection score since its last such gain (the validation loss has levelled off); max_steps,
        epochs and the time limit stay the budget
    clip_image: gradient-norm limit of the image part (f_kp, f_rec). The two
        parts are clipped apart because their typical norms differ by orders of magnitude
    clip_graph: gradient-norm limit of the graph part (node encoder, IN), a guard against single bad steps
    init: a checkpoint, exported model or run folder whose weights the model starts from instead of
        random ones (all of them: detector, decoder, graph); the optimizer and the schedule start
        fresh. Its architecture (model, keypoints, channels, map, decoder, graph widths) must be this
        run's; the command line adopts it where it sets none. The loss weights may differ
    precision: the arithmetic of the image part (f_kp, f_rec) in training steps; the graph, the IN and
        validation always run in float32. auto: bfloat16 for KINet where the processor has it natively
        (AVX512-BF16 or AMX on CPU, compute capability 8 on CUDA), float32 elsewhere and for the
        baselines. A run folder records what auto chose

    best.pt is the validation with the lowest L_rec (images only; for a baseline, which trains on object
    ground truth, the lowest object position error): learn.validation.selection_score says why.
    """

    data: Path
    out: Path
    model: ModelConfig = KINetConfig()
    epochs: int = 20
    max_steps: int | None = field(default=None, metadata=option(show="--epochs decides"))
    batch_size: int = 32
    window: int = 4
    lr: float = 1e-3
    warmup_steps: int = 100
    device: str = field(default="auto", metadata=option(choices=DEVICES))
    seed: int = 0
    val_fraction: float = 0.1
    checkpoint_every: int = 200
    camera: str = field(default="top", metadata=option(choices=CAMERAS))
    skip_bad: bool = False
    time_limit_min: float | None = field(
        default=None, metadata=option(flag="--time-limit", metavar="MIN", show="no limit")
    )
    plateau: int | None = field(default=None, metadata=option(metavar="N", show="train the whole budget"))
    clip_image: float | None = field(default=None, metadata=option(show="unclipped"))
    clip_graph: float | None = 100.0
    precision: str = field(default="auto", metadata=option(choices=PRECISIONS))
    init: Path | None = field(default=None, metadata=option(parse=Path, metavar="CHECKPOINT", show="random weights"))

    def __post_init__(self) -> None:
        set_field(self, "data", Path(self.data))
        set_field(self, "out", Path(self.out))
        if self.init is not None:
            set_field(self, "init", Path(self.init))
        for name in ("clip_image", "clip_graph", "time_limit_min"):
            if getattr(self, name) is not None:
                number(name, getattr(self, name), above=0)
        for name, low in (
            ("epochs", 1),
            ("batch_size", 2),
            ("window", 1),
            ("checkpoint_every", 1),
            ("warmup_steps", 0),
        ):
            integer(name, getattr(self, name), low)
        if self.batch_size % self.window:
            raise ConfigError(f"batch_size must be a multiple of window {self.window}, got {self.batch_size!r}")
        if self.max_steps is not None:
            integer("max_steps", self.max_steps, 1)
        if self.plateau is not None:
            integer("plateau", self.plateau, 1)
        number("lr", self.lr, above=0, below=1)
        one_of("device", self.device, DEVICES)
        one_of("precision", self.precision, PRECISIONS)
        number("val_fraction", self.val_fraction, 0, below=1)
        integer("seed", self.seed, 0)
        one_of("camera", self.camera, CAMERAS, CameraError)

    def to_json(self) -> dict:
        return to_json(self)
