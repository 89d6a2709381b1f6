"""Push transitions (I_t, u_t, I_t+1) of MCAP episodes as a torch Dataset.

    ds = PushTransitions("logs/collect/run", camera="top")
    item = ds[0]        # {"It", "It1": (3, H, W) float32 in [0, 1], "u": (4,) float32, "episode", "t"}
    loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=True, num_workers=2)

Construction reads every file once (every CRC and the episode contract checked, as `read_raw` does)
and keeps only the small things: the pushes, the compressed PNG frames of one camera and, with
`with_states`, the object poses and segmentations. Damaged, foreign and newer-format files are skipped
with a warning. PNGs are decoded on the first access of an episode. The only module of `data/` that
imports torch; it never imports robosuite.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from kinet_manip.data import schema as S
from kinet_manip.data.camera import PinholeCamera
from kinet_manip.data.coords import normalised_to_pixels, pixels_to_normalised
from kinet_manip.data.episodes import episode_files
from kinet_manip.data.reader import (
    contract_problems,
    decode,
    decode_png,
    open_episode,
    read_raw,
)
from kinet_manip.errors import CameraError, DatasetError, EpisodeError, NotAnEpisode

__all__ = ["PushTransitions", "collate_transitions", "normalised_to_pixels", "pixels_to_normalised"]

# Item keys that hold one row per object: padded by `collate_transitions`.
OBJECT_KEYS = ("state_0", "state_t", "state_t1", "uv_prev", "uv_t", "uv_t1")


@dataclass
class _Episode:
    """What construction keeps of one usable episode file."""

    path: Path
    width: int
    height: int
    pngs: list[bytes]  # T + 1 compressed frames of the camera
    u: np.ndarray  # (T, 4) float32, normalised (x0, y0, x1, y1)
    states: np.ndarray | None = None  # (T + 1, N, 7) float32, with_states only
    seg: np.ndarray | None = None  # (T + 1, H, W) uint8, with_states only
    camera: PinholeCamera | None = None  # the dataset camera's model, None if /tf lacks its frame
    camera_problem: str = ""  # why `camera` is None
    uv: np.ndarray | None = None  # (T + 1, N, 2) float32 object origins in normalised image coordinates

    @property
    def objects(self) -> int | None:
        return None if self.states is None else int(self.states.shape[1])

    @property
    def transitions(self) -> int:
        return len(self.u)


def _scan(path: Path, camera: str, with_states: bool) -> _Episode:
    """One file's pushes and frames; EpisodeError (and subclasses) if it cannot be used, CameraError
    if it has no `camera`."""
    raw = read_raw(path)
    problems = contract_problems(raw)
    if problems:
        raise NotAnEpisode(path, "breaks the episode contract: " + "; ".join(problems))
    cameras = list(json.loads(raw.metadata["cameras"]))  # contract_problems checked that it parses
    if camera not in cameras:
        raise CameraError(f"unknown camera {camera!r}: {path} has cameras {cameras}")
    topics = raw.by_topic()
    try:
        calib = decode(topics[S.calibration_topic(camera)][0])
        pushes = [p for p in (json.loads(m.data) for m in topics[S.PUSH_TOPIC]) if p["executed"]]
        px = np.array([p["start_px"] + p["end_px"] for p in pushes], dtype=float).reshape(-1, 4)
        world = (
            np.array([p["start_world"] + p["end_world"] for p in pushes], dtype=float).reshape(-1, 3)
            if any(p["camera"] != camera for p in pushes)
            else None
        )
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise NotAnEpisode(path, f"unreadable push or camera record ({type(exc).__name__}: {exc})") from None
    model, problem = None, ""
    try:  # cheap (two small messages); an episode without the optical frame stays usable for training
        model = PinholeCamera.from_raw(raw, camera)
    except EpisodeError as exc:
        problem = exc.detail
    if world is not None:  # pushes made in another camera's pixels: project their world ends into this one
        if model is None:
            raise NotAnEpisode(path, f"{problem}: cannot project the pushes into {camera!r}")
        px = model.project(world).reshape(-1, 4)
    pngs = [decode(m).data for m in topics[S.image_topic(camera)]]
    width, height = int(calib.width), int(calib.height)
    entry = _Episode(path, width, height, pngs, pixels_to_normalised(px, width, height).astype(np.float32))
    entry.camera, entry.camera_problem = model, problem
    if with_states:  # evaluation only: the reader's own poses and masks, at the cost of a second read
        ep = open_episode(path, images=False)
        entry.states = ep.boundary_poses.astype(np.float32)
        entry.seg = np.ascontiguousarray(ep.segmentation[camera])
        if entry.camera is not None:
            px = entry.camera.project(entry.states[..., :3].astype(float))
            entry.uv = pixels_to_normalised(px, width, height).astype(np.float32)
    return entry


def _describe(root: str | Path | Sequence[str | Path]) -> str:
    """A root for a message: the path, or for a list of files the folder they share and how many."""
    if not isinstance(root, (list, tuple)):
        return str(root)
    paths = [Path(r) for r in root]
    folders = sorted({str(p.parent) for p in paths})
    return (
        f"{len(paths)} episode files in {folders[0]}"
        if len(folders) == 1
        else f"{len(paths)} episode files in {len(folders)} folders"
    )


class PushTransitions(Dataset):
    """Every executed push t of every episode as one transition (I_t, u_t, I_t+1), seen by `camera`.

    root: a dataset folder (its `episode_*.mcap`, sorted; dataset.json is not needed), one episode
        file, or a list of files and folders.
    with_states: also return ground truth for evaluation (object poses, segmentations).
    cache: keep each episode's decoded frames (uint8) after its first access; False decodes the two
        PNGs of every item anew (slower, memory = the compressed frames only). Every DataLoader worker
        fills its own cache, and a pickled dataset (spawned workers) starts with an empty one.

    An item is a dict:
        "It", "It1": float32 (3, H, W) in [0, 1], the frames before and after push t (RGB, channels first).
        "u": float32 (4,), the push start and end (x0, y0, x1, y1) in normalised image coordinates of
            `camera` (data.coords: pixel centres 0 .. W - 1 -> -1 .. 1).
        "episode": int, the position of the episode in `self.episodes`; "t": int, the push index.
    with_states=True adds:
        "state_t", "state_t1": float32 (N, 7), object positions (m) and xyzw quaternions at frames t, t+1.
        "seg_t", "seg_t1": uint8 (H, W), the segmentations at frames t, t+1 (robot hidden).
        "state_0": float32 (N, 7) and "seg_0": uint8 (H, W), the same at the episode's first frame.
        "uv_prev", "uv_t", "uv_t1": float32 (N, 2), the object origins at frames t - 1 (t for t = 0), t and
            t + 1 projected into `camera`, in normalised image coordinates (the baselines' ground truth).
    With object counts that vary between episodes, batch with `collate_transitions` (pads the objects).

    `camera(e)` gives episode e's camera model (data.camera.PinholeCamera), e.g. to map keypoints to
    the table plane in evaluation.

    A file that is truncated, corrupt, not MCAP, not an episode or of a newer format raises DatasetError
    naming it; with skip_bad=True it is reported with `warnings.warn` and listed in `self.skipped` as
    (path, reason) instead. Raises DatasetError when nothing usable is left or frame sizes differ,
    CameraError when an episode has no `camera`.
    """

    def __init__(
        self,
        root: str | Path | Sequence[str | Path],
        camera: str = "top",
        with_states: bool = False,
        cache: bool = True,
        skip_bad: bool = False,
    ) -> None:
        self.root = root
        self.camera_name = camera  # the name; `self.camera(e)` is episode e's camera model
        self.with_states = with_states
        self.cache = cache
        self.skipped: list[tuple[Path, str]] = []
        self._entries: list[_Episode] = []
        files = episode_files(root)
        for path in files:
            try:
                entry = _scan(path, camera, with_states)
            except EpisodeError as exc:
                reason = f"{type(exc).__name__}: {exc.detail}"
            except OSError as exc:
                reason = f"{type(exc).__name__}: {exc.strerror or exc}"
            else:
                first = self._entries[0] if self._entries else entry
                if (entry.width, entry.height) != (first.width, first.height):
                    raise DatasetError(
                        f"{path} has {entry.width}x{entry.height} frames but "
                        f"{first.path} has {first.width}x{first.height}; "
                        "one dataset holds one image size"
                    )
                self._entries.append(entry)
                continue
            if not skip_bad:
                raise DatasetError(
                    f"{path}: {reason}; move it away, or skip such files (PushTransitions(skip_bad=True), "
                    "train --skip-bad)"
                )
            self.skipped.append((path, reason))
            warnings.warn(f"skipping {path}: {reason}", stacklevel=2)
        counts = np.array([e.transitions for e in self._entries], dtype=np.int64)
        self._episode_of = np.repeat(np.arange(len(counts)), counts)
        self._t_of = np.concatenate([np.arange(n) for n in counts]) if len(counts) else np.zeros(0, np.int64)
        if len(self._t_of) == 0:
            raise DatasetError(
                f"{_describe(root)}: no usable transitions ({len(files)} episode files, {len(self.skipped)} skipped, "
                f"{len(self._entries)} usable with {int(counts.sum())} executed pushes)"
            )
        self._frames: dict[int, np.ndarray] = {}

    # --- sizes -------------------------------------------------------------------------------------
    @property
    def episodes(self) -> list[Path]:
        """The usable episode files, in index order (an item's "episode" indexes this list)."""
        return [e.path for e in self._entries]

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the frames."""
        return self._entries[0].width, self._entries[0].height

    def __len__(self) -> int:
        return len(self._t_of)

    @property
    def lengths(self) -> list[int]:
        """Transitions per episode, in index order; an episode's items follow each other (t = 0, 1, ...)."""
        return [e.transitions for e in self._entries]

    @property
    def object_counts(self) -> list[int]:
        """The distinct object counts of the episodes, sorted (with_states only; [] otherwise)."""
        return sorted({e.objects for e in self._entries if e.objects is not None})

    def camera(self, episode: int) -> PinholeCamera:
        """The model of the dataset's camera in episode `episode` (an index of `self.episodes`; kept since
        construction).

        Raises IndexError for an unknown index, NotAnEpisode if the episode's /tf lacks the camera's frame.
        """
        n = len(self._entries)
        if not -n <= episode < n:
            raise IndexError(f"episode {episode} out of range for a dataset of {n} episodes")
        entry = self._entries[int(episode)]
        if entry.camera is None:
            raise NotAnEpisode(entry.path, entry.camera_problem or f"no model of camera {self.camera_name!r}")
        return entry.camera

    # --- items -------------------------------------------------------------------------------------
    def _decoded(self, e: int, frames: Sequence[int]) -> list[np.ndarray]:
        """Frames of episode e as (3, H, W) uint8, from the cache (filled on first access) or decoded now."""
        if self.cache:
            stack = self._frames.get(e)
            if stack is None:
                rgb = np.stack([decode_png(p) for p in self._entries[e].pngs])
                stack = self._frames[e] = np.ascontiguousarray(rgb.transpose(0, 3, 1, 2))
            return [stack[k] for k in frames]
        return [decode_png(self._entries[e].pngs[k]).transpose(2, 0, 1) for k in frames]

    def episode_frames(self, episode: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Every frame of one episode (T + 1, 3, H, W) float32 in [0, 1] and its pushes (T, 4), normalised."""
        entry = self._entries[episode]
        frames = np.stack(self._decoded(episode, range(entry.transitions + 1)))
        return torch.from_numpy(frames.astype(np.float32) / np.float32(255)), torch.from_numpy(entry.u.copy())

    def __getitem__(self, index: int) -> dict:
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"transition {index} out of range for a dataset of {n}")
        index = int(index) % n
        e, t = int(self._episode_of[index]), int(self._t_of[index])
        entry = self._entries[e]
        it, it1 = (torch.from_numpy(f.astype(np.float32) / np.float32(255)) for f in self._decoded(e, (t, t + 1)))
        item = {"It": it, "It1": it1, "u": torch.from_numpy(entry.u[t].copy()), "episode": e, "t": t}
        if self.with_states:
            item["state_0"] = torch.from_numpy(entry.states[0].copy())
            item["seg_0"] = torch.from_numpy(entry.seg[0].copy())
            item["state_t"] = torch.from_numpy(entry.states[t].copy())
            item["state_t1"] = torch.from_numpy(entry.states[t + 1].copy())
            item["seg_t"] = torch.from_numpy(entry.seg[t].copy())
            item["seg_t1"] = torch.from_numpy(entry.seg[t + 1].copy())
            if entry.uv is None:
                raise NotAnEpisode(entry.path, entry.camera_problem or f"no model of camera {self.camera_name!r}")
            for key, k in (("uv_prev", max(0, t - 1)), ("uv_t", t), ("uv_t1", t + 1)):
                item[key] = torch.from_numpy(entry.uv[k].copy())
        return item

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_frames"] = {}  # a spawned worker decodes for itself instead of receiving the parent's cache
        return state

    def __repr__(self) -> str:
        w, h = self.image_size
        return (
            f"PushTransitions({len(self)} transitions, {len(self._entries)} episodes, camera={self.camera_name!r}, "
            f"{w}x{h}, skipped={len(self.skipped)})"
        )


def collate_transitions(items: list[dict]) -> dict:
    """Stack items into a batch; per-object arrays (OBJECT_KEYS) are zero-padded to the largest object
    count and "object_mask" (B, N) bool says which rows are real."""
    batch: dict = {}
    counts = [len(it["uv_t"]) for it in items] if "uv_t" in items[0] else []
    n = max(counts, default=0)
    for key in items[0]:
        values = [it[key] for it in items]
        if key in OBJECT_KEYS:
            padded = torch.zeros((len(items), n, values[0].shape[-1]), dtype=values[0].dtype)
            for i, v in enumerate(values):
                padded[i, : len(v)] = v
            batch[key] = padded
        elif isinstance(values[0], torch.Tensor):
            batch[key] = torch.stack(values)
        else:
            batch[key] = torch.as_tensor(values)
    if counts:
        batch["object_mask"] = torch.arange(n)[None, :] < torch.as_tensor(counts)[:, None]
    return batch
