"""One session, three ways in: the command line, the desktop program's state objects and the
demo path calibrate it to the same bits and validate it to the same verdict and figures.

The session is the small simulated sweep rewritten as a bench would have written it with a stage
driven in radians, a pose whose gates failed (pose 3) and tolerances in its plan.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.testing.session_variants import session_variant
from rigcal.testing.verdicts import failed_checks

#: the plan's tolerances, as a person writes them; planarity is set below what the sweep reaches
PLAN_TOLERANCES = {"step_deg": 0.08, "planarity_mm": 0.005, "circle_rms_percent": 0.05}


def _main_json(argv: list[str]) -> tuple[int, dict]:
    from rigcal.app.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(argv)
    return status, json.loads(buf.getvalue().strip().splitlines()[-1])


@pytest.fixture(scope="module")
def three_ways(tmp_path_factory) -> dict[str, dict]:
    from rigcal.app.demos.turntable import calibrate_captured
    from rigcal.app.gui_state.calibration import CalibrationState
    from rigcal.app.gui_state.validation import ValidationState
    from rigcal.app.methods.options import BoardOptions
    from rigcal.app.services.validate import ValidateOptions, validate_session
    from rigcal.testing.report_sessions import shared_session

    root = tmp_path_factory.mktemp("parity")
    src = shared_session(0.0)["session"]
    s = {way: session_variant(src, root / way, unit="rad", failed_pose=3, tolerances=PLAN_TOLERANCES,
                              results=False) for way in ("cli", "gui", "demo")}
    out: dict[str, dict] = {}

    rc, calibrated = _main_json(["calibrate", str(s["cli"]), "--model", "pinhole", "--json"])
    # seven poses of one sweep leave the image's outer regions without a corner (projection σ
    # above 0.5 px there) and are too few for two halves of four: NOT TRUSTWORTHY, exit 1
    assert rc == 1 and calibrated["ok"] is False
    assert {"uncertainty", "cross_validation"} <= failed_checks(calibrated)
    rc, figures = _main_json(["validate", str(s["cli"]), "--json"])
    out["cli"] = {"status": rc, "figures": figures}

    CalibrationState().run(s["gui"], method="bundle", model="pinhole")
    outcome = ValidationState().validate(s["gui"])
    out["gui"] = {"status": 0 if outcome.passed else 1, "figures": outcome.figures, "rows": outcome.checks,
                  "text": outcome.report_text}

    calibrate_captured(s["demo"], BoardOptions(model="pinhole"))
    result = validate_session(ValidateOptions(s["demo"]))
    out["demo"] = {"status": 0 if result.passed else 1, "figures": result.summary()}

    for way, folder in s.items():
        out[way]["calibration"] = read_calibration(folder / "results" / "calibration.yaml")
    return out


def test_the_three_calibrations_are_bit_equal(three_ways):
    ref = three_ways["cli"]["calibration"]
    assert [v.name for v in ref.views] == ["0", "1", "2", "4", "5", "6", "7"]  # pose 3 failed its gates
    for way in ("gui", "demo"):
        cal = three_ways[way]["calibration"]
        assert cal.method == ref.method and list(cal.cameras) == list(ref.cameras) == ["cam0", "cam1"]
        for c in ref.cameras:
            assert np.array_equal(cal.cameras[c].model.params, ref.cameras[c].model.params), (way, c)
            assert np.array_equal(cal.cameras[c].T_rig_cam, ref.cameras[c].T_rig_cam), (way, c)
            assert cal.cameras[c].sigma == ref.cameras[c].sigma, (way, c)
        assert [v.name for v in cal.views] == [v.name for v in ref.views]
        for a, b in zip(cal.views, ref.views):
            assert np.array_equal(a.T_rig_board, b.T_rig_board), (way, a.name)
        assert cal.residuals.rms_px == ref.residuals.rms_px
        assert cal.verdict.to_dict() == ref.verdict.to_dict(), way  # the same checks, the same figures


def test_the_three_validations_give_one_verdict_and_the_same_figures(three_ways):
    keys = ("kind", "pass", "views", "checks", "tolerances", "turntable", "truth")
    ref = three_ways["cli"]["figures"]
    for way in ("gui", "demo"):
        got = three_ways[way]["figures"]
        for k in keys:
            assert got[k] == ref[k], (way, k)
    for k in ("ok", "calibration_verdict"):  # the desktop program's figures hold the stage's alone
        assert three_ways["demo"]["figures"][k] == ref[k], k
        assert three_ways[way]["status"] == three_ways["cli"]["status"] == 1
    # the verdict: the plan's planarity limit fails, its step limit holds (in degrees, radians inside);
    # the calibration's own verdict fails too, and the bench's verdict is both
    assert [c["name"] for c in ref["checks"] if not c["pass"]] == ["planarity_mm"]
    assert ref["ok"] is False and ref["pass"] is False
    assert {"uncertainty", "cross_validation"} <= failed_checks(ref)
    assert ref["tolerances"]["step_deg"] == 0.08 and ref["tolerances"]["planarity_mm"] == 0.005
    assert ref["unit"] == "rad" and ref["excluded"] == {"3": "failed its gates (cam1: 3 corners, fewer than 6)"}
    t = ref["turntable"]
    assert t["poses"] == 7 and ref["views"] == ["0", "1", "2", "4", "5", "6", "7"]
    # the rad axis read as radians: pose 4 was commanded to 7.142857 deg, and the largest step
    # error (0.053 deg, across the left-out pose) is far from the ~14 deg a degree reading gives
    assert t["commanded_deg"][3] == pytest.approx(7.142857, abs=1e-6)
    assert t["step_commanded_deg"][2] == pytest.approx(200 / 7, abs=1e-5)
    assert 0.03 < t["step_error_max_abs_deg"] < 0.08
    assert 0.005 < t["planarity_rms_m"] * 1e3 < 0.05
    # the desktop program's table shows what the command line prints
    rows = three_ways["gui"]["rows"]
    assert [(r.name, r.value, r.limit, r.unit, r.passed) for r in rows] == [
        (c["name"], c["value"], c["limit"], c["unit"], c["pass"]) for c in ref["checks"]]
    text = three_ways["gui"]["text"]
    assert "Result: **FAIL** on 7 poses of axis A" in text
    assert "Left out: pose 3 (failed its gates (cam1: 3 corners, fewer than 6))" in text
    step = next(r for r in rows if r.name == "step_deg")
    assert step.unit == "deg" and step.limit == 0.08 and step.value == pytest.approx(t["step_error_max_abs_deg"])
    assert math.isfinite(ref["truth"]["turntable"]["axis_error_deg"])
    assert ref["truth"]["turntable"]["axis_error_deg"] < 0.1
