"""Stereo calibration on published data: OpenCV's stereo sample against cv2.stereoCalibrate and
Bouguet, OpenCV's fisheye stereo test set, NiftyCal's laparoscope; rectified rows and SGBM."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.geometry import rotation_angle, rvec_from_rotation
from rigcal.calib.io.stereo_points import read_niftycal_points, read_opencv_fisheye_stereo
from rigcal.calib.rectify import rectification_maps, rectify_image, rectify_points
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.stereo import (
    calibrate_stereo,
    conjugate_pairs,
    corner_disparity_check,
    disparity,
    opencv_stereo,
)

BOUGUET_BASELINE_M = 0.0998  # 14 pairs, README of opencv_stereo_chessboard_9x6
# OpenCV test_fisheye.cpp stereoCalibrate (README of opencv_fisheye_stereo_points_calib3_JY)
FISHEYE_R = np.array([[0.9975587205950972, 0.06953016383322372, 0.006492709911733523],
                      [-0.06956823121068059, 0.9975601387249519, 0.005833595226966235],
                      [-0.006071257768382089, -0.006271040135405457, 0.9999619062167968]])
FISHEYE_T = np.array([-0.099402724724121, 0.00270812139265413, 0.00129330292472699])
FISHEYE_K1 = (561.195925927249, 562.849402029712, 621.282400272412, 380.555455380889)
FISHEYE_K2 = (560.395452535348, 561.90171021422, 678.971652040359, 380.401340535339)
# NiftyCal regression tests (README of niftycal_laparoscope_stereo_points), tolerance 0.01
NIFTY_RVEC = np.array([-0.0198931, 0.0402461, 0.000409826])
NIFTY_TVEC_MM = np.array([-4.64005, 0.26403, 0.297868])
NIFTY_LEFT = {"fx": 2007.33, "fy": 2013.72, "cx": 945.486, "cy": 619.07,
              "k1": -0.237351, "k2": -0.244029, "p1": 0.00299158, "p2": -0.00141141}
NIFTY_LEFT_RMS = 0.577703
PINHOLE5 = {"distortion": ["k1", "k2", "p1", "p2", "k3"]}


@pytest.fixture(scope="module")
def chess_stereo(chessboard):
    dets, sizes, _ = chessboard
    return calibrate_stereo(dets, sizes, CalibrationOptions(model_options=PINHOLE5, outliers="keep"))


def test_chessboard_side_by_side_with_opencv_and_bouguet(chessboard, chess_stereo):
    dets, sizes, _ = chessboard
    pairs = conjugate_pairs(dets["cam0"], dets["cam1"])
    assert len(pairs) == 13 and all(len(p.ids) == 54 for p in pairs)  # identical detections for both
    cv = opencv_stereo(pairs, sizes["cam0"])
    r = chess_stereo
    assert r.calibration.residuals.rms_px <= cv["rms"] + 0.01
    B_cv = float(np.linalg.norm(cv["T"]))
    assert abs(r.baseline_m / B_cv - 1) < 0.005
    assert abs(r.baseline_m / BOUGUET_BASELINE_M - 1) < 0.01
    assert np.degrees(rotation_angle(r.T_c1_c0[:3, :3] @ cv["R"].T)) < 0.01
    # the rectified corners of every pair lie on one row
    q = r.quality
    assert q.row_mean_px <= 0.2 and q.row_p95_px < 0.5
    # epipolar distances on the views held back from the fit
    assert q.held_out and len(q.epipolar_views) == 3
    assert q.epipolar_mean_px < 0.3 and q.epipolar_p95_px < 1.0
    # triangulated corner distances against the 30 mm board
    assert q.length.rel_rms < 0.01 and q.length.pairs == 13 * 54 * 53 // 2
    assert r.sigma_baseline_m < 0.0005
    assert r.calibration.extra["stereo"]["baseline_m"] == r.baseline_m


def test_the_three_approaches_agree_with_the_joint_refinement(chess_stereo):
    a = chess_stereo.approaches
    assert set(a) == {"joint", "relative_known_distances", "relative_absolute_orientation", "exterior"}
    for name in ("relative_known_distances", "relative_absolute_orientation", "exterior"):
        assert abs(a[name].baseline_m / BOUGUET_BASELINE_M - 1) < 0.01, name
        assert np.degrees(a[name].rotation_diff_rad) < 0.3, name
    # approach 1 fits only conjugate pairs: its epipolar residual is at the corner noise
    assert a["relative_known_distances"].info["sampson_rms_px"] < 0.3
    # approaches 1 and 2 share the relative orientation; they differ only in how they scale it
    assert a["relative_known_distances"].baseline_m == pytest.approx(a["relative_absolute_orientation"].baseline_m,
                                                                       rel=2e-3)


def test_rectified_images_match_along_rows(chessboard, chess_stereo):
    """Task 4 checks task 3: SGBM on the rectified real pair finds the corners' disparity."""
    import cv2

    dets, _, folder = chessboard
    r, cal = chess_stereo.rectification, chess_stereo.calibration
    m0, m1 = cal.cameras["cam0"].model, cal.cameras["cam1"].model
    left = cv2.imread(str(folder / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / "right01.jpg"), cv2.IMREAD_GRAYSCALE)
    L = rectify_image(left, rectification_maps(m0, r.R0, r.P0))
    R = rectify_image(right, rectification_maps(m1, r.R1, r.P1))
    pair = next(p for p in conjugate_pairs(dets["cam0"], dets["cam1"]) if p.view == "1")
    u0 = rectify_points(m0, r.R0, r.P0, pair.q0)
    u1 = rectify_points(m1, r.R1, r.P1, pair.q1)
    d = disparity(L, R, max_disparity=128)
    med, valid = corner_disparity_check(d, u0, u1)
    assert valid > 0.8 and med < 0.5


def test_fisheye_stereo_equals_opencvs_published_values(shared_data: Path):
    sp = read_opencv_fisheye_stereo(shared_data / "opencv_fisheye_stereo_points_calib3_JY")
    sizes = {"cam0": (1280, 800), "cam1": (1280, 800)}
    r = calibrate_stereo(sp.detections, sizes, CalibrationOptions(model="kannala-brandt", outliers="keep"),
                         approaches=False)
    assert np.max(np.abs(r.T_c1_c0[:3, :3] - FISHEYE_R)) < 1e-6
    assert np.max(np.abs(r.T_c1_c0[:3, 3] - FISHEYE_T)) < 1e-7
    for cam, ref in (("cam0", FISHEYE_K1), ("cam1", FISHEYE_K2)):
        m = r.calibration.cameras[cam].model
        assert np.allclose([m.param(n) for n in ("fx", "fy", "cx", "cy")], ref, atol=1e-4), cam
    assert r.quality.row_mean_px < 0.3  # fisheye rectification (OpenCV's, eq. S2)


def test_laparoscope_against_niftycal(shared_data: Path):
    sp = read_niftycal_points(shared_data / "niftycal_laparoscope_stereo_points")
    sizes = {"cam0": (1920, 1080), "cam1": (1920, 1080)}
    opts = CalibrationOptions(model_options=PINHOLE5, outliers="keep")
    left = calibrate_rig({"cam0": sp.detections["cam0"]}, {"cam0": sizes["cam0"]}, opts)
    m = left.cameras["cam0"].model
    assert left.residuals.rms_px == pytest.approx(NIFTY_LEFT_RMS, abs=0.005)
    for name in ("fx", "fy", "cx", "cy"):
        assert m.param(name) == pytest.approx(NIFTY_LEFT[name], abs=0.05), name
    for name in ("k1", "k2", "p1", "p2"):
        assert m.param(name) == pytest.approx(NIFTY_LEFT[name], abs=0.01), name
    r = calibrate_stereo(sp.detections, sizes, opts, holdout_every=3, approaches=False)
    T = r.T_c1_c0
    assert np.max(np.abs(rvec_from_rotation(T[:3, :3]) - NIFTY_RVEC)) < 0.01 * 0.1  # 10x tighter than NiftyCal's
    assert np.max(np.abs(T[:3, 3] * 1e3 - NIFTY_TVEC_MM)) < 0.01
    assert r.quality.held_out and r.quality.epipolar_mean_px < 0.5
