"""The wide-angle start (Scaramuzza et al. 2006 linear calibration, then the model fitted to its
rays) on 200° lenses whose corners reach past 90°: every wide model recovers its own truth, views
that cannot be started are left out and named, and a fit that does not converge fails its
convergence check.

Corners are the lens's exact projections plus N(0, σ²) per coordinate (σ = 0.05 px), no
rendering: the z-score study over 20 seeds is ``bench/bench_wide.py``; here one seed per case. With
N corners and P unknowns a fit leaves an RMS of the residual norm of σ √(2 (2N − P) / 2N) with a
relative spread of 1/√(4N) (N ≈ 1200: 1.4 %), so the bounds ±5 % are 3.5 spreads.
"""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.detect import Detection
from rigcal.calib.geometry import transform_points
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import CONVERGENCE_RMS_LIMIT_PX, CalibrationOptions, calibrate_rig
from rigcal.calib.wide_init import wide_start
from rigcal.testing.wide_sessions import wide_corner_views

NOISE_PX = 0.05
MODELS = ("kannala-brandt", "omnidir", "double-sphere", "eucm")


def off_axis_deg(truth, dets, cam="cam0") -> float:
    """The largest angle from the optical axis (degrees) among the corners seen."""
    worst = 0.0
    for k, T in enumerate(truth.T_rig_board):
        d = dets[cam][f"{k:02d}"]
        if len(d):
            p = transform_points(np.linalg.inv(truth.T_rig_cam[cam]) @ T, d.p_board)
            worst = max(worst, float(np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=1))).max()))
    return worst


def z_scores(cal, truth) -> dict[str, float]:
    return {f"{c}/{n}": (r.model.param(n) - truth.models[c].param(n)) / s
            for c, r in cal.cameras.items() for n, s in r.sigma.items()}


def expected_rms(cal) -> float:
    n = cal.residuals.points
    p = sum(len(r.sigma) for r in cal.cameras.values()) + 6 * cal.residuals.views + 6 * (len(cal.cameras) - 1)
    return NOISE_PX * np.sqrt(2.0 * (2 * n - p) / (2 * n))


@pytest.mark.parametrize("kind", MODELS)
@pytest.mark.parametrize("seed", [3])
def test_each_wide_model_recovers_its_200_degree_lens(kind, seed):
    truth, dets, sizes = wide_corner_views(kind, 24, seed=seed, noise_px=NOISE_PX)
    assert off_axis_deg(truth, dets) > 95.0  # corners well past 90°
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model=kind, outliers="keep"))
    z = z_scores(cal, truth)
    assert max(abs(v) for v in z.values()) < 4.0, z
    assert cal.residuals.rms_px == pytest.approx(expected_rms(cal), rel=0.05)
    assert [c.passed for c in cal.checks if c.name == "convergence"] == [True]


@pytest.mark.parametrize("kind", ["omnidir", "double-sphere"])
def test_a_wide_stereo_head_recovers_both_lenses_and_the_baseline(kind):
    truth, dets, sizes = wide_corner_views(kind, 22, stereo=True, seed=4, noise_px=NOISE_PX)
    assert off_axis_deg(truth, dets, "cam1") > 95.0
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model=kind, outliers="keep"))
    z = z_scores(cal, truth)
    assert max(abs(v) for v in z.values()) < 4.0, z
    assert cal.residuals.rms_px == pytest.approx(expected_rms(cal), rel=0.05)
    # baseline against the truth within 4 σ of its translation components
    sig_t = np.linalg.norm(cal.extra["sigma_rig"]["cam1"][3:])
    assert abs(cal.baseline_m - np.linalg.norm(truth.T_rig_cam["cam1"][:3, 3])) < 4 * sig_t


def test_the_start_is_within_a_pixel_on_every_view():
    """The linear start alone (before any bundle) already lands every view's corners within about
    a pixel: the rays it found are the lens's."""
    truth, dets, sizes = wide_corner_views("kannala-brandt", 24, seed=5, noise_px=NOISE_PX)
    start = wide_start("kannala-brandt", {}, sizes["cam0"], dets["cam0"])
    assert not start.skipped
    assert max(start.start_error_px.values()) < 1.5
    # the focal length of the equidistant part within 1 % before any refinement
    assert start.model.param("fx") == pytest.approx(truth.models["cam0"].param("fx"), rel=0.01)


def spoil(dets: dict[str, Detection], truth) -> dict[str, Detection]:
    """The views of ``dets`` plus three that cannot be started: a single row of corners (collinear),
    four corners, and a frame of the same board seen by another camera (a 90° pinhole)."""
    out = dict(dets)
    d = dets["05"]
    row = d.p_board[:, 1] == d.p_board[0, 1]
    out["row"] = Detection(d.ids[row], d.q[row], d.p_board[row])
    out["four"] = Detection(d.ids[:4], d.q[:4], d.p_board[:4])
    pin = PinholeOpenCV.from_values((640, 640), dict(fx=320.0, fy=320.0, cx=319.5, cy=319.5, k1=0.0, k2=0.0,
                                                     p1=0.0, p2=0.0, k3=0.0))
    T = np.eye(4)
    T[:3, :3] = np.array([[0.94, 0.0, 0.342], [0.0, 1.0, 0.0], [-0.342, 0.0, 0.94]])
    T[:3, 3] = [0.05, -0.1, 0.3]
    q = pin.project(transform_points(T, d.p_board))
    out["foreign"] = Detection(d.ids, q, d.p_board)
    return out


@pytest.mark.parametrize("kind", ["kannala-brandt", "eucm"])
def test_views_that_cannot_be_started_are_left_out_and_named(kind):
    """The issue's run stopped at the first such view ("the board points of a view are collinear;
    no homography"); here each is named with its reason, and the rest calibrate the lens."""
    truth, dets, sizes = wide_corner_views(kind, 20, seed=6, noise_px=NOISE_PX)
    cal = calibrate_rig({"cam0": spoil(dets["cam0"], truth)}, sizes, CalibrationOptions(model=kind))
    reasons = {s["view"]: s["reason"] for s in cal.extra["skipped_views"]}
    assert set(reasons) == {"row", "four", "foreign"}
    assert "collinear" in reasons["row"]
    assert "4 corners, fewer than 6" in reasons["four"]
    assert "do not fit the lens" in reasons["foreign"]
    assert cal.residuals.views == 20
    z = z_scores(cal, truth)
    assert max(abs(v) for v in z.values()) < 4.0, z


def test_a_bundle_stopped_before_convergence_fails_its_check():
    truth, dets, sizes = wide_corner_views("omnidir", 20, seed=7, noise_px=NOISE_PX)
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model="omnidir", outliers="keep", max_iterations=2))
    (check,) = [c for c in cal.checks if c.name == "convergence"]
    assert not check.passed
    assert check.detail.startswith("the bundle did not converge: iteration limit reached")
    assert check.action


def test_a_fit_far_above_any_detector_noise_fails_its_check():
    """Corners 3 px off (a board that bends, a detector gone wrong): the bundle converges, but to
    an RMS no detector's noise explains — not a success."""
    truth, dets, sizes = wide_corner_views("double-sphere", 20, seed=8, noise_px=3.0)
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model="double-sphere", outliers="keep"))
    (check,) = [c for c in cal.checks if c.name == "convergence"]
    assert check.value > 3 * CONVERGENCE_RMS_LIMIT_PX
    assert not check.passed
    assert "far above a detector's noise" in check.detail


def test_cv2_omnidir_and_ours_reach_the_same_optimum_on_the_same_corners():
    """Mei's model as ``cv2.omnidir.calibrate`` fits it (skew fixed at 0) and as the bundle does,
    on the views OpenCV kept: the same sum of squared residuals to 1e-5 and every parameter within
    0.1 of its σ (OpenCV stops along the ξ–f valley a little early; ours is never the worse).
    The time ratio is ``bench/bench_wide.py``'s."""
    import cv2

    truth, dets, sizes = wide_corner_views("omnidir", 20, seed=0, noise_px=NOISE_PX)
    d = {k: v for k, v in dets["cam0"].items() if len(v) >= 6}
    keys = list(d)
    obj = [d[k].p_board.reshape(1, -1, 3) for k in keys]
    img = [d[k].q.reshape(1, -1, 2) for k in keys]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-12)
    _, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, sizes["cam0"], None, None, None,
                                                           cv2.omnidir.CALIB_FIX_SKEW, criteria)
    used = [keys[i] for i in idx.ravel()]
    assert len(used) >= 18
    cost_cv2 = 0.0
    for i, r, t in zip(idx.ravel(), rvecs, tvecs):
        q, _ = cv2.omnidir.projectPoints(obj[i], r, t, K, float(xi.ravel()[0]), D)
        cost_cv2 += float(np.sum((q.reshape(-1, 2) - img[i].reshape(-1, 2)) ** 2))
    cal = calibrate_rig({"cam0": {k: d[k] for k in used}}, sizes, CalibrationOptions(model="omnidir", outliers="keep"))
    cost_ours = cal.residuals.rms_px**2 * cal.residuals.points
    assert cost_ours <= cost_cv2 * (1 + 1e-9)
    assert cost_cv2 == pytest.approx(cost_ours, rel=1e-5)
    m, sigma = cal.cameras["cam0"].model, cal.cameras["cam0"].sigma
    theirs = dict(xi=float(xi.ravel()[0]), fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
                  **dict(zip(("k1", "k2", "p1", "p2"), D.ravel())))
    for n, s in sigma.items():
        assert abs(theirs[n] - m.param(n)) < 0.1 * s, n
