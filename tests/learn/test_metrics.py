"""The section 7 metrics on hand-made masks, keypoints and a synthetic top-down camera with known answers."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from kinet_manip.data.camera import PinholeCamera
from kinet_manip.learn.metrics import (
    MetricAccumulator,
    frame_coverage,
    goal_distances,
    goal_reached,
    keypoint_forward_error,
    keypoints_near_objects,
    moved_since_reference,
    nothing_moves_error,
    object_distances,
    object_position_error,
    on_object_share,
    predicted_object_positions,
)


def _scene() -> np.ndarray:
    """64x64: object 0 a 10x10 square (rows and columns 10..19), object 1 one at 40..49."""
    seg = np.zeros((64, 64), np.uint8)
    seg[10:20, 10:20] = 1
    seg[40:50, 40:50] = 2
    return seg


def _top_down(height: float = 1.0) -> PinholeCamera:
    """Looking straight down from (0, 0, height): image u along -y, v along -x (as the logged top camera)."""
    K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 31.5], [0.0, 0.0, 1.0]])
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]
    pose[:3, 3] = [0.0, 0.0, height]
    return PinholeCamera(K, pose, 64, 64)


def _state(xy: list[tuple[float, float]], z: float = 0.02) -> np.ndarray:
    out = np.zeros((len(xy), 7))
    out[:, :2] = xy
    out[:, 2] = z
    out[:, 6] = 1.0
    return out


def test_the_module_loads_without_torch_or_robosuite():
    code = "import sys, kinet_manip.learn.metrics; print('torch' in sys.modules, 'robosuite' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == ["False", "False"]


def test_keypoints_near_objects_tolerance():
    seg = _scene()
    kp = np.array(
        [
            [21, 15],  # 2 px right of the square: counts
            [23, 15],  # 4 px: does not
            [22, 15],  # exactly 3 px: counts (inclusive)
            [15, 15],  # inside
            [21, 21],  # diagonal, sqrt(8) from the corner pixel (19, 19)
            [22, 22],  # sqrt(18) > 3
            [45.5, 38.0],  # 2 px above object 1
            [np.nan, 3.0],
            [-30, 200],  # far outside the image
        ]
    )
    np.testing.assert_array_equal(keypoints_near_objects(kp, seg), [0, -1, 0, 0, 0, -1, 1, -1, -1])
    np.testing.assert_array_equal(keypoints_near_objects(kp[:2], seg, tol_px=4.0), [0, 0])
    assert on_object_share(kp, seg) == pytest.approx(5 / 9)
    assert on_object_share(kp[[0, 1]], np.zeros((64, 64), np.uint8)) == 0.0
    assert keypoints_near_objects(np.zeros((0, 2)), seg).shape == (0,)


def test_the_nearest_object_wins_and_distances_match_a_distance_transform():
    seg = np.zeros((20, 20), np.uint8)
    seg[5:10, 2:6] = 1  # columns 2..5
    seg[5:10, 9:12] = 2  # columns 9..11
    kp = np.array([[8.0, 7], [7.0, 7], [6.5, 7]])  # [7, 7] is 2 px from both: a tie, the lower index wins
    np.testing.assert_array_equal(keypoints_near_objects(kp, seg), [1, 0, 0])
    rng = np.random.default_rng(1)
    seg = (rng.random((32, 32)) < 0.02).astype(np.uint8) * rng.integers(1, 4, (32, 32)).astype(np.uint8)
    uv = np.stack(np.meshgrid(np.arange(32), np.arange(32)), -1).reshape(-1, 2)  # (u, v) of every pixel
    dist = object_distances(uv, seg, n_objects=4)
    for i in range(3):
        edt = distance_transform_edt(seg != i + 1)
        np.testing.assert_allclose(dist[:, i], edt[uv[:, 1], uv[:, 0]], atol=1e-12)
    assert np.isinf(dist[:, 3]).all()  # object 3 has no mask


def test_frame_coverage_counts_moved_visible_objects_only():
    seg = _scene()
    on_0, on_1, off = [21, 15], [45, 51], [30, 30]
    assert frame_coverage(np.array([on_0, off]), seg, np.array([True, True])) is False
    assert frame_coverage(np.array([on_0, on_1]), seg, np.array([True, True])) is True
    assert (
        frame_coverage(np.array([on_0, off]), seg, np.array([True, False])) is True
    )  # object 1 not moved: not checked
    assert frame_coverage(np.array([off]), seg, np.array([False, False])) is None  # nothing moved: not counted
    assert frame_coverage(np.array([off]), seg, np.array([False, False, True])) is None  # object 2 invisible: skipped
    assert frame_coverage(np.array([on_0]), seg, np.array([True, False, True])) is True
    assert frame_coverage(np.array([[23, 15]]), seg, np.array([True, False]), tol_px=4.0) is True


def test_moved_since_reference_uses_xy_only():
    s0 = _state([(0.0, 0.0)] * 4)
    st = s0.copy()
    st[1, 0] = 0.019
    st[2, :2] = (0.015, 0.015)  # 2.12 cm
    st[3, 2] = 0.5  # lifted, not moved in xy
    np.testing.assert_array_equal(moved_since_reference(s0, st), [False, False, True, False])
    np.testing.assert_array_equal(moved_since_reference(s0, st, threshold_m=0.01), [False, True, True, False])


def test_the_synthetic_camera_round_trips():
    cam = _top_down()
    np.testing.assert_allclose(cam.project(np.array([0.0, 0.0, 0.0])), [31.5, 31.5])
    pts = np.array([[0.1, -0.05, 0.02], [-0.07, 0.12, 0.3]])
    np.testing.assert_allclose(cam.pixel_to_plane(cam.project(pts), pts[:, 2]), pts, atol=1e-12)


def _moved_keypoints(cam: PinholeCamera, kp_t: np.ndarray, z: float, motion: np.ndarray) -> np.ndarray:
    """Where keypoints on an object at height z go when it moves by `motion` (xy)."""
    return cam.project(cam.pixel_to_plane(kp_t, z) + np.append(motion, 0.0))


def test_object_position_error():
    cam, seg = _top_down(), _scene()
    z = 0.02
    s_t = _state([(0.10, 0.15), (-0.13, -0.13)], z)  # near where the masks lie
    motion = np.array([[0.03, -0.01], [0.004, 0.003]])
    s_t1 = s_t.copy()
    s_t1[:, :2] += motion
    kp_t = np.array([[12.0, 12], [21, 18], [30, 30]])  # two on object 0, one on nothing; none on object 1
    exact = np.concatenate([_moved_keypoints(cam, kp_t[:2], z, motion[0]), [[33.0, 30]]])
    err = object_position_error(kp_t, exact, seg, s_t, s_t1, cam)
    assert err.shape == (2,) and err[0] < 1e-9
    assert err[1] == pytest.approx(0.005)  # no keypoint: predicted not to move
    np.testing.assert_allclose(nothing_moves_error(s_t, s_t1), [math.hypot(0.03, 0.01), 0.005])
    np.testing.assert_allclose(object_position_error(kp_t, kp_t, seg, s_t, s_t1, cam), nothing_moves_error(s_t, s_t1))
    pred = predicted_object_positions(kp_t, exact, seg, s_t, cam)
    np.testing.assert_allclose(pred, s_t1[:, :2] - [[0, 0], motion[1]], atol=1e-9)
    # the mean displacement: one keypoint moved by the motion, one not -> half the motion
    half = np.array([exact[0], kp_t[1], kp_t[2]])
    np.testing.assert_allclose(
        predicted_object_positions(kp_t, half, seg, s_t, cam)[0], s_t[0, :2] + motion[0] / 2, atol=1e-9
    )
    # mapped at the object's height: the same pixels at another height give another displacement
    np.testing.assert_allclose(
        object_position_error(kp_t, exact, seg, _state([(0.10, 0.15), (-0.13, -0.13)], 0.5), s_t1, cam)[0],
        np.linalg.norm(motion[0]) * (1 - 0.5 / 0.98),
        rtol=1e-9,
    )
    with pytest.raises(ValueError):
        object_position_error(kp_t, exact[:2], seg, s_t, s_t1, cam)


def test_forward_error_and_goals():
    np.testing.assert_allclose(
        keypoint_forward_error(np.array([[0.0, 0], [1, 1]]), np.array([[3.0, 4], [1, 1]])), [5, 0]
    )
    state = _state([(0.0, 0.0), (0.1, 0.1)])
    np.testing.assert_allclose(goal_distances(state, np.array([[0.0, 0.01], [0.1, 0.13]])), [0.01, 0.03])
    assert goal_reached(state, np.array([[0.0, 0.01], [0.1, 0.12]]))
    assert not goal_reached(state, np.array([[0.0, 0.01], [0.1, 0.13]]))


def test_accumulator():
    cam, seg = _top_down(), _scene()
    z = 0.02
    acc = MetricAccumulator()
    assert math.isnan(acc.report()["coverage"]) and acc.report()["samples"] == 0
    # sample A: nothing moved since I_0 (coverage not counted); object 0 pushed 10 mm and carried exactly,
    # object 1 drifts 1 mm (not pushed) without a keypoint; one of two keypoints off the objects
    s0 = _state([(0.10, 0.15), (-0.13, -0.13)], z)
    s1 = s0.copy()
    s1[0, 0] += 0.010
    s1[1, 1] += 0.001
    kp = np.array([[15.0, 15], [30, 30]])
    pred = np.concatenate([_moved_keypoints(cam, kp[:1], z, s1[0, :2] - s0[0, :2]), kp[1:]])
    acc.add(kp, pred, seg, s0, s0, s1, cam, kp_t1_uv=pred + [3.0, 4.0])
    # sample B: object 0 moved 3 cm since I_0 and carries a keypoint (covered); pushed 20 mm, predicted still
    st = s0.copy()
    st[0, 1] += 0.03
    st1 = st.copy()
    st1[0, 0] -= 0.020
    kp = np.array([[15.0, 15], [45, 45]])
    acc.add(kp, kp, seg, s0, st, st1, cam)
    # a frame alone: object 1 moved since I_0 but carries no keypoint
    moved = s0.copy()
    moved[1, 0] += 0.05
    acc.add_frame(np.array([[15.0, 15]]), seg, s0, moved)
    r = acc.report()
    assert r["on_object"] == pytest.approx((0.5 + 1.0 + 1.0) / 3)
    assert r["coverage"] == pytest.approx(0.5) and r["coverage_frames"] == 2 and r["frames"] == 3
    assert r["position_error_mm"] == pytest.approx((0 + 20) / 2)
    assert r["nothing_moves_mm"] == pytest.approx((10 + 20) / 2)
    assert r["position_error_all_mm"] == pytest.approx((0 + 1 + 20 + 0) / 4)
    assert r["nothing_moves_all_mm"] == pytest.approx((10 + 1 + 20 + 0) / 4)
    assert r["forward_error_px"] == pytest.approx(5.0) and r["forward_keypoints"] == 2
    assert (r["samples"], r["objects"], r["pushed_objects"]) == (2, 4, 2)
