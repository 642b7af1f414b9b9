"""``rigcal calibrate SESSION --method handeye`` on captured turntable sessions (rendered frames,
8 poses): the ``handeye_residual`` check of the commanded motions, as calibration.yaml stores it."""

from __future__ import annotations

import json

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.testing.report_sessions import shared_session


def _handeye(capsys, tmp_path, step_error_deg: float):
    session = shared_session(step_error_deg)["session"]
    out = tmp_path / "he.yaml"
    status = main(["calibrate", str(session), "--method", "handeye", "--json", "--out", str(out),
                   "--recording", str(tmp_path / "he.rrd")])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    checks = {c.name: c for c in read_calibration(out).verdict.checks}
    return status, summary, checks["handeye_residual"], checks["handeye_axis"]


def test_the_step_error_session_fails_the_handeye_check(capsys, tmp_path):
    status, s, c, axis = _handeye(capsys, tmp_path, 0.1)
    assert status == 1 and s["method"] == "handeye" and s["ok"] is False
    # 0.1° short at every step: RMS 0.152 px with the stage model against 0.084 px camera-only, F = 111
    assert not c.passed and c.value > 20 * c.limit
    assert "disagree with" in c.detail and "step size" in c.action
    # the axis the commanded angles bend: 0.39° (4.3 σ) from the board poses' own axis (shown, not deciding)
    assert axis.advisory and not axis.passed and axis.value > 3.0 and "from the axis of the board poses" in axis.detail


def test_the_clean_session_passes_the_handeye_check(capsys, tmp_path):
    status, s, c, axis = _handeye(capsys, tmp_path, 0.0)
    # F = 1.37 (rendered corners: 1.24–1.67 over five seeds), limit 3.76
    assert c.passed and 0.5 < c.value < c.limit / 2 and "agree with" in c.detail and c.action == ""
    assert axis.advisory and axis.passed and axis.value < 1.0  # 0.016°, 0.31 σ
