"""The small rendered turntable session of ``rigcal.testing.report_sessions`` checks itself."""

from __future__ import annotations

import math

from rigcal.calib.turntable import axis_angle_error_rad
from rigcal.testing.report_sessions import shared_session


def test_small_session_calibrates_and_its_axis_is_the_true_one():
    from rigcal.app.services.validate import ValidateOptions, validate_session

    s = shared_session(0.0)
    v = validate_session(ValidateOptions(s["session"])).report
    true_axis = s["world"].T_rig_stage[:3, 2]
    assert math.degrees(axis_angle_error_rad(v.turntable.axis.direction, true_axis)) < 0.1
    assert v.turntable.step_error_max_abs_rad < math.radians(0.05)
    assert v.passed, [c.to_dict() for c in v.failed]
