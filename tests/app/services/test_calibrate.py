"""The calibrate service: which poses count, units once, stored corners reused, typed options,
and the same calibration whether the command line or the desktop program asks for it."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from rigcal.app.capture.detections import DETECTION_COUNTER
from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.app.gui_state.calibration import CalibrationState
from rigcal.app.methods.options import BoardOptions, SelfcalMethodOptions
from rigcal.app.services.calibrate import CalibrateOptions, calibrate_session
from rigcal.calib.errors import InputError
from rigcal.calib.io.calibration_yaml import read_calibration, solve_record
from rigcal.testing.report_sessions import shared_session
from rigcal.testing.verdicts import failed_checks

POSES = 8


@pytest.fixture
def session(tmp_path) -> Path:
    """A copy of the shared captured turntable sweep (8 poses, corners stored at capture)."""
    root = tmp_path / "session"
    shutil.copytree(shared_session(poses=POSES)["session"], root)
    return root


def _fail_gates(root: Path, index: int) -> None:
    """Append pose ``index`` again with failed gates: its last line is what counts."""
    s = Session.open(root)
    rec = next(r for r in s.records() if r.index == index)
    rec.ok = False
    rec.gates = {**rec.gates, "failed": ["cam1: blurred"]}
    s.append_record(rec)


def test_a_pose_whose_gates_failed_is_left_out(session):
    _fail_gates(session, 3)
    DETECTION_COUNTER.reset()
    result = calibrate_session(CalibrateOptions(input=str(session), record=False))
    assert DETECTION_COUNTER.count == 0
    assert result.selection.excluded == {3: "failed its gates (cam1: blurred)"}
    assert result.calibration.residuals.views == POSES - 1
    assert "3" not in {v.name for v in result.calibration.views}
    assert solve_record(read_calibration(result.files["calibration"])).views == ("0", "1", "2", "4", "5", "6", "7")


def test_a_rad_axis_gives_the_same_stage_as_a_deg_axis(session, tmp_path):
    """Positions reach the method in SI: the same sweep stored in radians solves to the same axis."""
    deg = calibrate_session(CalibrateOptions(input=str(session), method="handeye", record=False,
                                             out=tmp_path / "deg.yaml")).calibration.extra["stage"]
    meta = yaml.safe_load((session / "session.yaml").read_text())
    meta["plan"]["stage"]["axes"]["A"]["unit"] = "rad"
    (session / "session.yaml").write_text(yaml.safe_dump(meta))
    lines = [json.loads(line) for line in (session / "poses.jsonl").read_text().splitlines()]
    for d in lines:
        d["commanded"] = {k: math.radians(v) for k, v in d["commanded"].items()}
    (session / "poses.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    rad = calibrate_session(CalibrateOptions(input=str(session), method="handeye", record=False,
                                             out=tmp_path / "rad.yaml")).calibration.extra["stage"]
    assert rad["kind"] == "rotary" and rad["poses"] == POSES
    np.testing.assert_allclose(rad["direction_rig"], deg["direction_rig"], atol=1e-9)
    np.testing.assert_allclose(rad["point_rig_m"], deg["point_rig_m"], atol=1e-9)


def test_the_command_line_and_the_desktop_program_give_the_same_parameters(session, tmp_path, capsys):
    _fail_gates(session, 5)
    # seven poses of one sweep: the image's outer regions hold no corner (projection σ above
    # 0.5 px there) and are too few for two halves of four: NOT TRUSTWORTHY, exit 1
    assert main(["calibrate", str(session), "--model", "pinhole4", "--out", str(tmp_path / "cli.yaml"),
                 "--recording", str(tmp_path / "cli.rrd")]) == 1
    text = capsys.readouterr().out
    assert "1 pose(s) left out: 5 failed its gates" in text and "NOT TRUSTWORTHY" in text
    gui = CalibrationState().run(session, method="bundle", model="pinhole4").calibration
    cli = read_calibration(tmp_path / "cli.yaml")
    for cam in ("cam0", "cam1"):
        assert cli.cameras[cam].model.params_dict() == gui.cameras[cam].model.params_dict()  # bit-equal
    assert solve_record(cli).options == solve_record(gui).options
    assert solve_record(cli).views == solve_record(gui).views and "5" not in solve_record(cli).views
    assert {"uncertainty", "cross_validation"} <= failed_checks(cli)
    assert cli.verdict.to_dict() == gui.verdict.to_dict()  # the same verdict, figure for figure


def test_options_of_another_method_are_refused(session):
    with pytest.raises(InputError, match="--method stereo takes BoardOptions, not SelfcalMethodOptions"):
        calibrate_session(CalibrateOptions(input=str(session), method="stereo",
                                           method_options=SelfcalMethodOptions()))
    with pytest.raises(InputError, match="method 'zhang' is unknown"):
        calibrate_session(CalibrateOptions(input=str(session), method="zhang", method_options=BoardOptions()))
