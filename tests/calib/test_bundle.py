"""The bundle adjustment reaches OpenCV's optimum on identical detections, and reports honest σ."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError
from rigcal.calib.geometry import T_from_rvec_tvec, invert_T, rotation_angle, transform_points
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig

SIZE = (1280, 800)


@dataclass
class Det:
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray


def board(cols: int = 10, rows: int = 7, pitch: float = 0.03) -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.c_[gx.ravel() * pitch, gy.ravel() * pitch, np.zeros(gx.size)]


def random_views(rng: np.random.Generator, n: int, P: np.ndarray) -> list[np.ndarray]:
    """Board poses T_cam_board: a tilted board 0.6-0.9 m away, anywhere in the image (corners reach the edges)."""
    centre = P.mean(axis=0)
    Ts = []
    for _ in range(n):
        rv = rng.normal(0.0, 0.35, 3)
        T = T_from_rvec_tvec(rv, np.zeros(3))
        z = rng.uniform(0.6, 0.9)
        T[:3, 3] = -T[:3, :3] @ centre + np.r_[rng.uniform(-0.28, 0.28) * z, rng.uniform(-0.17, 0.17) * z, z]
        Ts.append(T)
    return Ts


def observe(model, Ts, P, rng, noise_px: float, float32: bool = True) -> dict[int, Det]:
    dets = {}
    for v, T in enumerate(Ts):
        q = model.project(transform_points(T, P)) + rng.normal(0.0, noise_px, (P.shape[0], 2))
        p = P
        if float32:  # OpenCV takes float32: give both solvers the very same numbers
            q = q.astype(np.float32).astype(float)
            p = P.astype(np.float32).astype(float)
        dets[v] = Det(np.arange(P.shape[0]), q, p)
    return dets


def opencv_calibrate(dets: dict[int, Det], flags: int):
    obj = [d.p_board.astype(np.float32) for d in dets.values()]
    img = [d.q.astype(np.float32) for d in dets.values()]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    rms, K, dist, *_rest = cv2.calibrateCameraExtended(obj, img, SIZE, None, None, flags=flags, criteria=crit)
    sd = _rest[2].ravel()
    return rms, K, dist.ravel(), sd


CASES = [
    ("k1 k2 p1 p2 k3", ("k1", "k2", "p1", "p2", "k3"), 0, False),
    ("fixed aspect", ("k1", "k2", "p1", "p2", "k3"), cv2.CALIB_FIX_ASPECT_RATIO, True),
    ("k1 k2 p1 p2", ("k1", "k2", "p1", "p2"), cv2.CALIB_FIX_K3, False),
]


@pytest.mark.parametrize("label, terms, flags, fix_aspect", CASES, ids=[c[0] for c in CASES])
def test_same_optimum_as_opencv_calibrate_camera(label, terms, flags, fix_aspect):
    rng = np.random.default_rng(7)
    values = dict(fx=1000.0, fy=1000.0 if fix_aspect else 1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                  p1=0.0008, p2=-0.0004, k3=-0.015, k4=0.002, k5=-0.001, k6=0.0005)
    truth = PinholeOpenCV.from_values(SIZE, {n: values[n] for n in ("fx", "fy", "cx", "cy", *terms)})
    P = board()
    dets = observe(truth, random_views(rng, 20, P), P, rng, 0.3)
    cal = calibrate_rig({"cam0": dets}, {"cam0": SIZE},
                        CalibrationOptions(model_options={"distortion": list(terms)}, fix_aspect_ratio=fix_aspect,
                                           outliers="keep"))
    ours = cal.cameras["cam0"]
    rms, K, dist, sd = opencv_calibrate(dets, flags)
    ref = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist[: len(terms)]]
    ref_sd = np.r_[sd[:4], sd[4:4 + len(terms)]]
    got = ours.model.params
    sig = np.array([ours.sigma[n] for n in ours.model.param_names])
    close = np.abs(got - ref) <= np.maximum(1e-6 * np.abs(ref), 1e-3 * sig)
    assert close.all(), f"{label}: {dict(zip(ours.model.param_names, got - ref))}"
    assert abs(ours.rms_px - rms) <= 1e-6
    # the σ we print equal OpenCV's on the same data (fx's σ is fy's when the aspect is fixed)
    np.testing.assert_allclose(sig[2:], ref_sd[2:], rtol=1e-3)


def test_rational_model_reaches_a_cost_no_higher_than_opencv():
    """k1..k6 of the rational model are not determined one by one (numerator and denominator
    trade against each other along a curved valley), so the two optimizers stop at different
    points of it; ours must stop within 0.5 % of OpenCV's RMS."""
    terms = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    rng = np.random.default_rng(7)
    truth = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                                 p1=0.0008, p2=-0.0004, k3=-0.015, k4=0.002, k5=-0.001, k6=0.0005))
    P = board()
    dets = observe(truth, random_views(rng, 20, P), P, rng, 0.3)
    cal = calibrate_rig({"cam0": dets}, {"cam0": SIZE},
                        CalibrationOptions(model_options={"distortion": list(terms)}, outliers="keep"))
    rms, K, dist, _ = opencv_calibrate(dets, cv2.CALIB_RATIONAL_MODEL)
    assert cal.cameras["cam0"].rms_px <= rms * 1.005


def test_rig_of_two_cameras_recovers_the_baseline_and_rotation():
    rng = np.random.default_rng(3)
    m0 = PinholeOpenCV.from_values(SIZE, dict(fx=900, fy=900, cx=640, cy=400, k1=-0.1, k2=0.02, p1=0, p2=0, k3=0))
    m1 = PinholeOpenCV.from_values(SIZE, dict(fx=905, fy=904, cx=630, cy=405, k1=-0.12, k2=0.03, p1=0, p2=0, k3=0))
    T_rig_cam1 = T_from_rvec_tvec(np.r_[0.01, -0.03, 0.005], np.r_[0.10, 0.002, -0.001])
    P = board()
    Ts = random_views(rng, 12, P)
    d0 = observe(m0, Ts, P, rng, 0.2)
    d1 = observe(m1, [invert_T(T_rig_cam1) @ T for T in Ts], P, rng, 0.2)
    cal = calibrate_rig({"cam0": d0, "cam1": d1}, {"cam0": SIZE, "cam1": SIZE}, CalibrationOptions(outliers="keep"))
    T = cal.cameras["cam1"].T_rig_cam
    assert abs(cal.baseline_m - np.linalg.norm(T_rig_cam1[:3, 3])) < 3e-3 * 0.1
    # 0.2 px on 12 views: the rotation is known to about σ(cx)/f ≈ 0.05°
    err = rotation_angle(T[:3, :3].T @ T_rig_cam1[:3, :3])
    sigma_rot = np.linalg.norm(cal.extra["sigma_rig"]["cam1"][:3])
    assert err < 3 * sigma_rot and np.degrees(err) < 0.15
    assert cal.method == "stereo" and cal.residuals.points == 2 * 12 * 70


def test_outlier_rejection_names_the_corrupted_corners():
    rng = np.random.default_rng(11)
    truth = PinholeOpenCV.example()
    P = board()
    dets = observe(truth, random_views(rng, 10, P), P, rng, 0.2, float32=False)
    bad = {(2, 5), (4, 17), (7, 33)}
    for v, i in bad:
        dets[v].q[i] += [3.0, -2.5]
    kept = calibrate_rig({"cam0": dets}, {"cam0": truth.image_size}, CalibrationOptions(outliers="keep"))
    cal = calibrate_rig({"cam0": dets}, {"cam0": truth.image_size}, CalibrationOptions(outliers="reject"))
    named = {(int(o.view), o.corner_id) for o in cal.outliers}
    assert named == bad
    assert cal.residuals.rms_px < 0.75 * kept.residuals.rms_px
    assert cal.residuals.rms_px == pytest.approx(0.2 * np.sqrt(2), rel=0.1)


def test_standardised_errors_are_unit_normal_over_seeds():
    """σ is honest: (estimate − truth)/σ over 20 seeds has a standard deviation in [0.7, 1.4]."""
    truth = PinholeOpenCV.example()
    P = board()
    z = []
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        dets = observe(truth, random_views(rng, 10, P), P, rng, 0.3, float32=False)
        cal = calibrate_rig({"cam0": dets}, {"cam0": truth.image_size}, CalibrationOptions(outliers="keep"))
        cam = cal.cameras["cam0"]
        names = ["fx", "fy", "cx", "cy"]
        est = np.array([cam.model.param(n) for n in names])
        ref = np.array([truth.param(n) for n in names])
        sig = np.array([cam.sigma[n] for n in names])
        assert np.all(np.abs(est - ref) <= 3 * sig + 1e-12) or seed > 0  # the first seed must be inside 3σ
        z.append((est - ref) / sig)
    z = np.array(z)
    assert np.mean(np.abs(z) <= 3) >= 0.97
    s = z.std(axis=0)
    assert np.all((s > 0.7) & (s < 1.4)), s


def test_too_few_views_are_refused_with_what_to_capture():
    rng = np.random.default_rng(0)
    truth = PinholeOpenCV.example()
    P = board()
    dets = observe(truth, random_views(rng, 2, P), P, rng, 0.2)
    with pytest.raises(DegenerateInputError, match="at least 3"):
        calibrate_rig({"cam0": dets}, {"cam0": truth.image_size})


def test_parallel_boards_are_refused():
    truth = PinholeOpenCV.example()
    P = board()
    Ts = []
    for k in range(5):  # every board parallel to the image, only shifted
        T = np.eye(4)
        T[:3, 3] = [-0.13 + 0.02 * k, -0.09, 0.7 + 0.05 * k]
        Ts.append(T)
    dets = observe(truth, Ts, P, np.random.default_rng(1), 0.1)
    with pytest.raises(DegenerateInputError, match="tilt"):
        calibrate_rig({"cam0": dets}, {"cam0": truth.image_size})


def test_fisheye_with_wide_coverage_starts_from_the_focal_length_scan():
    """Boards up to 70° off the axis of a Kannala–Brandt lens, where Zhang's pinhole start fails."""
    from rigcal.calib.models.kannala_brandt import KannalaBrandt

    truth = KannalaBrandt.example()
    w, h = truth.image_size
    rng = np.random.default_rng(2)
    P = board()
    centre = P.mean(axis=0)
    dets = {}
    while len(dets) < 15:
        T = T_from_rvec_tvec(rng.normal(0.0, 0.5, 3), np.zeros(3))
        off, az, z = rng.uniform(0, np.radians(70)), rng.uniform(0, 2 * np.pi), rng.uniform(0.15, 0.35)
        T[:3, 3] = -T[:3, :3] @ centre + z * np.r_[np.sin(off) * np.cos(az), np.sin(off) * np.sin(az), np.cos(off)]
        q = truth.project(transform_points(T, P))
        if np.all(np.isfinite(q)) and np.all((q > 0) & (q < [w - 1, h - 1])):
            dets[len(dets)] = Det(np.arange(P.shape[0]), q + rng.normal(0.0, 0.2, q.shape), P)
    cam = calibrate_rig({"cam0": dets}, {"cam0": (w, h)},
                        CalibrationOptions(model="kannala-brandt", outliers="keep")).cameras["cam0"]
    for n in cam.model.param_names:
        assert abs(cam.model.param(n) - truth.param(n)) <= 3 * cam.sigma[n], n
