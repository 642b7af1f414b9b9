"""``rigcal calibrate --method stereo`` on left/right folders and on a session, and
``--method handeye`` on a turntable session: the figures land in calibration.yaml."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.capture.session import PoseRecord, Session
from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.turntable import axis_angle_error_rad, axis_distance_m
from rigcal.drivers.sim.world import turntable_stereo_world
from rigcal.testing.verdicts import failed_labels

BOUGUET_BASELINE_M = 0.0998
#: the checks the seven-pose sweep below fails, as measured: the verdict of a small session
SMALL_SWEEP_FAILS = {"coverage[cam0]", "coverage[cam1]", "uncertainty[cam0]", "uncertainty[cam1]",
                     "rig_uncertainty[cam1]", "cross_validation"}


def run_json(capsys, *argv: str) -> tuple[int, dict]:
    status = main([*argv, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return status, json.loads(out[-1])


def test_stereo_method_on_left_right_folders(shared_data: Path, tmp_path, capsys):
    out = tmp_path / "stereo.yaml"
    status, s = run_json(capsys, "calibrate", str(shared_data / "opencv_stereo_chessboard_9x6"), "--left",
                         "left*.jpg", "--right", "right*.jpg", "--target", "chessboard:10x7:0.030", "--method",
                         "stereo", "--detector", "classic", "--outliers", "keep", "--out", str(out),
                         "--recording", str(tmp_path / "stereo.rrd"))
    # exit 1: the board never reaches the sample's bottom-left (uncertainty), left02 kept by
    # --outliers keep fails view_fit, and OpenCV's sample corners on the right fail fit
    assert status == 1 and s["method"] == "stereo" and s["ok"] is False
    assert failed_labels(s) == {"uncertainty[cam0]", "uncertainty[cam1]", "rig_uncertainty[cam1]",
                                "view_fit[cam0]", "view_fit[cam1]", "fit[cam1]"}
    assert abs(s["baseline_m"] / BOUGUET_BASELINE_M - 1) < 0.01
    cal = read_calibration(out)
    st = cal.extra["stereo"]
    q = st["quality"]
    assert q["rectified_row_mean_px"] <= 0.2 and q["epipolar_held_out"]
    assert q["sgbm_corner_valid_fraction"] > 0.8 and q["sgbm_corner_disparity_median_px"] < 0.5
    P1 = np.asarray(st["rectification"]["P1"])
    assert P1[0, 3] == pytest.approx(-P1[0, 0] * st["baseline_m"], rel=1e-6)
    assert set(st["approaches"]) == {"joint", "relative_known_distances", "relative_absolute_orientation", "exterior"}
    assert (tmp_path / "stereo.rrd").stat().st_size > 0


@pytest.fixture(scope="module")
def turntable_session(tmp_path_factory):
    """A small rendered turntable session (640x400, 7 poses) written through the session API."""
    world = turntable_stereo_world(image_size=(640, 400))
    root = tmp_path_factory.mktemp("tt") / "session"
    s = Session.create(root, meta={"target": world.target_spec, "cameras": ["cam0", "cam1"],
                                   "plan": {"stage": {"device": "sim:turntable",
                                                      "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}}}})
    for i, a in enumerate(np.linspace(-45.0, 45.0, 7)):
        frames = {c: s.write_frame(c, i, world.render(c, A_deg=float(a))) for c in world.cameras}
        s.append_record(PoseRecord(index=i, commanded={"A": float(a)}, reported={"A": float(a)}, frames=frames,
                                   skew_s=0.0, gates={}, time=0.0))
    return root, world


def test_handeye_method_finds_the_turntable_axis(turntable_session, capsys):
    root, world = turntable_session
    status, s = run_json(capsys, "calibrate", str(root), "--method", "handeye", "--out", str(root / "he.yaml"))
    # exit 1: seven poses of one ±45° sweep leave the image's outer regions without a corner
    # (uncertainty) and are fewer than the 8 views cross-validation needs
    assert status == 1 and s["method"] == "handeye" and s["ok"] is False
    assert failed_labels(s) == SMALL_SWEEP_FAILS
    stage = read_calibration(root / "he.yaml").extra["stage"]
    truth = world.truth_dict()["stage"]
    d = np.asarray(stage["direction_rig"])
    assert stage["kind"] == "rotary" and stage["poses"] == 7
    assert np.degrees(axis_angle_error_rad(d, np.asarray(truth["axis_rig"]))) < 0.3
    assert axis_distance_m(np.asarray(stage["point_rig_m"]), d, np.asarray(truth["point_on_axis_rig"])) < 0.003
    assert stage["sigma_direction_rad"] > 0 and stage["sigma_point_m"] > 0


@pytest.mark.slow
def test_stereo_method_on_a_session(turntable_session, capsys):
    root, world = turntable_session
    status, s = run_json(capsys, "calibrate", str(root), "--method", "stereo", "--out", str(root / "st.yaml"))
    assert status == 1 and s["ok"] is False and failed_labels(s) == SMALL_SWEEP_FAILS
    B_true = world.truth_dict()["rig"]["baseline_m"]
    assert abs(s["baseline_m"] / B_true - 1) < 0.005


def test_handeye_needs_a_session(shared_data: Path, tmp_path, capsys):
    status = main(["calibrate", str(shared_data / "opencv_stereo_chessboard_9x6"), "--left", "left0[1-3].jpg",
                   "--right", "right0[1-3].jpg", "--target", "chessboard:10x7:0.030", "--method", "handeye",
                   "--out", str(tmp_path / "x.yaml")])
    assert status == 2
    assert "needs a session folder" in capsys.readouterr().err
