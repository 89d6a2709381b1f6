"""The evaluation metrics, defined once as pure functions on numpy arrays.

Every keypoint here is in PIXELS (u, v) = (column, row), pixel centres at integer values, as the
segmentations index them; convert a model's normalised keypoints with data.coords.normalised_to_pixels.
Segmentations are (H, W) uint8, 0 background and i + 1 for object i. States are (N, 7) poses
[x, y, z, qx, qy, qz, qw] in metres. Only numpy is imported (a camera is anything with
`pixel_to_plane(uv, z)`, e.g. data.camera.PinholeCamera), so this module loads without torch.

    acc = MetricAccumulator()
    for sample in samples:
        acc.add(kp_t, kp_pred, seg_t, state_0, state_t, state_t1, camera, kp_t1_uv=kp_t1)
    acc.report()   # {"on_object": ..., "coverage": ..., "position_error_mm": ..., ...}
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from kinet_manip.data.camera import PinholeCamera  # noqa: F401  (the usual camera)

__all__ = [
    "GOAL_TOLERANCE_M",
    "MOVED_THRESHOLD_M",
    "PUSHED_THRESHOLD_M",
    "TOL_PX",
    "MetricAccumulator",
    "frame_coverage",
    "goal_distances",
    "goal_reached",
    "keypoint_forward_error",
    "keypoints_near_objects",
    "moved_since_reference",
    "nothing_moves_error",
    "object_distances",
    "object_position_error",
    "on_object_share",
    "predicted_object_positions",
]

TOL_PX = 3.0
"""A keypoint lies "on" an object when a pixel centre of its mask is within this many pixels (keypoints mark
edges and corners, often just outside the mask)."""
MOVED_THRESHOLD_M = 0.02
"""An object has moved since the reference frame I_0 when its xy position changed by more than this."""
PUSHED_THRESHOLD_M = 0.005
"""An object was pushed between t and t + 1 when its xy position changed by more than this (5 mm)."""
GOAL_TOLERANCE_M = 0.02
"""MPC success: every object within this xy distance of its goal."""


class PlaneCamera(Protocol):
    def pixel_to_plane(self, uv: np.ndarray, z: float | np.ndarray) -> np.ndarray: ...


# --- keypoints and masks ---------------------------------------------------------------------------
def object_distances(kp_uv: np.ndarray, seg: np.ndarray, n_objects: int | None = None) -> np.ndarray:
    """(K, N) Euclidean distance in pixels from each keypoint to the nearest pixel centre of each object's mask.

    inf where an object's mask is empty or the keypoint is not finite. N defaults to the largest label in
    `seg`. Brute force over mask pixels, vectorised: O(K x mask pixels), about 1 ms for 64 keypoints at 64x64.
    """
    kp = np.asarray(kp_uv, dtype=float).reshape(-1, 2)
    seg = np.asarray(seg)
    rows, cols = np.nonzero(seg)
    labels = seg[rows, cols].astype(np.int64) - 1
    if n_objects is None:
        n_objects = int(labels.max()) + 1 if len(labels) else 0
    out = np.full((len(kp), n_objects), np.inf)
    keep = labels < n_objects
    rows, cols, labels = rows[keep], cols[keep], labels[keep]
    if len(labels) == 0 or len(kp) == 0:
        return out
    order = np.argsort(labels, kind="stable")
    rows, cols, labels = rows[order], cols[order], labels[order]
    present, starts = np.unique(labels, return_index=True)
    d2 = (kp[:, 0:1] - cols[None, :]) ** 2 + (kp[:, 1:2] - rows[None, :]) ** 2  # (K, P)
    out[:, present] = np.sqrt(np.minimum.reduceat(d2, starts, axis=1))
    out[~np.isfinite(kp).all(axis=1)] = np.inf
    return out


def keypoints_near_objects(
    kp_uv: np.ndarray, seg: np.ndarray, tol_px: float = TOL_PX, n_objects: int | None = None
) -> np.ndarray:
    """(K,) int: for each keypoint the 0-based object (seg value - 1) whose mask has a pixel centre within
    `tol_px` (inclusive) of it, or -1. When several do, the nearest wins (ties: the lower index)."""
    dist = object_distances(kp_uv, seg, n_objects)
    if dist.shape[1] == 0:
        return np.full(len(dist), -1, dtype=np.int64)
    nearest = np.argmin(dist, axis=1)
    return np.where(dist[np.arange(len(dist)), nearest] <= tol_px, nearest, -1).astype(np.int64)


def on_object_share(kp_uv: np.ndarray, seg: np.ndarray, tol_px: float = TOL_PX) -> float:
    """Share of the keypoints that lie within `tol_px` of any object's mask (nan for no keypoints)."""
    owners = keypoints_near_objects(kp_uv, seg, tol_px)
    return float(np.mean(owners >= 0)) if len(owners) else float("nan")


def frame_coverage(kp_uv: np.ndarray, seg: np.ndarray, moved: np.ndarray, tol_px: float = TOL_PX) -> bool | None:
    """Whether every moved object carries at least one keypoint within `tol_px` of its mask.

    moved: (N,) bool, from `moved_since_reference`. Objects whose mask is empty in `seg` (fully occluded or
    out of view) are skipped: no keypoint can mark them. None when no moved object is left to check (the frame
    is not counted: an object that has not moved is reconstructed from I_0 and needs no keypoint).
    """
    moved = np.asarray(moved, dtype=bool).reshape(-1)
    seg = np.asarray(seg)
    visible = np.array([np.any(seg == i + 1) for i in range(len(moved))], dtype=bool)
    check = moved & visible
    if not check.any():
        return None
    dist = object_distances(kp_uv, seg, len(moved))
    carried = (dist <= tol_px).any(axis=0) if len(dist) else np.zeros(len(moved), dtype=bool)
    return bool(np.all(carried[check]))


# --- object motion -----------------------------------------------------------------------------------
def _xy_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return np.linalg.norm(a[..., :2] - b[..., :2], axis=-1)


def moved_since_reference(
    state_0: np.ndarray, state_t: np.ndarray, threshold_m: float = MOVED_THRESHOLD_M
) -> np.ndarray:
    """(N,) bool: objects whose xy position at t is more than `threshold_m` from that at I_0."""
    return _xy_distance(state_0, state_t) > threshold_m


def plane_step(camera: PlaneCamera, uv_from: np.ndarray, uv_to: np.ndarray, z: float | np.ndarray) -> np.ndarray:
    """(M, 2) table-plane xy displacement of pixels uv_from -> uv_to (M, 2 each), both mapped to height z
    (NaN where a ray misses the plane)."""
    to = camera.pixel_to_plane(np.asarray(uv_to, dtype=float), z)[:, :2]
    return to - camera.pixel_to_plane(np.asarray(uv_from, dtype=float), z)[:, :2]


def predicted_object_positions(
    kp_t_uv: np.ndarray,
    kp_pred_uv: np.ndarray,
    seg_t: np.ndarray,
    state_t: np.ndarray,
    camera: PlaneCamera,
    tol_px: float = TOL_PX,
) -> np.ndarray:
    """(N, 2) xy positions at t + 1 predicted from keypoint motion.

    The keypoints on object i at time t (`keypoints_near_objects` on seg_t with `tol_px`; the default 3 px is
    the coverage tolerance, so the keypoints counted as marking an object are the ones that carry it) move
    it by their mean displacement kp_t -> kp_pred, each end mapped by `camera` to the horizontal plane at the
    object's true height z_t (state_t[i, 2], its body origin). Keypoints whose rays miss that plane are
    dropped; an object with no keypoint left is predicted not to move.
    """
    state_t = np.asarray(state_t, dtype=float)
    kp_t = np.asarray(kp_t_uv, dtype=float).reshape(-1, 2)
    kp_pred = np.asarray(kp_pred_uv, dtype=float).reshape(-1, 2)
    if kp_t.shape != kp_pred.shape:
        raise ValueError(f"kp_t_uv {kp_t.shape} and kp_pred_uv {kp_pred.shape} must hold the same keypoints")
    n = len(state_t)
    owners = keypoints_near_objects(kp_t, seg_t, tol_px, n_objects=n)
    pred = state_t[:, :2].copy()
    for i in np.unique(owners[owners >= 0]):
        mine = owners == i
        z = state_t[i, 2]
        step = plane_step(camera, kp_t[mine], kp_pred[mine], z)
        step = step[np.isfinite(step).all(axis=1)]
        if len(step):
            pred[i] += step.mean(axis=0)
    return pred


def object_position_error(
    kp_t_uv: np.ndarray,
    kp_pred_uv: np.ndarray,
    seg_t: np.ndarray,
    state_t: np.ndarray,
    state_t1: np.ndarray,
    camera: PlaneCamera,
    tol_px: float = TOL_PX,
) -> np.ndarray:
    """(N,) metres: xy distance from `predicted_object_positions` to the true positions at t + 1."""
    pred = predicted_object_positions(kp_t_uv, kp_pred_uv, seg_t, state_t, camera, tol_px)
    return _xy_distance(pred, state_t1)


def positions_from_pixels(
    uv_t: np.ndarray, uv_pred: np.ndarray, state_t: np.ndarray, camera: PlaneCamera
) -> np.ndarray:
    """(N, 2) xy positions at t + 1 of a model that predicts object positions in the image directly
    (the baselines): each object's true position at t plus the displacement uv_t -> uv_pred (pixels,
    (N, 2) each) mapped to the plane at its height, as `predicted_object_positions` does for keypoints."""
    state_t = np.asarray(state_t, dtype=float)
    step = plane_step(camera, uv_t, uv_pred, state_t[:, 2])
    return state_t[:, :2] + np.where(np.isfinite(step), step, 0.0)


def nothing_moves_error(state_t: np.ndarray, state_t1: np.ndarray) -> np.ndarray:
    """(N,) metres: the error of the baseline that predicts every object stays where it is at t."""
    return _xy_distance(state_t, state_t1)


def keypoint_forward_error(kp_pred_uv: np.ndarray, kp_t1_uv: np.ndarray) -> np.ndarray:
    """(K,) pixels: ||x_hat_{t+1} - f_kp(I_{t+1})|| per keypoint."""
    a = np.asarray(kp_pred_uv, dtype=float).reshape(-1, 2)
    b = np.asarray(kp_t1_uv, dtype=float).reshape(-1, 2)
    return np.linalg.norm(a - b, axis=-1)


# --- MPC -------------------------------------------------------------------------------------------------
def goal_distances(state: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(N,) metres: xy distance of each object to its goal (goal (N, 2) xy or (N, 7) poses)."""
    return _xy_distance(state, goal)


def goal_reached(state: np.ndarray, goal: np.ndarray, tol_m: float = GOAL_TOLERANCE_M) -> bool:
    """MPC success: every object within `tol_m` (xy) of its goal."""
    return bool(np.all(goal_distances(state, goal) <= tol_m))


# --- accumulation ----------------------------------------------------------------------------------------
def _mean(values: list[float], scale: float = 1.0) -> float:
    return float(np.mean(values)) * scale if len(values) else float("nan")


class MetricAccumulator:
    """Collects per-sample results and reports the section 7 numbers over everything added.

    `report()` keys (nan where nothing was counted; the *_count keys say how much was):
        on_object: mean over frames of `on_object_share` (share of keypoints within tol_px of an object).
        coverage: share of counted frames (`frame_coverage` not None) in which every object moved more than
            MOVED_THRESHOLD_M since I_0 carries a keypoint.
        position_error_mm: mean `object_position_error` over (sample, object) pairs of objects pushed between
            t and t + 1 (moved more than PUSHED_THRESHOLD_M); nothing_moves_mm: the baseline on the same pairs.
        position_error_all_mm, nothing_moves_all_mm: the same over every (sample, object) pair.
        forward_error_px: mean `keypoint_forward_error` over every keypoint of the samples given kp_t1.
        frames, coverage_frames, samples, objects, pushed_objects, forward_keypoints: counts.
    """

    def __init__(
        self,
        tol_px: float = TOL_PX,
        moved_threshold_m: float = MOVED_THRESHOLD_M,
        pushed_threshold_m: float = PUSHED_THRESHOLD_M,
    ) -> None:
        self.tol_px = tol_px
        self.moved_threshold_m = moved_threshold_m
        self.pushed_threshold_m = pushed_threshold_m
        self.on_object: list[float] = []
        self.covered: list[bool] = []
        self.errors: list[np.ndarray] = []
        self.baseline: list[np.ndarray] = []
        self.pushed: list[np.ndarray] = []
        self.forward: list[np.ndarray] = []

    def add_frame(self, kp_uv: np.ndarray, seg: np.ndarray, state_0: np.ndarray, state: np.ndarray) -> None:
        """One frame's keypoints f_kp(I) with its segmentation and object poses (on-object share, coverage)."""
        if len(np.asarray(kp_uv).reshape(-1, 2)):
            self.on_object.append(on_object_share(kp_uv, seg, self.tol_px))
        moved = moved_since_reference(state_0, state, self.moved_threshold_m)
        covered = frame_coverage(kp_uv, seg, moved, self.tol_px)
        if covered is not None:
            self.covered.append(covered)

    def add_transition(
        self,
        kp_t_uv: np.ndarray,
        kp_pred_uv: np.ndarray,
        seg_t: np.ndarray,
        state_t: np.ndarray,
        state_t1: np.ndarray,
        camera: PlaneCamera,
        kp_t1_uv: np.ndarray | None = None,
    ) -> None:
        """One predicted transition: object position errors, the nothing-moves baseline, the forward error."""
        self.add_positions(
            predicted_object_positions(kp_t_uv, kp_pred_uv, seg_t, state_t, camera, self.tol_px), state_t, state_t1
        )
        if kp_t1_uv is not None:
            self.forward.append(keypoint_forward_error(kp_pred_uv, kp_t1_uv))

    def add_positions(self, predicted_xy: np.ndarray, state_t: np.ndarray, state_t1: np.ndarray) -> None:
        """One transition's predicted object positions (N, 2) at t + 1: the position errors and the
        nothing-moves baseline, on the same pushed-object selection for every model."""
        self.errors.append(_xy_distance(predicted_xy, state_t1))
        self.baseline.append(nothing_moves_error(state_t, state_t1))
        self.pushed.append(self.baseline[-1] > self.pushed_threshold_m)

    def add(
        self,
        kp_t_uv: np.ndarray,
        kp_pred_uv: np.ndarray,
        seg_t: np.ndarray,
        state_0: np.ndarray,
        state_t: np.ndarray,
        state_t1: np.ndarray,
        camera: PlaneCamera,
        kp_t1_uv: np.ndarray | None = None,
    ) -> None:
        """`add_frame` on frame t and `add_transition` t -> t + 1 for one sample."""
        self.add_frame(kp_t_uv, seg_t, state_0, state_t)
        self.add_transition(kp_t_uv, kp_pred_uv, seg_t, state_t, state_t1, camera, kp_t1_uv)

    def report(self) -> dict[str, float | int]:
        errors = np.concatenate(self.errors) if self.errors else np.zeros(0)
        baseline = np.concatenate(self.baseline) if self.baseline else np.zeros(0)
        pushed = np.concatenate(self.pushed) if self.pushed else np.zeros(0, dtype=bool)
        forward = np.concatenate(self.forward) if self.forward else np.zeros(0)
        return {
            "on_object": _mean(self.on_object),
            "coverage": _mean(self.covered),
            "position_error_mm": _mean(errors[pushed], 1e3),
            "nothing_moves_mm": _mean(baseline[pushed], 1e3),
            "position_error_all_mm": _mean(errors, 1e3),
            "nothing_moves_all_mm": _mean(baseline, 1e3),
            "forward_error_px": _mean(forward),
            "frames": len(self.on_object),
            "coverage_frames": len(self.covered),
            "samples": len(self.errors),
            "objects": len(errors),
            "pushed_objects": int(pushed.sum()),
            "forward_keypoints": len(forward),
        }
