"""``validate_session``: which poses count, the axis and its unit, the plan's tolerances, the
calibration's target, and the comparison with ``truth.yaml``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from rigcal.app.services.validate import ValidateOptions, validate_session
from rigcal.calib.errors import InputError
from rigcal.calib.geometry import rotation_about_axis


def _stage_passes_unvouched(r) -> None:
    """The stage validation passes, the bench's verdict does not: the small session's
    calibration.yaml was written without a verdict (as before verdicts existed), and a calibration
    without one is not vouched for."""
    assert r.report.passed and r.summary()["pass"] is True
    assert r.calibration.verdict is None and not r.calibration_passed
    assert not r.passed and r.summary()["ok"] is False and r.summary()["calibration_verdict"] is None


def test_a_stage_driven_in_radians_gives_the_figures_of_one_driven_in_degrees(variant):
    deg = validate_session(ValidateOptions(variant("deg")))
    rad = validate_session(ValidateOptions(variant("rad", unit="rad")))
    assert (deg.unit, rad.unit) == ("deg", "rad")
    # commanded positions reach calib in radians either way: the same numbers, to the bit
    assert rad.views.commanded_si("A") == deg.views.commanded_si("A")
    assert rad.report.to_dict() == deg.report.to_dict()
    t = rad.report.to_dict()["turntable"]
    assert t["commanded_deg"][0] == pytest.approx(-50.0, abs=1e-9)  # people read degrees
    assert rad.report.turntable.commanded_rad[0] == pytest.approx(math.radians(-50.0), abs=1e-12)
    assert t["step_error_max_abs_deg"] < 0.05
    _stage_passes_unvouched(rad)


def test_a_pose_whose_gates_failed_is_left_out(variant):
    r = validate_session(ValidateOptions(variant("gates", failed_pose=3)))
    assert r.views.excluded == {3: "failed its gates (cam1: 3 corners, fewer than 6)"}
    assert r.report.views == ["0", "1", "2", "4", "5", "6", "7"]
    t = r.report.to_dict()["turntable"]
    assert t["poses"] == 7
    # the step from pose 2 to 4 is two moves: 28.57 deg commanded, and measured as such
    assert t["step_commanded_deg"][2] == pytest.approx(2 * 100 / 7, abs=1e-5)
    assert abs(t["step_error_deg"][2]) < 0.05
    assert r.summary()["excluded"] == {"3": "failed its gates (cam1: 3 corners, fewer than 6)"}


def test_the_plans_tolerances_apply_and_the_callers_override_them(variant):
    s = variant("tol", tolerances={"step_deg": 0.0001, "planarity_mm": "off"})
    strict = validate_session(ValidateOptions(s))
    assert [c.name for c in strict.report.failed] == ["step_deg"]
    assert strict.report.tolerances.step_rad == pytest.approx(math.radians(0.0001), rel=1e-15)
    assert strict.report.tolerances.planarity_m is None
    assert "planarity_mm" not in [c.name for c in strict.report.checks]
    loose = validate_session(ValidateOptions(s, tolerances={"step_deg": 0.05}))
    assert loose.report.to_dict()["tolerances"]["step_deg"] == 0.05
    assert not strict.report.passed
    _stage_passes_unvouched(loose)
    with pytest.raises(InputError, match="unknown tolerance 'step'"):
        validate_session(ValidateOptions(s, tolerances={"step": 1}))


def test_the_target_is_the_calibrations_not_the_sessions(variant):
    s = variant("target")
    meta = yaml.safe_load((s / "session.yaml").read_text())
    meta["target"] = meta["plan"]["target"] = "chessboard:9x6:0.025"
    (s / "session.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    r = validate_session(ValidateOptions(s))
    assert r.target.to_dict()["type"] == "charuco" and r.target.corners()[1].shape == (70, 3)
    _stage_passes_unvouched(r)  # the stage checks pass on the calibration's 70-corner board


def test_an_axis_the_stage_has_not_is_refused(variant):
    with pytest.raises(InputError, match="the session's stage has axes A"):
        validate_session(ValidateOptions(variant("axis"), axis="Z"))


def test_the_truth_comparison_reads_truth_yaml_not_the_simulators_world(variant):
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import turntable_stereo_world

    s = variant("truth")
    set_world(turntable_stereo_world(seed=9, step_error_deg=0.5))  # another world in this process
    r = validate_session(ValidateOptions(s))
    assert r.truth is not None and r.truth["turntable"]["axis_error_deg"] < 0.1
    assert r.truth["turntable"]["overtravel_deg"]["truth"] == 0.0  # this session's, not the world's 0.5
    assert abs(r.truth["baseline"]["relative_error"]) < 1e-3
    # tilt the true axis by 1 deg in the file: the comparison sees 1 deg
    truth = yaml.safe_load((s / "truth.yaml").read_text())
    axis = np.array(truth["stage"]["axis_rig"])
    tilt = rotation_about_axis(np.cross(axis, [1.0, 0.0, 0.0]) / np.linalg.norm(np.cross(axis, [1.0, 0.0, 0.0])),
                               math.radians(1.0))
    truth["stage"]["axis_rig"] = (tilt @ axis).tolist()
    (s / "truth.yaml").write_text(yaml.safe_dump(truth, sort_keys=False))
    tilted = validate_session(ValidateOptions(s)).truth
    assert tilted["turntable"]["axis_error_deg"] == pytest.approx(1.0, abs=0.1)
    # a bench session has no truth.yaml, and no comparison
    (s / "truth.yaml").unlink()
    assert validate_session(ValidateOptions(s)).truth is None


def test_a_session_without_a_calibration_or_a_counted_pose_is_refused(variant):
    with pytest.raises(InputError, match="does not exist; run rigcal calibrate"):
        validate_session(ValidateOptions(variant("nocal", results=False)))
    s = variant("allfailed")
    lines = (s / "poses.jsonl").read_text().replace('"ok": true', '"ok": false')
    (s / "poses.jsonl").write_text(lines)
    with pytest.raises(InputError, match="no captured pose that passed its gates"):
        validate_session(ValidateOptions(s))
