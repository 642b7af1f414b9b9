"""Corners the detector's grid check drops are counted and named (camera, view, ids) in the
calibration's summary, its file and the stored detections."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from rigcal.app.capture import detections as store
from rigcal.app.cli import main
from rigcal.calib import detect as detect_module
from rigcal.calib.detect import Detection
from rigcal.calib.io.calibration_yaml import read_calibration

#: the grid position (row-major, as the finder reports it) that the test's grid check drops
DROPPED = 20


def test_the_grid_checks_rejections_are_named_in_the_summary_and_the_file(shared_data, tmp_path, capsys,
                                                                           monkeypatch):
    real = detect_module._grid_outliers

    def dropping_one(q, pattern):
        out = real(q, pattern)
        out[DROPPED] = True
        return out

    monkeypatch.setattr(detect_module, "_grid_outliers", dropping_one)
    monkeypatch.setattr(store, "POOL_MIN_SERIAL_S", 1e9)  # detect here, where the check is replaced
    images = shared_data / "opencv_stereo_chessboard_9x6"
    out = tmp_path / "left.yaml"
    status = main(["calibrate", str(images / "left0[1-5].jpg"), "--target", "chessboard:10x7:0.030",
                   "--outliers", "keep", "--out", str(out), "--json"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert status in (0, 1)
    named = summary["rejected_corners"]["cameras"]["cam0"]
    # left01..left05: 5 views, one corner dropped in each, named by its board id
    assert len(named) == 5 and all(len(ids) == 1 for ids in named.values())
    assert summary["rejected_corners"]["count"] == 5 and summary["points"] == 5 * 53
    assert read_calibration(out).extra["rejected_corners"]["cam0"] == named


def test_stored_detections_keep_the_rejected_ids(tmp_path):
    det = Detection(np.array([0, 1, 3]), np.zeros((3, 2)), np.zeros((3, 3)), np.array([2, 7]))
    session = SimpleNamespace(path=Path(tmp_path))
    info = store.DetectorInfo(target={"type": "chessboard", "squares": [10, 7], "square": 0.03})
    store.store_detections(session, 3, {"cam0": det}, info)
    back = store.load_detections(session, 3)["cam0"]
    assert back.rejected.tolist() == [2, 7] and back.ids.tolist() == [0, 1, 3]


def test_a_200_degree_session_keeps_every_corner(tmp_path, capsys):
    """Six frames rendered through a 200° Kannala–Brandt lens, boards lining the image circle: all
    324 corners reach the calibration (the homography-only grid check dropped 6 of them), their RMS
    is the renderer's noise (measured 0.034 px), and the verdict fails only because six views are
    too few to cross-validate."""
    from rigcal.testing.wide_sessions import WIDE_TARGET, write_wide_images

    write_wide_images(tmp_path / "frames", "kannala-brandt", 6, rim="circle", shape={"k4": 0.0}, seed=4)
    status = main(["calibrate", str(tmp_path / "frames"), "--target", WIDE_TARGET, "--model", "fisheye",
                   "--fix", "k4", "--outliers", "keep", "--out", str(tmp_path / "cal.yaml"), "--json"])
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["views"] == 6 and s["points"] == 6 * 54 and "rejected_corners" not in s
    assert s["rms_px"] <= 0.05
    failed = {c["name"] for c in s["verdict"]["checks"] if not c["pass"]}
    assert status == 1 and "cross_validation" in failed and "rms" not in failed
