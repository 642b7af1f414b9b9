"""Tsai's method on published data: Willson's synthetic set (generator truth, NiftyCal, Calib.txt),
OpenCV's calib1.dat (Bouguet) and Zhang's 1998 data (Zhang's result)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.io.points import read_calib1_reference, read_points
from rigcal.calib.point_methods import calibrate_points
from rigcal.calib.tsai import (
    F_MIRROR,
    Sensor,
    calibrate_view,
    calibrate_views,
    image_plane,
    noncoplanar_linear,
    refine_f_pz_kappa1,
)

WILLSON_SENSOR = Sensor(dx=0.023, dy=0.023, ncx=576, nfx=576, cx=258.0, cy=204.0)
WILLSON_SIZE = (576, 384)


@pytest.fixture(scope="module")
def willson(shared_data):
    pts = read_points(shared_data / "tsai_willson_noncoplanar_synthetic" / "ncc_data.txt", "willson", unit="mm")
    return pts.views[0]


def test_willson_full_refinement_against_the_generator_truth(willson):
    p, q = willson
    r = calibrate_view(p, q, WILLSON_SIZE, WILLSON_SENSOR)
    truth = {"f": 70.0, "kappa1": -6.0e-4, "cx": 262.0, "cy": 212.0, "sx": 1.0}
    # The bound: 3 standard deviations of the fit's own covariance, s² (JᵀJ)⁻¹ with s² the residual
    # variance. The residuals carry both noises of the generator (0.02 px in the image and 0.04 mm on
    # the target, 0.04 mm · 3043 px / 2000 mm = 0.061 px), so s = 0.063 px covers them.
    assert 0.055 < r.rms_px / np.sqrt(2) < 0.07
    for k, v in truth.items():
        assert abs(r.model.param(k) - v) < 3.0 * r.sigma[k], (k, r.model.param(k), r.sigma[k])
    assert abs(r.T_cam_world[2, 3] - 2.000) < 3.0 * r.sigma["tz"]  # metres: the reader converts mm
    assert abs(r.model.param("f") - 70.0) < 0.01 * 70.0


def test_willson_reproduces_niftycal(willson):
    p, q = willson
    r = calibrate_view(p, q, WILLSON_SIZE, WILLSON_SENSOR)
    K = r.model.K()
    # NiftyCal REG-TsaiRefNCP (tolerance 0.01): fx 3041.15, cx 262.302, cy 212.689, RMS 0.0898487 px
    assert abs(K[0, 0] - 3041.15) / 3041.15 < 1e-3
    assert abs(K[0, 2] - 262.302) < 0.01
    assert abs(K[1, 2] - 212.689) < 0.5 * r.sigma["cy"]  # 0.33 px apart: half a sigma
    assert abs(r.rms_px - 0.0898487) / 0.0898487 < 0.01
    assert r.rms_px <= 0.0898487  # our optimum of the pixel error is not worse than theirs


def test_willson_centre_held_reproduces_calib_txt(willson):
    p, q = willson
    dpx, dpy = WILLSON_SENSOR.pitch(WILLSON_SIZE)
    xt = image_plane(q, dpx, dpy, 258.0, 204.0)
    lin = noncoplanar_linear(p @ F_MIRROR, xt, orthonormalize="rpy")
    R = F_MIRROR @ lin["R"] @ F_MIRROR
    t = F_MIRROR @ lin["t"] * 1000.0  # mm, as Calib.txt
    calib_R = np.array([[0.99920441, -0.02072557, 0.03407333], [0.03492649, 0.86719690, -0.49673904],
                        [-0.01925309, 0.49753390, 0.86723084]])
    assert np.max(np.abs(R - calib_R)) < 1e-8
    assert abs(lin["sx"] - 1.00015822) < 1e-8
    assert abs(t[1] - -79.79491341) < 1e-6
    # Calib.txt's Tx is ours times sx: that program takes Tx = a4·Ty without dividing by sx (a4 = sx Tx/Ty)
    assert abs(t[0] * lin["sx"] - -97.40870499) < 1e-6
    # with its Tx, f, Tz and κ1 from both coordinates of the undistorted sensor plane (Willson's
    # ncc_compute_exact_f_and_Tz) agree with Calib.txt to 3e-5
    t_theirs = lin["t"].copy()
    t_theirs[0] *= lin["sx"]
    f, tz, k1, _ = refine_f_pz_kappa1(p @ F_MIRROR, xt / [lin["sx"], 1.0], lin["R"], t_theirs, lin["f"], dpy,
                                      coordinates="xy")
    assert abs(f - 68.16292882) / 68.16292882 < 3e-5
    assert abs(tz * 1000.0 - 1946.46205476) / 1946.46205476 < 3e-5
    assert abs(k1 - -0.00060394) / 0.00060394 < 3e-5
    # the method as rigcal runs it (Tx divided by sx) differs from those by what the 1.6e-4 in Tx makes
    r = calibrate_view(p, q, WILLSON_SIZE, WILLSON_SENSOR, fix_center=True, full=False, orthonormalize="rpy",
                       coordinates="xy")
    assert abs(r.model.param("f") - 68.16292882) / 68.16292882 < 1e-3
    assert abs(r.model.param("kappa1") - -0.00060394) / 0.00060394 < 2e-3


def _opencv(views, size, flags):
    obj = [p.astype(np.float32) for p, _ in views]
    img = [q.astype(np.float32) for _, q in views]
    rms, K, d, _, _ = cv2.calibrateCamera(obj, img, size, None, None, flags=flags)
    return K, d.ravel(), rms


def test_calib1_against_bouguet(shared_data):
    path = shared_data / "opencv_testdata_calib1_points" / "calib1.dat"
    pts = read_points(path)
    ref = read_calib1_reference(path)
    tsai = calibrate_points("tsai", pts.views, pts.image_size)
    K = tsai.cameras["cam0"].model.K()
    ours = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    # within 3 of Bouguet's standard deviations, but fy is 13.6 px (1.5 sigma) low and cx 7.4 px high:
    for k, v in ours.items():
        assert abs(v - ref[k]) < 3.0 * ref["sigma"][k], (k, v, ref[k])
    # the difference is Tsai's model: no tangential terms (and one radial term). OpenCV on the same
    # points with k1 only and no tangential terms lands on Tsai's values, not on Bouguet's:
    Ko, _, rms_o = _opencv(pts.views, pts.image_size, cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    assert abs(ours["fx"] - Ko[0, 0]) < 0.5 and abs(ours["fy"] - Ko[1, 1]) < 0.5
    assert abs(ours["cx"] - Ko[0, 2]) < 0.5 and abs(ours["cy"] - Ko[1, 2]) < 1.0
    assert abs(tsai.residuals.rms_px - rms_o) < 1e-3
    nl = calibrate_points("nonlinear", pts.views, pts.image_size)
    Kn = nl.cameras["cam0"].model.K()
    assert abs(Kn[0, 0] - ref["fx"]) < 3 * ref["sigma"]["fx"] and abs(Kn[1, 1] - ref["fy"]) < 3 * ref["sigma"]["fy"]
    assert nl.residuals.rms_px <= tsai.residuals.rms_px + 1e-9  # κ1..κ3 fit at least as well


def test_zhang_against_the_published_result(shared_data):
    pts = read_points(shared_data / "zhang_1998_msr")
    r = calibrate_views(pts.views, (640, 480))
    K = r.model.K()
    assert all(v.coplanar for v in r.per_view)
    # Zhang: alpha 832.5, beta 832.53, u0 303.959, v0 206.585, k1 -0.228601 (with k2 0.190353, skew 0.2045)
    assert abs(K[0, 0] - 832.5) / 832.5 < 2e-3 and abs(K[1, 1] - 832.53) / 832.53 < 2e-3
    assert abs(K[0, 2] - 303.959) < 0.5 and abs(K[1, 2] - 206.585) < 0.5
    # to first order Tsai's inverse term is OpenCV's k1 = −κ1 f² (f in pixels); Zhang's k2 = 0.19
    # takes the higher orders that Tsai's one term has to fold into κ1
    k1_equiv = -r.model.param("kappa1") * K[1, 1] ** 2
    assert abs(k1_equiv - -0.228601) < 0.06 * 0.228601
    # Tsai's single inverse term sits between OpenCV's k1-only and k1,k2 fits on the same points
    K1, _, _ = _opencv(pts.views, (640, 480), cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    K2, _, rms2 = _opencv(pts.views, (640, 480), cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
    assert K1[0, 0] < K[0, 0] < K2[0, 0]
    assert abs(r.rms_px - rms2) < 0.002
