"""The application's state objects, driven without Qt on the simulated rig."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from rigcal.app.capture.detections import DETECTION_COUNTER
from rigcal.app.capture.plan import PlanError
from rigcal.app.capture.session import Session
from rigcal.app.gui_state.app_state import AppState
from rigcal.app.gui_state.calibration import CalibrationState, rerun_viewer_command
from rigcal.app.gui_state.errors import log_exception, setup_logging, user_message
from rigcal.app.gui_state.jobs import Job
from rigcal.app.gui_state.live import measure
from rigcal.app.gui_state.settings import Settings
from rigcal.app.gui_state.validation import ValidationState
from rigcal.calib.errors import Cancelled, InputError
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.drivers.errors import DeviceSpecError, SoftLimitError
from rigcal.testing.verdicts import failed_labels

from .conftest import CAMERA_SPEC, POSES


@pytest.fixture
def state(tmp_path, sim_world):
    s = AppState(Settings(), tmp_path / "settings.yaml")
    yield s
    s.close()


# ---- devices -------------------------------------------------------------------------------
def test_connect_switches_automatic_modes_off_and_reads_controls_back(state):
    d = state.devices
    events = []
    d.subscribe(lambda e, data: events.append(e))
    info = d.connect_camera(CAMERA_SPEC)
    assert [s.name for s in info.streams] == ["left", "right"]
    assert d.controls["auto_exposure"] is False and d.controls["auto_gain"] is False
    assert d.supported_controls() == ["exposure", "gain"]  # the simulated head has no focus
    back = d.set_controls(exposure=2.0, gain=3.0)  # 2 s is beyond the device's 0.5 s: clamped
    assert back["exposure"] == pytest.approx(0.5) and back["gain"] == pytest.approx(3.0)
    assert events[:2] == ["camera", "controls"]


def test_jog_respects_soft_limits(state):
    d = state.devices
    d.connect_stage("sim:turntable")
    assert d.jog("A", 25.0)["A"] == pytest.approx(25.0)
    d.move_to(A=355.0)
    assert d.can_jog("A", -5.0) and not d.can_jog("A", 10.0)
    with pytest.raises(SoftLimitError, match=r"A=365.*\[-360, 360\]"):
        d.jog("A", 10.0)
    assert d.readout().position["A"] == pytest.approx(355.0)  # nothing was sent
    assert d.home()["A"] == pytest.approx(0.0)


def test_manual_motion_refused_while_a_plan_owns_the_devices(state):
    d = state.devices
    d.connect_stage("sim:turntable")
    d.owner = "plan"
    with pytest.raises(InputError, match="plan is using the devices; pause or abort"):
        d.jog("A", 1.0)


def test_stop_halts_a_move_at_once(state):
    d = state.devices
    d.connect_stage("sim:turntable?time_scale=1")  # real time: 90 deg take about 3.5 s
    errors = []

    def move():
        try:
            d.move_to(A=90.0)
        except Exception as e:
            errors.append(e)

    t = threading.Thread(target=move)
    t.start()
    time.sleep(0.3)
    d.stop()
    t.join(5.0)
    assert not t.is_alive()
    assert errors and "stop" in str(errors[0]).lower()
    assert 0.0 < d.readout().position["A"] < 45.0


def test_unknown_spec_is_a_device_spec_error(state):
    with pytest.raises(DeviceSpecError, match="unknown camera kind 'nonsense'"):
        state.devices.connect_camera("nonsense:thing")
    assert state.devices.camera is None


# ---- plan ----------------------------------------------------------------------------------
PLAN = """schema_version: 1
target: charuco:11x8:0.030:0.022:DICT_5X5_100
camera: sim:stereo
stage: {device: sim:turntable, axes: {A: {unit: deg, min: -90, max: 90, speed: 30}}}
settle_s: 0.5
poses:
  - sweep: {A: [-20, 20, 10]}
"""


def test_plan_edit_save_load_and_dry_run(state, tmp_path):
    p = state.plan
    plan = p.set_text(PLAN)
    assert len(plan.steps()) == 5
    path = p.save(tmp_path / "plan.yaml")
    assert yaml.safe_load(path.read_text()) == yaml.safe_load(PLAN)
    p2 = AppState(Settings(), tmp_path / "s2.yaml").plan
    assert len(p2.load(path).steps()) == 5
    state.devices.connect_stage("sim:turntable")
    state.devices.move_to(A=-50.0)
    dry = p.dry_run(state.devices)
    # from -50: 30 deg to the first pose, then four 10 deg steps at 30 deg/s, a settle after each
    # of the five moves and a 0.1 s grab per capture
    assert dry.estimated_s == pytest.approx(30 / 30 + 4 * 10 / 30 + 5 * 0.5 + 5 * 0.1)
    assert dry.captures == 5 and len(dry.moves) == 5
    assert dry.limits_checked == "sim:turntable soft limits"


def test_invalid_plan_names_the_line(state):
    with pytest.raises(PlanError, match="line 5, field settle_s"):
        state.plan.set_text(PLAN.replace("settle_s: 0.5", "settle_s: soon"))
    assert state.plan.plan is None and "settle_s" in state.plan.error
    with pytest.raises(PlanError, match="settle_s"):
        state.plan.save(state.plan.path or "x.yaml")


def test_dry_run_checks_the_connected_stage_limits(state):
    state.plan.set_text(PLAN.replace("min: -90, max: 90", "min: -500, max: 500").replace("[-20, 20, 10]",
                                                                                        "[380, 400, 10]"))
    state.devices.connect_stage("sim:turntable")
    with pytest.raises(SoftLimitError, match="refused before the first move"):
        state.plan.dry_run(state.devices)


def test_pause_and_resume_a_run(state, tmp_path, sim_world):
    from rigcal.app.demos.turntable import demo_plan

    state.devices.connect_camera(CAMERA_SPEC)
    state.devices.connect_stage("sim:turntable?time_scale=0.1")
    plan = state.plan.set_mapping(demo_plan(sim_world, 3))
    job = Job("run", lambda j: state.run.run(plan, tmp_path / "paused")).start()
    state_seen = []
    state.run.subscribe(lambda e, d: state_seen.append(d["state"]) if e == "state" else None)
    deadline = time.monotonic() + 30
    while state.run.engine is None and time.monotonic() < deadline:
        time.sleep(0.01)
    state.run.pause()
    while state.run.progress.state != "paused" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert state.run.progress.state == "paused"
    done_at_pause = state.run.progress.done
    time.sleep(0.3)
    assert state.run.progress.done == done_at_pause < 3
    state.run.resume()
    summary = job.wait(60)
    assert summary["state"] == "done" and summary["captured"] == 3
    assert "paused" in state_seen and state_seen[-1] == "done"
    assert len(Session.open(tmp_path / "paused").records()) == 3


# ---- live view -----------------------------------------------------------------------------
def test_live_view_detects_and_measures(state, sim_world):
    from rigcal.calib.detect import detect

    state.devices.connect_camera(CAMERA_SPEC)
    frames = []
    state.live.subscribe(lambda e, d: frames.append(d["frame"]) if e == "frame" else None)
    state.live.start(state.devices.camera, sim_world.target)
    deadline = time.monotonic() + 30
    while len(frames) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    state.live.stop()
    f = frames[-1]
    assert set(f.streams) == {"cam0", "cam1"} and f.skew_s == 0.0
    for s in f.streams.values():
        ref = detect(sim_world.target, s.image)
        assert len(s.q) == len(ref) > 40
        np.testing.assert_allclose(s.q, ref.q)
        assert 0.5 < s.edge_sigma_px < 1.5  # the renderer's 0.5 px blur over a Sobel floor near 0.8 px
        assert 150 < s.white_level < 254 and s.saturated < 0.01


def test_sharpness_indicator_sees_blur(sim_world):
    from rigcal.calib.detect import detect
    from rigcal.drivers.specs import open_camera

    sig = {}
    for blur in (0.5, 2.0):
        cam = open_camera(f"{CAMERA_SPEC}&blur={blur}")
        cam.open()
        img = cam.grab().frames["left"].image
        cam.close()
        sig[blur] = measure("cam0", img, detect(sim_world.target, img)).edge_sigma_px
    assert sig[2.0] > sig[0.5] + 0.8


# ---- calibration, validation, export ---------------------------------------------------------
def test_calibrate_validate_export(captured_session, tmp_path):
    from rigcal.app.services.validate import ValidateOptions, validate_session
    from rigcal.calib.io.formats import read_any

    session = tmp_path / "s"
    shutil.copytree(captured_session, session)
    cal_state = CalibrationState()
    progress = []
    cal_state.subscribe(lambda e, d: progress.append(d["message"]) if e == "progress" else None)
    DETECTION_COUNTER.reset()
    o = cal_state.run(session, method="bundle", model="pinhole")
    assert o.path == session / "results" / "calibration.yaml" and o.recording.is_file()
    # the capture stored every pose's corners: the calibration reads them and detects none
    assert DETECTION_COUNTER.count == 0
    assert sum("stored" in m for m in progress) == 2 * POSES and "done" in progress
    assert progress[-1].startswith("verdict: ")  # the verdict's checks come after the solve
    cal = read_calibration(o.path)
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    for cam in ("cam0", "cam1"):
        res = cal.cameras[cam]
        for n in ("fx", "fy", "cx", "cy"):
            true = truth["cameras"][cam]["intrinsics"][n]
            assert abs(res.model.param(n) - true) < 6 * res.sigma[n], (cam, n)
    rows = {(r.camera, r.name): r for r in o.params}
    assert rows[("cam1", "fx")].value == pytest.approx(cal.cameras["cam1"].model.param("fx"), rel=1e-12)
    # residuals recomputed from the result and the detections reproduce the solver's view RMS
    for v in cal.views:
        for cam, rms in v.rms_px.items():
            assert o.residuals[cam][v.name].rms_px == pytest.approx(rms, rel=1e-6)

    val = ValidationState().validate(session)
    # the command line's service gives the same checks, which the panel shows in degrees and mm
    direct = validate_session(ValidateOptions(session)).report
    assert [(c.name, c.value, c.limit, c.unit) for c in val.checks] == [
        (c.name, c.to_dict()["value"], c.to_dict()["limit"], c.to_dict()["unit"]) for c in direct.checks]
    assert {c.unit for c in val.checks} <= {"deg", "mm", "%", "px"}
    # the panel's verdict is the stage's checks and the calibration's own verdict together: every
    # stage check passes, but six poses leave the five-term pinhole NOT TRUSTWORTHY (47 px and 128 px
    # of uncertainty over the image, k2 and k3 unsupported, too few views to cross-validate)
    assert [c.passed for c in val.checks] == [True] * 5 and direct.passed is True
    assert failed_labels(cal) == {"coverage[cam0]", "coverage[cam1]", "uncertainty[cam0]", "uncertainty[cam1]",
                                  "rig_uncertainty[cam1]",
                                  "identifiability[cam0]", "identifiability[cam1]", "cross_validation"}
    assert val.passed is False
    # validation.yaml: ``pass`` the stage's checks, ``ok`` the verdict with the calibration's
    stored = yaml.safe_load(val.path.read_text())
    assert stored["pass"] is True and stored["ok"] is False and failed_labels(stored) == failed_labels(cal)
    assert "Result: **FAIL**" in val.report_text

    exp = ValidationState()
    files = exp.export(o.path, ["rigcal", "opencv", "ros", "json"])
    assert all(Path(f).is_file() and Path(f).stat().st_size > 0 for f in files)
    assert len(files) == 5  # the ROS pair is one file per camera
    for f in files:
        back = read_any([f])[0] if not f.endswith("cam1.yaml") else None
        if back is not None:
            name = next(iter(back.cameras))
            assert back.cameras[name].model.param("fx") == pytest.approx(cal.cameras[name].model.param("fx"),
                                                                         rel=1e-9)
    with pytest.raises(Exception, match="--approximate|approximate"):
        exp.export(o.path, ["kalibr"])  # pinhole k1 k2 p1 p2 k3 does not fit Kalibr exactly
    assert exp.export(o.path, ["kalibr"], approximate=True) and exp.refits["kalibr/cam0"] < 2.0


def test_a_stereo_calibration_from_the_desktop_checks_the_disparity(captured_session, tmp_path):
    """The panel's options go through the same service as ``rigcal calibrate --method stereo``:
    the rectified pair is matched by SGBM and its disparity at the corners compared."""
    session = tmp_path / "s"
    shutil.copytree(captured_session, session)
    o = CalibrationState().run(session, method="stereo", model="pinhole4")
    quality = o.calibration.extra["stereo"]["quality"]
    assert quality["sgbm_view"] == "0" and quality["sgbm_corner_valid_fraction"] > 0.5
    assert o.calibration.cameras["cam0"].model.distortion_names == ("k1", "k2", "p1", "p2")


def test_cancelled_calibration_writes_nothing(captured_session, tmp_path):
    session = tmp_path / "s"
    shutil.copytree(captured_session, session)
    (session / "results" / "calibration.yaml").unlink(missing_ok=True)
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled, match="cancelled; nothing was written"):
        CalibrationState().run(session, cancel)
    assert not (session / "results" / "calibration.yaml").exists()


def test_rerun_command_names_an_executable_and_the_file(tmp_path):
    cmd = rerun_viewer_command(tmp_path / "x.rrd")
    assert cmd[-1] == str(tmp_path / "x.rrd")
    assert shutil.which(cmd[0]) or Path(cmd[0]).is_file()


# ---- errors and jobs -------------------------------------------------------------------------
def test_messages_say_what_to_do_and_the_log_keeps_the_traceback(tmp_path):
    log = setup_logging(tmp_path / "state" / "gui.log")
    e = DeviceSpecError("device spec 'x' must look like KIND:WHERE, e.g. sim:stereo")
    msg = user_message(e, "connecting the camera x")
    assert msg == "Connecting the camera x failed: device spec 'x' must look like KIND:WHERE, e.g. sim:stereo"
    try:
        _ = {}["missing"]
    except KeyError as z:
        log_exception(z, "drawing")
        internal = user_message(z, "drawing")
    assert "internal error (KeyError" in internal and str(log) in internal
    assert "Traceback" not in internal
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and '_ = {}["missing"]' in text


def test_job_reports_result_and_error():
    events = []
    ok = Job("ok", lambda j: 42)
    ok.subscribe(lambda e, d: events.append((e, d.get("result"))))
    assert ok.start().wait(5) == 42
    bad = Job("bad", lambda j: (_ for _ in ()).throw(InputError("no")))
    bad.start()
    with pytest.raises(InputError):
        bad.wait(5)
    assert isinstance(bad.error, InputError) and not bad.running
    assert events == [("started", None), ("finished", 42)]


def test_poses_constant_matches_the_capture(captured_session):
    assert len(Session.open(captured_session).records()) == POSES


def test_errors_cross_the_process_boundary_with_class_and_message():
    import pickle

    from rigcal.app.gui_state.host import pack_error, unpack_error
    from rigcal.drivers.errors import CameraError

    try:
        raise CameraError("v4l2:/dev/video0", "no frame within 2 s")
    except CameraError as e:
        packed = pickle.loads(pickle.dumps(pack_error(e)))
    back = unpack_error(packed)
    assert type(back) is CameraError and str(back) == "v4l2:/dev/video0: no frame within 2 s"
    assert "Traceback" in back.remote_traceback and "no frame within 2 s" in back.remote_traceback
    assert back.exit_status == 1
    unknown = unpack_error(("no.such.module", "Gone", "it failed", ""))
    assert isinstance(unknown, RuntimeError) and str(unknown) == "no.such.module.Gone: it failed"


def test_stop_pressed_while_a_run_starts_aborts_it(state, tmp_path, sim_world):
    from rigcal.app.demos.turntable import demo_plan

    state.devices.connect_camera(CAMERA_SPEC)
    state.devices.connect_stage("sim:turntable")
    plan = state.plan.set_mapping(demo_plan(sim_world, 3))
    state.run.emergency_stop()  # before the engine exists
    summary = state.run.run(plan, tmp_path / "stopped")
    assert summary["state"] == "aborted" and summary["captured"] == 0 and "emergency stop" in summary["error"]
    assert state.devices.readout().position["A"] == pytest.approx(0.0)  # no move was made
    again = state.run.run(plan, tmp_path / "after")  # the STOP belonged to that run only
    assert again["state"] == "done" and again["captured"] == 3


def test_live_frames_shrink_for_the_window_with_their_corners(sim_world):
    from rigcal.app.gui_state.host import shrink_frame
    from rigcal.app.gui_state.live import LiveFrame
    from rigcal.calib.detect import detect
    from rigcal.drivers.specs import open_camera

    cam = open_camera(CAMERA_SPEC)
    cam.open()
    img = cam.grab().frames["left"].image
    cam.close()
    full = measure("cam0", img, detect(sim_world.target, img))
    small = shrink_frame(LiveFrame(0, {"cam0": full}), 640).streams["cam0"]
    assert small.image.shape == (400, 640) and small.edge_sigma_px == full.edge_sigma_px
    # the corners found again in the shrunk image sit where the scaled ones say
    again = detect(sim_world.target, small.image)
    common, ia, ib = np.intersect1d(small.ids, np.asarray(again.ids).reshape(-1), return_indices=True)
    assert len(common) > 40
    d = np.asarray(again.q).reshape(-1, 2)[ib] - small.q[ia]
    # no offset (scaling u s instead of (u + 0.5) s - 0.5 would leave 0.5 (1 - s) = 0.17 px on each axis)
    assert np.all(np.abs(d.mean(axis=0)) < 0.03)
    assert np.median(np.linalg.norm(d, axis=1)) < 0.15


def test_display_paths_are_short(tmp_path, monkeypatch):
    from rigcal.app.gui_state.paths import display_path

    monkeypatch.chdir(tmp_path)
    assert display_path(tmp_path / "s" / "results" / "calibration.yaml") == "s/results/calibration.yaml"
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home" / "data").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "home" / "data")
    assert display_path(tmp_path / "home" / "sessions" / "a") == "~/sessions/a"
    assert display_path("/opt/x/y") == "/opt/x/y"
