"""``rigcal calibrate SESSION --method handeye`` on captured turntable sessions (rendered frames,
8 poses): the ``handeye_residual`` check of the commanded motions, as calibration.yaml stores it;
and which rotary axis is fitted when the stage has several (a turntable on a tilt cradle)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import yaml

from rigcal.app.cli import main
from rigcal.app.methods.stereo import rotary_sweep
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.testing.report_sessions import shared_session


def _with_held_tilt(src: Path, dst: Path) -> Path:
    """A copy of ``src`` whose stage also has a tilt axis B, commanded to 0° at every pose (as the
    turntable demos' sweep holds its cradle level)."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("results"))
    meta = yaml.safe_load((dst / "session.yaml").read_text())
    meta["plan"]["stage"]["axes"]["B"] = {"unit": "deg", "min": -90, "max": 90}
    (dst / "session.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    recs = [json.loads(line) for line in (dst / "poses.jsonl").read_text().splitlines()]
    for r in recs:
        r["commanded"]["B"] = 0.0
    (dst / "poses.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return dst


def _handeye(capsys, tmp_path, step_error_deg: float, held_tilt: bool = False):
    session = shared_session(step_error_deg)["session"]
    if held_tilt:
        session = _with_held_tilt(session, tmp_path / "session")
    out = tmp_path / "he.yaml"
    status = main(["calibrate", str(session), "--method", "handeye", "--json", "--out", str(out),
                   "--recording", str(tmp_path / "he.rrd")])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    cal = read_calibration(out)
    checks = {c.name: c for c in cal.verdict.checks}
    return status, summary, checks["handeye_residual"], checks["handeye_axis"], cal.extra["stage"]


def test_the_step_error_session_fails_the_handeye_check(capsys, tmp_path):
    status, s, c, axis, stage = _handeye(capsys, tmp_path, 0.1, held_tilt=True)
    assert stage["axis"] == "A" and stage["held_si"] == {"B": 0.0} and stage["poses"] == 8
    assert status == 1 and s["method"] == "handeye" and s["ok"] is False
    # 0.1° too far at every step: RMS 0.152 px with the stage model against 0.084 px camera-only,
    # F = 111 against a limit of 5.64
    assert not c.passed and c.value > 10 * c.limit
    assert "disagree with" in c.detail and "step size" in c.action
    # the axis the commanded angles bend: 0.39° (4.3 σ) from the board poses' own axis (shown, not deciding)
    assert axis.advisory and not axis.passed and axis.value > 3.0 and "from the axis of the board poses" in axis.detail


def test_the_clean_session_passes_the_handeye_check(capsys, tmp_path):
    status, s, c, axis, _ = _handeye(capsys, tmp_path, 0.0)
    # F = 1.37 (rendered corners: 1.24–1.67 over five seeds), limit 5.64
    assert c.passed and 0.5 < c.value < c.limit / 2 and "agree with" in c.detail and c.action == ""
    assert axis.advisory and axis.passed and axis.value < 1.0  # 0.016°, 0.31 σ


def test_the_swept_rotary_axis_is_the_one_whose_poses_hold_the_others():
    sweep = {"0": {"A": -0.7, "B": 0.0}, "1": {"B": 0.5}, "2": {"A": 0.0, "B": 0.0}, "3": {"B": -0.6},
             "4": {"A": 0.7, "B": 0.0}}
    kinds = {"A": "rotary", "B": "rotary"}
    assert rotary_sweep(sweep, ["A", "B"], kinds) == ("A", {"B": 0.0})
    assert rotary_sweep({"0": {"A": 0.0}, "1": {"A": 0.5}}, ["A"], {"A": "rotary"}) == ("A", {})
    # both axes move at the poses of each: no sweep holds the other
    moving = {"0": {"A": 0.0, "B": 0.0}, "1": {"A": 0.5, "B": 0.3}}
    assert rotary_sweep(moving, ["A", "B"], kinds) is None
    assert rotary_sweep({"0": {"X": 0.0}, "1": {"X": 0.01}}, ["X"], {"X": "linear"}) is None
