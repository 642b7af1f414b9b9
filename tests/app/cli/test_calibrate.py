"""``rigcal calibrate`` on the real OpenCV stereo sample, and its answers to bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.testing.verdicts import failed_checks

BOUGUET_BASELINE_M = 0.0998  # Bouguet's 14-pair stereo result (README of the data folder)

# The sample's board never reaches the bottom-left of the left image (nor the top corners of the
# right one): the projection σ there is 2-6 px, above the verdict's 0.5 px, so every calibration
# of this set is NOT TRUSTWORTHY (exit 1), whatever else it gets right.


def run_json(capsys, *argv: str) -> tuple[int, dict]:
    status = main([*argv, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return status, json.loads(out[-1])


@pytest.fixture(scope="module")
def stereo_dir(shared_data: Path) -> Path:
    return shared_data / "opencv_stereo_chessboard_9x6"


def test_left_camera_plain_least_squares(stereo_dir, tmp_path, capsys):
    """13 views, fixed aspect, 5 coefficients, every corner kept (plain least squares)."""
    out = tmp_path / "left.yaml"
    status, s = run_json(capsys, "calibrate", str(stereo_dir / "left*.jpg"), "--target", "chessboard:10x7:0.030",
                         "--fix-aspect-ratio", "--outliers", "keep", "--out", str(out))
    # uncertainty 3.4 px; left02 (0.47 px) stays in and fails view_fit (3 x the noise's 0.13 px)
    assert status == 1 and failed_checks(out) == failed_checks(s) == {"uncertainty", "view_fit"}
    cam = s["cameras"]["cam0"]
    assert s["views"] == 13 and s["points"] >= 13 * 54 - 3 and s["outliers"] == 0
    assert cam["rms_px"] <= 0.40
    # the sub-pixel corners are better than OpenCV's sample (0.39 px there), which moves fx
    # towards Bouguet's 14-pair result (fc 533.5); cx, cy stay within 1 px of OpenCV's file
    assert abs(cam["params"]["cx"] - 342.283) <= 1.0
    assert abs(cam["params"]["cy"] - 235.571) <= 1.5
    assert 532.0 <= cam["params"]["fx"] <= 536.0
    cal = read_calibration(out)
    assert cal.cameras["cam0"].model.param("fx") == pytest.approx(cam["params"]["fx"], rel=1e-12)


def test_left_camera_reproduces_opencvs_published_calibration(stereo_dir, tmp_path, capsys):
    """With OpenCV's own corner detection (calibration.cpp: 11x11 cornerSubPix window), fx, cx, cy
    land within 1 px of OpenCV's shipped left_intrinsics.yml. Its RMS, 0.3926 px, came from an
    older OpenCV's corners; OpenCV 5.1's give 0.409 px through our solver and through
    cv2.calibrateCamera alike (tests/calib/test_bundle.py shows the two reach the same optimum)."""
    status, s = run_json(capsys, "calibrate", str(stereo_dir / "left*.jpg"), "--target", "chessboard:10x7:0.030",
                         "--fix-aspect-ratio", "--outliers", "keep", "--detector", "opencv-sample",
                         "--out", str(tmp_path / "left.yaml"))
    # OpenCV's sample corners fit 3.1 x worse than the detector's noise allows (rms 0.41 px against
    # a 0.26 px limit), left02 at 1.2 px, and the uncertainty reaches 6.3 px
    assert status == 1 and failed_checks(s) == {"fit", "view_fit", "uncertainty"}
    p = s["cameras"]["cam0"]["params"]
    assert abs(p["fx"] - 535.916) <= 1.0 and abs(p["cx"] - 342.283) <= 1.0 and abs(p["cy"] - 235.571) <= 1.0
    assert s["points"] == 13 * 54
    assert s["rms_px"] <= 0.41


def test_left_camera_with_outlier_rejection_names_left02(stereo_dir, tmp_path, capsys):
    status, s = run_json(capsys, "calibrate", str(stereo_dir / "left*.jpg"), "--target", "chessboard:10x7:0.030",
                         "--fix-aspect-ratio", "--out", str(tmp_path / "left.yaml"))
    assert status == 1 and failed_checks(tmp_path / "left.yaml") == {"uncertainty"}  # the fit passes: 2.2 px
    assert s["rms_px"] <= 0.20
    cal = read_calibration(tmp_path / "left.yaml")
    assert "2" in {o.view for o in cal.outliers}  # left02.jpg, OpenCV's worst view (1.2 px)
    assert 0 < len(cal.outliers) < 30


def test_stereo_rig_baseline_matches_bouguet(stereo_dir, tmp_path, capsys):
    status, s = run_json(capsys, "calibrate", str(stereo_dir), "--left", "left*.jpg", "--right", "right*.jpg",
                         "--target", "chessboard:10x7:0.030", "--out", str(tmp_path / "rig.yaml"))
    # cam0 2.4 px, cam1 0.62 px, cam1's rig points 0.79 px; both halves agree (cross_validation passes)
    assert status == 1 and failed_checks(tmp_path / "rig.yaml") == {"uncertainty", "rig_uncertainty"}
    assert s["method"] == "stereo"
    assert abs(s["baseline_m"] - BOUGUET_BASELINE_M) / BOUGUET_BASELINE_M < 0.01
    cal = read_calibration(tmp_path / "rig.yaml")
    # the right camera sits at -x of the left one: T_rig_cam1 translation along +x
    assert cal.cameras["cam1"].T_rig_cam[0, 3] > 0.09
    assert np.allclose(cal.cameras["cam0"].T_rig_cam, np.eye(4))


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_missing_image_folder(tmp_path, capsys):
    out = tmp_path / "c.yaml"
    status = main(["calibrate", str(tmp_path / "nowhere"), "--target", "chessboard:10x7:0.030", "--out", str(out)])
    assert status == 2
    assert "nowhere" in _one_line_error(capsys)
    assert not out.exists()


def test_images_without_the_board(tmp_path, capsys):
    import cv2

    for i in range(4):
        cv2.imwrite(str(tmp_path / f"img{i}.png"), np.full((120, 160), 128, np.uint8))
    out = tmp_path / "c.yaml"
    status = main(["calibrate", str(tmp_path), "--target", "chessboard:10x7:0.030", "--out", str(out), "--no-progress"])
    assert status == 2
    msg = _one_line_error(capsys)
    assert "found in none" in msg and "squares are counted" in msg
    assert not out.exists()


def test_target_file_with_wrong_types(tmp_path, capsys, stereo_dir):
    t = tmp_path / "target.yaml"
    t.write_text("type: chessboard\nsquares: [ten, 7]\nsquare: 0.03\n")
    status = main(["calibrate", str(stereo_dir / "left*.jpg"), "--target", str(t), "--out", str(tmp_path / "c.yaml")])
    assert status == 2
    assert "squares" in _one_line_error(capsys)


def test_fewer_than_three_usable_views(tmp_path, capsys, stereo_dir):
    import shutil

    for name in ("left01.jpg", "left03.jpg"):
        shutil.copy(stereo_dir / name, tmp_path / name)
    out = tmp_path / "c.yaml"
    status = main(["calibrate", str(tmp_path), "--target", "chessboard:10x7:0.030", "--out", str(out), "--no-progress"])
    assert status == 2
    assert "at least 3" in _one_line_error(capsys)
    assert not out.exists()
