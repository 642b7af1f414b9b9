"""Every ``rigcal calibrate --method`` through ``main([...])``, the user's path, on sessions the
simulator wrote: a captured turntable sweep (8 poses, 640x400, corners stored at capture) and the
session ``rigcal demo --scenario selfcal-general`` writes. Both are made once per module."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.capture.detections import DETECTION_COUNTER, detections_path, load_detections
from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.app.methods.registry import METHODS
from rigcal.app.output.recording import recorded_entities
from rigcal.calib.io.calibration_yaml import read_calibration, solve_record
from rigcal.testing.report_sessions import shared_session
from rigcal.testing.verdicts import failed_checks

POSES = 8
#: what the verdict finds on the captured sweep: one turn of the stage leaves the image's outer
#: regions without a corner, so the projection σ there exceeds 0.5 px (every method that has a
#: covariance says so); none of these calibrations is TRUSTWORTHY and each exits 1
UNCOVERED = {"coverage", "uncertainty", "rig_uncertainty"}
#: selfcal matches the images itself: no board corners to measure the detector's noise by (fit)
#: and no covariance (uncertainty, identifiability), so its verdict cannot vouch for it
SELFCAL_FAILS = {"fit", "coverage", "uncertainty", "identifiability"}


#: what the verdict of each single-camera point method fails on the sweep (see its test)
POINT_METHOD_FAILS = {"tsai": {"fit", "view_fit", "coverage", "uncertainty"},
                      "nonlinear": {"fit", "view_fit", "coverage", "uncertainty", "identifiability"}}


def run_json(capsys, *argv: str) -> tuple[int, dict]:
    status = main([*argv, "--json"])
    lines = capsys.readouterr().out.strip().splitlines()
    return status, json.loads(lines[-1])


@pytest.fixture(scope="module")
def captured(tmp_path_factory) -> tuple[Path, dict]:
    """A copy of the shared captured session (the tests write their results into it) and its truth."""
    shared = shared_session(poses=POSES)
    root = tmp_path_factory.mktemp("captured") / "session"
    shutil.copytree(shared["session"], root)
    return root, shared["world"].truth_dict()


@pytest.fixture(scope="module")
def selfcal_session(tmp_path_factory) -> Path:
    """The session ``rigcal demo --scenario selfcal-general`` writes (3 positions, 640x480). The demo
    exits 1: its ok needs the calibration's verdict, which selfcal never earns (SELFCAL_FAILS); the
    session and its calibration are written all the same."""
    out = tmp_path_factory.mktemp("selfcal") / "s"
    assert main(["demo", "--scenario", "selfcal-general", "--out", str(out), "--poses", "4", "--no-progress",
                 "--json"]) == 1
    assert (out / "session.yaml").is_file() and (out / "poses.jsonl").is_file()
    assert failed_checks(out / "results" / "calibration.yaml") == SELFCAL_FAILS
    return out


def _fx_error(cal, truth, cam="cam0", name="fx") -> float:
    return abs(cal.cameras[cam].model.param(name) - truth["cameras"][cam]["intrinsics"]["fx"]) / \
        truth["cameras"][cam]["intrinsics"]["fx"]


def test_every_method_has_a_test_here():
    tested = {"bundle", "stereo", "handeye", "tsai", "affine", "nonlinear", "selfcal", "generic-central",
              "generic-noncentral", "generic-auto"}
    assert set(METHODS) == tested


def test_calibrating_a_captured_session_detects_nothing_again(captured, capsys, tmp_path):
    root, truth = captured
    DETECTION_COUNTER.reset()
    status, s = run_json(capsys, "calibrate", str(root), "--out", str(tmp_path / "c.yaml"), "--recording",
                         str(tmp_path / "c.rrd"))
    assert DETECTION_COUNTER.count == 0  # all 16 frames' corners came from detections/
    assert status == 1 and failed_checks(tmp_path / "c.yaml") == UNCOVERED, s["verdict"]["line"]
    assert s["views"] == POSES and s["rms_px"] < 0.15
    cal = read_calibration(tmp_path / "c.yaml")
    assert _fx_error(cal, truth) < 0.002
    record = solve_record(cal)
    assert record.method == "bundle" and record.input == str(root)
    assert record.views == tuple(str(i) for i in range(POSES))
    assert record.detector["method"] == "auto" and record.target == cal.solve["target"]
    assert record.options == {"model": "auto", "distortion": None, "fix": [], "fix_aspect_ratio": False,
                              "outliers": "reject"}
    # what --model auto (the default) chose on the sweep: the pinhole with k1 alone
    assert cal.solve["model"] == "pinhole-opencv" and cal.solve["model_options"] == {"distortion": ["k1"]}
    assert cal.cameras["cam0"].model.param_names == ("fx", "fy", "cx", "cy", "k1")


def test_only_the_poses_without_stored_corners_are_detected(captured, capsys, tmp_path):
    root, _ = captured
    session = tmp_path / "s"
    shutil.copytree(root, session)
    s = Session.open(session)
    detections_path(s, 2).unlink()
    detections_path(s, 5).write_bytes(b"not an npz")  # damaged: detected again, not trusted
    DETECTION_COUNTER.reset()
    status, out = run_json(capsys, "calibrate", str(session), "--recording", str(tmp_path / "c.rrd"))
    assert DETECTION_COUNTER.count == 4  # 2 poses x 2 cameras
    assert status == 1 and failed_checks(out) == UNCOVERED, out["verdict"]["line"]
    assert out["views"] == POSES
    assert set(load_detections(s, 2)) == {"cam0", "cam1"} and len(load_detections(s, 5)["cam1"]) > 20
    DETECTION_COUNTER.reset()
    assert main(["calibrate", str(session), "--recording", str(tmp_path / "c.rrd")]) == 1
    assert DETECTION_COUNTER.count == 0  # stored the first time round
    assert failed_checks(session / "results" / "calibration.yaml") == UNCOVERED
    capsys.readouterr()


@pytest.mark.parametrize("method", ["tsai", "nonlinear"])
def test_point_methods_on_the_first_camera(captured, capsys, tmp_path, method):
    root, truth = captured
    status, s = run_json(capsys, "calibrate", str(root), "--method", method, "--out", str(tmp_path / "c.yaml"),
                         "--recording", str(tmp_path / "c.rrd"))
    assert s["method"] == method and s["views"] == POSES
    # one camera model for a lens with k1 k2 p1 p2: rms 0.199 px, 2.2 x the detector's noise (limit
    # 2 x); the worst view 0.32 px. Tsai's covariance (found though its views are named 000…007, the
    # session's 0…7) supports its 5 parameters but gives 1.38 px at the bottom-left corner; the
    # nonlinear method's own covariance gives 3654 px and yp, kappa3 unsupported
    assert status == 1, s["verdict"]["line"]
    assert failed_checks(tmp_path / "c.yaml") == POINT_METHOD_FAILS[method]
    assert s["rms_px"] < 0.3  # 0.20 px seen
    cal = read_calibration(tmp_path / "c.yaml")
    assert _fx_error(cal, truth, name="f") < 0.003  # 0.12 % seen


def test_affine_method_on_a_board_is_refused_in_one_line(captured, capsys, tmp_path):
    """The affine method needs world points off one plane in one view (it runs on point files,
    tests/calib/tsai); on a board session it says what to do instead, with exit status 2."""
    root, _ = captured
    status, s = run_json(capsys, "calibrate", str(root / "frames" / "cam0" / "000003.png"), "--method", "affine",
                         "--target", str(Session.open(root).target_spec), "--out", str(tmp_path / "a.yaml"))
    assert status == 2 and "not all in one plane" in s["error"] and "--method tsai" in s["error"]
    status, s = run_json(capsys, "calibrate", str(root), "--method", "affine", "--out", str(tmp_path / "b.yaml"))
    assert status == 2 and "got 8 views" in s["error"] and "--method tsai or nonlinear" in s["error"]
    assert not (tmp_path / "a.yaml").exists() and not (tmp_path / "b.yaml").exists()


def test_stereo_method_on_the_captured_session(captured, capsys, tmp_path):
    root, truth = captured
    status, s = run_json(capsys, "calibrate", str(root), "--method", "stereo", "--model", "pinhole4",
                         "--out", str(tmp_path / "st.yaml"), "--recording", str(tmp_path / "st.rrd"))
    assert status == 1 and s["method"] == "stereo"
    # k1 k2 p1 p2 on one sweep: k2 is not supported in either camera (projection σ up to 3.3 and 11 px)
    assert failed_checks(tmp_path / "st.yaml") == UNCOVERED | {"identifiability"}, s["verdict"]["line"]
    assert abs(s["baseline_m"] / truth["rig"]["baseline_m"] - 1) < 0.005
    q = read_calibration(tmp_path / "st.yaml").extra["stereo"]["quality"]
    assert q["sgbm_view"] == "0" and q["sgbm_corner_valid_fraction"] > 0.5


def test_handeye_on_the_captured_session_reads_the_axis_in_si(captured, capsys, tmp_path):
    root, truth = captured
    status, s = run_json(capsys, "calibrate", str(root), "--method", "handeye", "--out", str(tmp_path / "he.yaml"),
                         "--recording", str(tmp_path / "he.rrd"))
    assert status == 1 and s["method"] == "handeye"
    assert failed_checks(tmp_path / "he.yaml") == UNCOVERED, s["verdict"]["line"]
    stage = read_calibration(tmp_path / "he.yaml").extra["stage"]
    d = np.asarray(stage["direction_rig"])
    true_d = np.asarray(truth["stage"]["axis_rig"])
    assert stage["kind"] == "rotary" and stage["poses"] == POSES
    assert np.degrees(np.arccos(min(1.0, abs(float(d @ true_d))))) < 0.3


@pytest.mark.parametrize("method, chosen", [("generic-central", "generic-central"),
                                            ("generic-auto", "generic-noncentral")])
def test_generic_methods_on_the_captured_session(captured, capsys, tmp_path, method, chosen):
    root, _ = captured
    status, s = run_json(capsys, "calibrate", str(root), "--method", method, "--lattice-step", "16",
                         "--out", str(tmp_path / "g.yaml"), "--recording", str(tmp_path / "g.rrd"))
    # both cameras of the stereo head are one generic camera (seed 002 §5): two centres, so the
    # auto selection finds it non-central (F = 4840; held-out error 3.0 mm central, 0.13 mm
    # non-central) and fits it to 0.062 px, where one centre leaves 2.4 px
    assert s["method"] == chosen
    # the generic model's camera is "rig": no detections under that name (fit unknown) and no
    # covariance (uncertainty, identifiability unknown)
    assert status == 1, s["verdict"]["line"]
    assert failed_checks(tmp_path / "g.yaml") == {"fit", "coverage", "uncertainty", "identifiability"}
    assert s["views"] == POSES and s["cameras"]["rig"]["parameters"] > 100
    assert s["rms_px"] < 0.15 if chosen == "generic-noncentral" else s["rms_px"] > 1.0
    # the rays and grid poses are drawn by the recording (app/output/recording.py)
    drawn = recorded_entities(tmp_path / "g.rrd")
    assert {"/generic/rays/rays", "/generic/rays/grid_points"} <= drawn
    assert any(e.startswith("/generic/poses/") for e in drawn)


@pytest.mark.parametrize("features", ["corners", "sift"])
def test_selfcal_on_the_demo_session(selfcal_session, capsys, tmp_path, features):
    """Where the command line used to stop with KeyError 'cam0': no image sizes reached the method."""
    status, s = run_json(capsys, "calibrate", str(selfcal_session), "--method", "selfcal", "--features", features,
                         "--known-baseline", "0.12", "--out", str(tmp_path / "sc.yaml"))
    assert s["method"] == "selfcal" and s["views"] == 4
    assert status == 1 and failed_checks(tmp_path / "sc.yaml") == SELFCAL_FAILS
    assert s["baseline_m"] == pytest.approx(0.12, rel=1e-9)
    for cam in ("cam0", "cam1"):
        assert abs(s["cameras"][cam]["params"]["fx"] - 702.3) / 702.3 < 0.02  # 0.5-1 % seen
    cal = read_calibration(tmp_path / "sc.yaml")
    record = solve_record(cal)
    assert record.options["features"] == features and record.options["known_baseline_m"] == 0.12
    assert record.detector is None and record.views == ("0", "1", "2", "3")


def test_point_files_go_with_the_point_methods_only(capsys, tmp_path):
    status, s = run_json(capsys, "calibrate", "--points", str(tmp_path / "p.csv"), "--method", "bundle")
    assert status == 2 and s["error"] == "--points goes with --method tsai|affine|nonlinear"
