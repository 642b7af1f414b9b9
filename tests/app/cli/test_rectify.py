"""``rigcal rectify SESSION`` through ``main`` on the shared simulated stereo session: rectified
pairs whose conjugate corners share a row (measured on the written images), disparity maps that
agree with the corners' own disparity, and a verdict that fails a pair whose calibration is off."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rigcal.app.capture.detections import run_detection
from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.app.services.calibrate import resolve_target
from rigcal.calib.geometry import make_T, rotation_from_rvec
from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration
from rigcal.testing.report_sessions import shared_session

POSES = (2, 4)


def run_json(capsys, *argv) -> tuple[int, dict]:
    status = main([*map(str, argv), "--json"])
    return status, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def session() -> dict:
    return shared_session(poses=8)


@pytest.fixture(scope="module")
def rectified(session, tmp_path_factory) -> tuple[Path, int, dict]:
    out = tmp_path_factory.mktemp("rectified")
    status = main(["rectify", str(session["session"]), "--out", str(out), "--pose", "2", "--pose", "4", "--json"])
    return out, status, session


def _corners(path: Path, target) -> tuple[np.ndarray, np.ndarray]:
    det = run_detection(target, cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))
    return np.asarray(det.ids), np.asarray(det.q, dtype=float)


def test_rectified_pairs_put_conjugate_corners_on_one_row(rectified):
    out, status, session = rectified
    assert status == 0
    cal = read_calibration(session["calibration"])
    target = resolve_target(Session.open(session["session"]).target_spec)
    rows = []
    for p in POSES:
        ids0, q0 = _corners(out / "cam0" / f"{p:06d}.png", target)
        ids1, q1 = _corners(out / "cam1" / f"{p:06d}.png", target)
        _, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
        assert i0.size > 40
        rows.append(q0[i0, 1] - q1[i1, 1])
    rows = np.concatenate(rows)
    # the calibration's residual RMS per camera is the corners' noise, rms/√2 per coordinate; a row
    # difference carries the noise of two corners: √((rms0² + rms1²) / 2) = 0.082 px. Twice that
    # leaves room for the calibration's own error (0.112 px seen); a pair off by 1 mrad is 0.87 px off
    expected = np.sqrt((cal.cameras["cam0"].rms_px ** 2 + cal.cameras["cam1"].rms_px ** 2) / 2)
    assert np.sqrt(np.mean(rows**2)) < 2.0 * expected
    assert abs(rows.mean()) < 3.0 * 2.0 * expected / np.sqrt(rows.size)  # no common offset beyond that


def test_disparity_maps_match_the_corners_own_disparity(rectified):
    out, _, session = rectified
    target = resolve_target(Session.open(session["session"]).target_spec)
    for p in POSES:
        disp = np.load(out / "disparity" / f"{p:06d}.npy")
        assert disp.dtype == np.float32 and disp.shape == (400, 640)
        assert cv2.imread(str(out / "disparity" / f"{p:06d}.png"), cv2.IMREAD_UNCHANGED).shape == (400, 640)
        ids0, q0 = _corners(out / "cam0" / f"{p:06d}.png", target)
        ids1, q1 = _corners(out / "cam1" / f"{p:06d}.png", target)
        _, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
        u = np.round(q0[i0]).astype(int)
        diff = disp[u[:, 1], u[:, 0]] - (q0[i0, 0] - q1[i1, 0])
        # SGBM's 1/16 px disparity at the nearest pixel of a corner: within half a pixel (0.17 px seen)
        assert np.isfinite(diff).mean() > 0.8 and np.nanmedian(np.abs(diff)) < 0.5


def test_the_summary_and_rectification_file(rectified, capsys):
    import yaml

    out, _, session = rectified
    doc = yaml.safe_load((out / "rectification.yaml").read_text())
    assert doc["cameras"] == ["cam0", "cam1"] and doc["poses"] == list(POSES)
    P1 = np.array(doc["P1"])
    baseline = np.linalg.norm(read_calibration(session["calibration"]).cameras["cam1"].T_rig_cam[:3, 3])
    assert abs(-P1[0, 3] / P1[0, 0] - baseline) < 1e-9  # eq. (S2): P1[0, 3] = −fx' B
    check = doc["verdict"]["checks"][0]
    assert check["name"] == "epipolar_rows" and check["pass"] and check["value"] < check["limit"]


def test_a_pair_whose_calibration_is_off_fails_the_row_check(session, capsys, tmp_path):
    cal = read_calibration(session["calibration"])
    # camera 1 turned by 1 mrad about its x axis: every row moves by fy' · 1e-3, fy' the rectified
    # cameras' focal length (larger than the lens' 524 px: the rectified image keeps only valid pixels)
    cal.cameras["cam1"].T_rig_cam = cal.cameras["cam1"].T_rig_cam @ make_T(rotation_from_rvec([1e-3, 0, 0]),
                                                                            np.zeros(3))
    write_calibration(cal, tmp_path / "off.yaml")
    status, s = run_json(capsys, "rectify", session["session"], "--calibration", tmp_path / "off.yaml",
                         "--out", tmp_path / "r", "--pose", "4")
    check = s["verdict"]["checks"][0]
    assert status == 1 and s["ok"] is False and not check["pass"]
    import yaml

    fy = np.array(yaml.safe_load((tmp_path / "r" / "rectification.yaml").read_text())["P0"])[1, 1]
    # the corners' own noise adds in quadrature (0.13 px: 0.01 px more on 0.87 px)
    assert abs(check["value"] - fy * 1e-3) < 0.05 and (tmp_path / "r" / "cam1" / "000004.png").is_file()


def test_a_single_camera_calibration_is_refused(session, capsys, tmp_path):
    cal = read_calibration(session["calibration"])
    del cal.cameras["cam1"]
    cal.views, cal.outliers = [], []
    write_calibration(cal, tmp_path / "mono.yaml")
    status, s = run_json(capsys, "rectify", session["session"], "--calibration", tmp_path / "mono.yaml",
                         "--out", tmp_path / "r")
    assert status == 2 and "needs a stereo calibration" in s["error"] and not (tmp_path / "r").exists()
