"""A trained KINet applied to a recorded episode: keypoints, predictions, edges and rendered frames.

model, _ = load_trained_model("logs/runs/first", kinet_only=True)   # a run folder or a .pt file
pred = predict_episode(model, open_episode(path), camera="top")
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from kinet_manip.data import schema as S
from kinet_manip.data.coords import normalised_to_pixels, pixels_to_normalised
from kinet_manip.data.episodes import episode_files
from kinet_manip.data.reader import Episode
from kinet_manip.errors import CameraError, CheckpointError, ConfigError
from kinet_manip.learn.checkpoint import load_checkpoint
from kinet_manip.model.config import ModelConfig
from kinet_manip.model.kinet import KINet
from kinet_manip.model.registry import build_model


def checkpoint_path(path: str | Path) -> Path:
    """A run folder's best.pt (else last.pt), or the file itself."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (path / name).is_file():
                return path / name
        if (path / S.DATASET_INDEX).is_file() or episode_files(path):
            raise CheckpointError(
                f"{path} is a dataset folder, not a training run; train one with "
                f"python -m kinet_manip.train --data {path} --out RUN"
            )
        raise CheckpointError(f"no checkpoint at {path} (neither best.pt nor last.pt)")
    return path


def load_trained_model(
    path: str | Path, device: str | torch.device = "cpu", kinet_only: bool = False
) -> tuple[torch.nn.Module, dict]:
    """The one way to load a trained model: the model of a checkpoint, a run folder (best.pt, else
    last.pt) or an exported model, KINet or baseline, in eval mode, and the training config it was
    saved with (its JSON form: camera, data, ...). CheckpointError names the file if it cannot be used,
    or, with `kinet_only` (what shows or plans with keypoints), if it holds a baseline."""
    file = checkpoint_path(path)
    state = load_checkpoint(file, map_location=device)
    try:
        model = build_model(ModelConfig.from_json(state["config"]["model"]))
        model.load_state_dict(state["model"])
    except ConfigError as exc:
        raise CheckpointError(f"{file}: {exc}") from None
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise CheckpointError(
            f"{file}: not a kinet_manip checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0]})"
        ) from None
    if kinet_only and not isinstance(model, KINet):
        raise CheckpointError(f"{file} holds a {model.config.model!r} baseline, not a KINet model")
    config = state["config"] if isinstance(state.get("config"), dict) else {}
    return model.to(device).eval(), config


@dataclass
class EpisodePredictions:
    """Pixels are (u, v) of the episode's camera; T executed pushes, K keypoints."""

    camera: str
    keypoints: np.ndarray  # (T + 1, K, 2) f_kp of every frame
    predicted: np.ndarray  # (T, K, 2) x^_t+1 from frame t and push t
    edge_prob: np.ndarray  # (T, K, K) the edge weights used for that prediction
    reconstructed: np.ndarray  # (T + 1, H, W, 3) uint8: I^_t from I_0 and f_kp(I_t)
    predicted_frames: np.ndarray  # (T, H, W, 3) uint8: rendered from I_t and x^_t+1


def _uint8(images: torch.Tensor) -> np.ndarray:
    return (images.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


@torch.no_grad()
def predict_episode(model: KINet, ep: Episode, camera: str | None = None) -> EpisodePredictions:
    """Run the model over every frame and executed push of `ep` (one batch per episode)."""
    camera = camera or ep.cameras[0]
    if camera not in ep.images:
        raise CameraError(f"{ep.path} has no camera {camera!r}; it has {', '.join(ep.cameras)}")
    frames = ep.images[camera]
    size = model.config.image_size
    if frames.shape[1:3] != (size, size):
        raise CheckpointError(f"the model was trained on {size} px frames, {ep.path} has {frames.shape[2]} px")
    device = next(model.parameters()).device
    images = torch.from_numpy(frames).permute(0, 3, 1, 2).float().div(255).to(device)
    kp = model.detect(images)
    reference = images[:1]
    reference_kp = model.detect(reference)
    reconstructed = model.render(reference, kp.xy, reference_kp)
    pushes = pixels_to_normalised(ep.executed_pushes(camera), size, size)
    t = len(pushes)
    u = torch.from_numpy(pushes).float().to(device)
    graph = model.graph(kp[:t])
    prediction = model.predict(graph, u) if t else None
    predicted_xy = prediction.xy_next if prediction is not None else kp.xy[:0]
    predicted_frames = model.render(images[:t], predicted_xy, kp[:t]) if t else reconstructed[:0]
    return EpisodePredictions(
        camera=camera,
        keypoints=normalised_to_pixels(kp.xy.cpu().numpy(), size, size),
        predicted=normalised_to_pixels(predicted_xy.cpu().numpy(), size, size),
        edge_prob=prediction.edge_prob.cpu().numpy()
        if prediction is not None
        else np.zeros((0, kp.xy.shape[1], kp.xy.shape[1])),
        reconstructed=_uint8(reconstructed),
        predicted_frames=_uint8(predicted_frames),
    )
