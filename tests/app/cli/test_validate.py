"""``rigcal validate``: exit status, the --json summary, tolerances, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from rigcal.app.cli import validate as validate_command
from rigcal.calib.turntable import axis_angle_error_rad
from rigcal.testing.report_sessions import command, shared_session

#: what validate says of the shared session's calibration.yaml, written without a verdict (by
#: ``build_session``, as before verdicts existed): not vouched for, so no validation passes on it
NO_VERDICT = "calibration: NOT TRUSTWORTHY: the calibration carries no verdict; calibrate again"


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _stage_passed_without_a_verdict(d: dict) -> None:
    """The stage checks pass (``pass``) but the bench's verdict (``ok``) does not: the calibration
    carries none."""
    assert d["pass"] is True and d["checks"] and all(c["pass"] for c in d["checks"])
    assert d["ok"] is False and d["calibration_verdict"] is None


def test_a_stage_that_turns_a_tenth_too_far_fails_and_is_measured(capsys):
    s = shared_session(0.1)
    rc = command(validate_command, [str(s["session"]), "--json"])
    d = _json(capsys)
    assert rc == 1 and d["ok"] is False and d["pass"] is False
    assert [c["name"] for c in d["checks"] if not c["pass"]] == ["step_deg"]
    t = d["turntable"]
    assert abs(t["overtravel_deg"] - 0.1) < 0.02
    assert len(t["step_error_deg"]) == 7 and all(abs(e - 0.1) < 0.05 for e in t["step_error_deg"])
    true_axis = s["world"].T_rig_stage[:3, 2]
    assert math.degrees(axis_angle_error_rad(np.array(t["axis_rig"]), true_axis)) < 0.1
    assert 0 < t["circle_rms_percent"] < 0.1 and t["circle_rms_m"] > 0


def test_a_looser_tolerance_on_the_command_line_passes(capsys, tmp_path):
    s = shared_session(0.1)
    out = tmp_path / "validation.yaml"
    rc = command(validate_command, [str(s["session"]), "--tolerance", "step_deg=0.2", "--out", str(out), "--json"])
    d = _json(capsys)
    _stage_passed_without_a_verdict(d)
    assert rc == 1
    written = yaml.safe_load(out.read_text())
    assert written["tolerances"]["step_deg"] == 0.2 and written["pass"] is True and written["ok"] is False


def test_an_exact_stage_passes_with_the_text_summary(capsys):
    s = shared_session(0.0)
    rc = command(validate_command, [str(s["session"]), "--calibration", str(s["calibration"])])
    text = capsys.readouterr().out
    assert rc == 1, text
    assert "stage validation PASS" in text and "Table 4" in text
    assert NO_VERDICT in text and text.rstrip().endswith("validation FAIL")


def test_bad_input_exits_2(capsys, tmp_path):
    s = shared_session(0.0)
    assert command(validate_command, [str(s["session"]), "--tolerance", "step=1"]) == 2
    assert "unknown tolerance 'step'" in capsys.readouterr().out
    assert command(validate_command, [str(s["session"]), "--calibration", str(tmp_path / "none.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().out
    assert command(validate_command, [str(tmp_path)]) == 2
    assert command(validate_command, [str(s["session"]), "--axis", "Z"]) == 2
    assert "axes A" in capsys.readouterr().out


def test_tolerances_written_in_the_session_apply(capsys, tmp_path):
    import shutil

    from rigcal.app.capture.session import Session

    s = shared_session(0.1)
    copy = tmp_path / "copy"
    shutil.copytree(s["session"], copy)
    Session.open(copy).update_meta(validation={"tolerances": {"step_deg": 0.2}})
    assert command(validate_command, [str(copy), "--json"]) == 1
    d = _json(capsys)
    assert d["tolerances"]["step_deg"] == 0.2
    _stage_passed_without_a_verdict(d)
    # the command line still overrides the session
    assert command(validate_command, [str(copy), "--tolerance", "step_deg=0.05", "--json"]) == 1
    assert [c["name"] for c in _json(capsys)["checks"] if not c["pass"]] == ["step_deg"]


def test_a_rad_axis_and_a_pose_whose_gates_failed_are_read_as_the_plan_says(capsys, tmp_path):
    from rigcal.testing.session_variants import session_variant

    s = session_variant(shared_session(0.0)["session"], tmp_path / "rad", unit="rad", failed_pose=3)
    rc = command(validate_command, [str(s), "--json"])
    d = _json(capsys)
    _stage_passed_without_a_verdict(d)
    assert rc == 1 and d["unit"] == "rad" and d["views"] == ["0", "1", "2", "4", "5", "6", "7"]
    assert d["turntable"]["commanded_deg"][-1] == pytest.approx(50.0, abs=1e-9)
    assert d["turntable"]["step_error_max_abs_deg"] < 0.05  # a rad value read as degrees would be off by ~14 deg
    assert command(validate_command, [str(s)]) == 1
    text = capsys.readouterr().out
    assert NO_VERDICT in text
    assert "on 7 poses of axis A" in text
    assert "left out: pose 3 (failed its gates (cam1: 3 corners, fewer than 6))" in text
    assert "PASS  step_deg:" in text and "(limit 0.05)" in text
