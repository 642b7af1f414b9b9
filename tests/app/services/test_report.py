"""The report service: what it gathers from a captured session, and what it refuses first."""

from __future__ import annotations

import math

import pytest

from rigcal.app.capture.detections import DETECTION_COUNTER
from rigcal.app.services.report import ReportOptions, gather_report, write_report
from rigcal.app.services.validate import ValidateOptions, validate_session
from rigcal.calib.errors import FileFormatError, InputError
from rigcal.testing.report_sessions import shared_session


@pytest.fixture(scope="module")
def gathered(tmp_path_factory):
    s = shared_session(0.1)
    DETECTION_COUNTER.reset()
    inp = gather_report(ReportOptions(s["session"], out=tmp_path_factory.mktemp("r") / "report.html",
                                      cross_validation=False))
    return s, inp, DETECTION_COUNTER.count


def test_the_report_reads_the_stored_corners_and_detects_nothing(gathered):
    s, inp, detections_run = gathered
    assert detections_run == 0
    assert set(inp.detections) == {"cam0", "cam1"}
    for cam in ("cam0", "cam1"):
        assert sorted(inp.detections[cam], key=int) == [str(i) for i in range(8)]
        for view, d in s["detections"][cam].items():
            assert (inp.detections[cam][view].ids == d.ids).all()
            assert abs(inp.detections[cam][view].q - d.q).max() == 0.0  # stored, not detected again


def test_the_report_shows_the_validation_the_validate_service_computes(gathered):
    s, inp, _ = gathered
    result = validate_session(ValidateOptions(s["session"]))
    v = result.report
    assert inp.validation.passed is v.passed is False  # the stage over-travels 0.1 deg a step
    assert [c.name for c in inp.validation.failed] == [c.name for c in v.failed] and "step_deg" in {
        c.name for c in v.failed}
    assert inp.validation.turntable.overtravel_rad == v.turntable.overtravel_rad
    assert math.degrees(v.turntable.overtravel_rad) == pytest.approx(0.1, abs=0.02)
    assert inp.target.to_dict() == result.target.to_dict()
    assert inp.cross is None and inp.cross_error is None  # switched off: no cross-validation asked


def test_a_report_without_a_session_states_what_it_cannot_show(tmp_path):
    s = shared_session(0.1)
    r = write_report(ReportOptions(None, s["calibration"], tmp_path / "alone.html", record=False))
    assert r.recording is None and r.path.is_file()
    assert r.inputs.validation is None and r.inputs.detections is None
    assert r.inputs.cross_error == "no detections (give a session with its frames)"
    assert {"residuals", "uncertainty_cam0", "uncertainty_cam1"} <= set(r.figures)
    assert not any(f.startswith(("coverage_", "crossval_", "step_errors")) for f in r.figures)


def test_bad_requests_are_refused_before_any_work(tmp_path):
    s = shared_session(0.1)
    with pytest.raises(FileFormatError, match="is not a session folder"):
        write_report(ReportOptions(tmp_path))
    with pytest.raises(FileFormatError, match="run rigcal calibrate"):
        write_report(ReportOptions(s["session"], tmp_path / "none.yaml"))
    with pytest.raises(InputError, match="give a positive distance in metres"):
        write_report(ReportOptions(s["session"], distance_m=0.0))
