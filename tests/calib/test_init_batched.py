"""The batched start: every view's homography at once, Zhang's K and every view's pose from them.

Noise-free views of a known camera must give the true homographies (Zhang 2000 eq. 2,
H ∝ K [r1 r2 t]), the true K (eq. 9 and Appendix B) and the true poses (§3.1), to rounding; on
noisy views the batched start must agree with the per-view start it replaces (one
``cv2.findHomography`` and one back-projection per view) to the noise, and the calibration
started from it must reach OpenCV's optimum.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError
from rigcal.calib.geometry import transform_points
from rigcal.calib.init import homographies, intrinsics_from_homographies, pose_from_rays, poses_from_homographies
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import (
    CalibrationOptions,
    calibrate_rig,
    initial_model,
    initial_poses,
    planar_homographies,
)

from .test_bundle import SIZE, Det, board, observe, opencv_calibrate, random_views

K_TRUE = np.array([[1000.0, 0.0, 641.0], [0.0, 1003.0, 398.5], [0.0, 0.0, 1.0]])


def _pinhole() -> PinholeOpenCV:
    return PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5), distortion=())


def _normalised(H: np.ndarray) -> np.ndarray:
    H = np.asarray(H, dtype=float)
    return H / np.linalg.norm(H, axis=(-2, -1), keepdims=True) * np.sign(H[..., 2:3, 2:3])


def test_homographies_of_noise_free_views_are_K_r1_r2_t_even_with_different_corner_counts():
    rng = np.random.default_rng(3)
    P = board()
    Ts = random_views(rng, 12, P)
    m = _pinhole()
    # views keep 70, 69, …, 59 corners: the batch pads them and must ignore the padding
    pxy = [P[: 70 - k, :2] for k in range(12)]
    q = [m.project(transform_points(T, P[: 70 - k])) for k, T in enumerate(Ts)]
    H = homographies(pxy, q)
    assert H.shape == (12, 3, 3)
    want = np.array([K_TRUE @ T[:3, [0, 1, 3]] for T in Ts])
    np.testing.assert_allclose(H, _normalised(want), atol=1e-11)
    np.testing.assert_allclose(np.linalg.norm(H, axis=(1, 2)), 1.0, rtol=1e-14)
    assert np.all(H[:, 2, 2] > 0)


def test_homographies_agree_with_cv2_findHomography_on_noisy_views():
    """0.3 px noise: the algebraic fit and OpenCV's refined one map the board within 0.05 px."""
    rng = np.random.default_rng(4)
    P = board()
    dets = observe(_pinhole(), random_views(rng, 10, P), P, rng, 0.3)
    H = homographies([d.p_board[:, :2] for d in dets.values()], [d.q for d in dets.values()])
    for k, d in enumerate(dets.values()):
        Hcv, _ = cv2.findHomography(d.p_board[:, :2], d.q, 0)
        ph = np.c_[d.p_board[:, :2], np.ones(len(d.q))]
        a, b = ph @ H[k].T, ph @ Hcv.T
        gap = np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1)
        assert gap.max() < 0.05, (k, gap.max())


def test_a_view_with_collinear_or_too_few_corners_is_refused():
    P = board()
    line = P[P[:, 1] == 0]  # one row of the board: collinear
    m = _pinhole()
    T = random_views(np.random.default_rng(0), 1, P)[0]
    good = (P[:, :2], m.project(transform_points(T, P)))
    bad = (line[:, :2], m.project(transform_points(T, line)))
    with pytest.raises(DegenerateInputError, match="collinear"):
        homographies([good[0], bad[0]], [good[1], bad[1]])
    with pytest.raises(DegenerateInputError, match="at least 4 points, got 3"):
        homographies([P[:3, :2]], [good[1][:3]])
    assert homographies([], []).shape == (0, 3, 3)


def test_zhang_K_and_poses_of_noise_free_views_are_exact():
    rng = np.random.default_rng(5)
    P = board()
    Ts = random_views(rng, 8, P)
    m = _pinhole()
    H = homographies([P[:, :2]] * 8, [m.project(transform_points(T, P)) for T in Ts])
    K = intrinsics_from_homographies(H, SIZE)
    np.testing.assert_allclose(K, K_TRUE, rtol=1e-9, atol=1e-9)
    T_est = poses_from_homographies(H, K)
    np.testing.assert_allclose(T_est, np.array(Ts), atol=1e-10)
    # the list form of the homographies gives the same K
    np.testing.assert_array_equal(intrinsics_from_homographies(list(H), SIZE), K)


def test_poses_of_a_board_at_constant_nonzero_z_are_corrected_by_z_r3():
    rng = np.random.default_rng(6)
    P = board()
    P[:, 2] = 0.012  # a board whose points sit 12 mm off its own plane origin
    Ts = random_views(rng, 5, P)
    m = _pinhole()
    H = homographies([P[:, :2]] * 5, [m.project(transform_points(T, P)) for T in Ts])
    np.testing.assert_allclose(poses_from_homographies(H, K_TRUE, np.full(5, 0.012)), np.array(Ts), atol=1e-10)


def test_batched_start_matches_the_per_view_start_it_replaces():
    """On 0.3 px views: K within 0.5 %, poses within 5 mrad and 5 mm of one findHomography and
    one back-projection per view (the previous start)."""
    rng = np.random.default_rng(8)
    P = board()
    truth = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                                 p1=0.0008, p2=-0.0004, k3=-0.015))
    dets = list(observe(truth, random_views(rng, 30, P), P, rng, 0.3).values())
    planar = planar_homographies(dets)
    np.testing.assert_array_equal(planar.index, np.arange(30))
    m0 = initial_model("pinhole-opencv", {}, SIZE, dets, planar)
    K_old = intrinsics_from_homographies([cv2.findHomography(d.p_board[:, :2], d.q, 0)[0] for d in dets], SIZE)
    np.testing.assert_allclose(m0.K(), K_old, rtol=5e-3)
    new = initial_poses(m0, dets, planar)
    for T, d in zip(new, dets):
        T_old = pose_from_rays(m0, d.q, d.p_board)
        assert np.abs(T[:3, :3] - T_old[:3, :3]).max() < 5e-3
        assert np.abs(T[:3, 3] - T_old[:3, 3]).max() < 5e-3


def test_other_models_and_3d_views_are_posed_through_back_projection():
    rng = np.random.default_rng(9)
    P = board()
    m = _pinhole()
    distorted = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.1))
    Ts = random_views(rng, 4, P)
    P3 = P.copy()
    P3[::7, 2] = 0.02  # a 3-D target
    dets = [Det(np.arange(70), m.project(transform_points(T, P)), P) for T in Ts[:3]]
    dets.append(Det(np.arange(70), m.project(transform_points(Ts[3], P3)), P3))
    planar = planar_homographies(dets)
    np.testing.assert_array_equal(planar.index, [0, 1, 2])
    poses = initial_poses(m, dets, planar)
    np.testing.assert_array_equal(poses[3], pose_from_rays(m, dets[3].q, dets[3].p_board))
    np.testing.assert_allclose(np.array(poses), np.array(Ts), atol=1e-8)
    # a model with distortion is not Zhang's pinhole: every view through its back-projection
    for T, d in zip(initial_poses(distorted, dets), dets):
        np.testing.assert_array_equal(T, pose_from_rays(distorted, d.q, d.p_board))


def test_calibration_from_the_batched_start_reaches_opencv():
    """30 views, 0.3 px: the optimum is OpenCV's to 1e-6 relative or 5e-6 σ, the RMS to 1e-9 px."""
    rng = np.random.default_rng(10)
    P = board()
    truth = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                                 p1=0.0008, p2=-0.0004, k3=-0.015))
    dets = observe(truth, random_views(rng, 30, P), P, rng, 0.3)
    cal = calibrate_rig({"cam0": dets}, {"cam0": SIZE}, CalibrationOptions(outliers="keep"))
    rms, K, dist, _ = opencv_calibrate(dets, 0)
    cam = cal.cameras["cam0"]
    want = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist[:5]]
    sig = np.array([cam.sigma[n] for n in cam.model.param_names])
    d = np.abs(cam.model.params - want)
    assert np.all(d <= np.maximum(1e-6 * np.abs(want), 5e-6 * sig)), d / sig
    assert abs(cal.residuals.rms_px - rms) <= 1e-9
    assert [v.name for v in cal.views] == [str(i) for i in range(30)]
    assert all(v.points == {"cam0": 70} for v in cal.views)
