"""Tsai's own check ``tsai_single_view`` (seed 000 §10.2, after eq. 10.34: one plane calibrates
neither τ_x nor the image centre): one coplanar view fails it naming the centre, unless the centre
is held on purpose; non-coplanar points (Willson's data) and several views calibrate the centre."""

from __future__ import annotations

import json

from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.points import read_points
from rigcal.calib.point_methods import calibrate_points
from rigcal.calib.tsai import Sensor
from rigcal.testing.report_sessions import shared_session

#: the truth's centre is (331, 229) px, 9 and 7 px from the sensor's nominal (322, 236)
POSES = [([0.5, -0.3, 0.1], (0.0, 0.0)), ([-0.45, 0.35, 2.5], (0.02, -0.01)), ([0.3, 0.5, -1.2], (-0.03, 0.02))]


def _views(synth, n: int):
    m = synth.truth_model(cx=331.0, cy=229.0)
    p = synth.board()
    return [(p, synth.observe(m, synth.pose_looking_at(p, rvec, 0.55, off), p)) for rvec, off in POSES[:n]]


def _check(cal):
    (c,) = [c for c in cal.checks if c.name == "tsai_single_view"]
    return c


def test_one_coplanar_view_names_the_centre_as_not_calibrated(synth):
    cal = calibrate_points("tsai", _views(synth, 1), synth.IMAGE, synth.SENSOR)
    c = _check(cal)
    assert not c.passed and not c.advisory and c.value == 2 and c.limit == 0
    assert c.detail.startswith("image centre (cx, cy) not calibrated: one coplanar view")
    assert "(322.0, 236.0) px" in c.detail and "sx at 1" in c.detail
    assert "non-coplanar target or several views" in c.action and "--fix-center" in c.action
    # what the held centre costs on noise-free data: f 0.24 % off the truth's 8 mm, RMS 0.147 px
    assert abs(cal.cameras["cam0"].model.param("f") / 8.0 - 1) > 1e-3 and cal.residuals.rms_px > 0.1


def test_a_centre_held_on_purpose_passes_saying_so(synth):
    c = _check(calibrate_points("tsai", _views(synth, 1), synth.IMAGE, synth.SENSOR, fix_center=True))
    assert c.passed and c.value == 0 and "held at the sensor's centre (322.0, 236.0) px" in c.detail
    assert "--fix-center" in c.detail and c.action == ""


def test_several_coplanar_views_calibrate_the_centre(synth):
    cal = calibrate_points("tsai", _views(synth, 3), synth.IMAGE, synth.SENSOR)
    c = _check(cal)
    m = cal.cameras["cam0"].model
    assert c.passed and "several views" in c.detail
    assert abs(m.param("cx") - 331.0) < 1e-6 and abs(m.param("cy") - 229.0) < 1e-6  # noise-free: exact


def test_willsons_non_coplanar_view_calibrates_the_centre(shared_data):
    pts = read_points(shared_data / "tsai_willson_noncoplanar_synthetic" / "ncc_data.txt", "willson", unit="mm")
    sensor = Sensor(dx=0.023, dy=0.023, ncx=576, nfx=576, cx=258.0, cy=204.0)
    cal = calibrate_points("tsai", pts.views[:1], (576, 384), sensor)
    c = _check(cal)
    cam = cal.cameras["cam0"]
    assert c.passed and "non-coplanar points" in c.detail
    # the generator's centre (262, 212), 4 and 8 px from the nominal one, within 3σ of the fit
    assert abs(cam.model.param("cx") - 262.0) < 3 * cam.sigma["cx"]
    assert abs(cam.model.param("cy") - 212.0) < 3 * cam.sigma["cy"]


def test_tsai_on_one_frame_of_a_session_fails_its_verdict(capsys, tmp_path):
    root = shared_session(0.0)["session"]
    out = tmp_path / "t.yaml"
    status = main(["calibrate", str(root / "frames" / "cam0" / "000003.png"), "--method", "tsai", "--target",
                   str(Session.open(root).target_spec), "--out", str(out), "--recording", str(tmp_path / "t.rrd"),
                   "--json"])
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert status == 1 and s["ok"] is False
    checks = {c.name: c for c in read_calibration(out).verdict.checks}
    c = checks["tsai_single_view"]
    assert not c.passed and c.detail.startswith("image centre (cx, cy) not calibrated: one coplanar view")
