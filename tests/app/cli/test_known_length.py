"""A wrong square size scales every length the calibration gives: where the session knows its
rig's baseline (``--known-baseline``, the plan's ``nominal_baseline_m``, or a simulated session's
truth.yaml, in that order), ``rigcal calibrate`` says when the result disagrees with it, and what that means."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rigcal.app.cli import main
from rigcal.testing.report_sessions import shared_session
from rigcal.testing.verdicts import failed_checks

#: the simulated board (30 mm squares, 22 mm markers) described with 25 mm squares
WRONG_TARGET = "charuco:11x8:0.025:0.018333:DICT_5X5_100"


def _calibrate(capsys: pytest.CaptureFixture[str], tmp_path: Path, *extra: str) -> tuple[int, str]:
    """``rigcal calibrate`` of the shared simulated session, written to ``tmp_path``; (status, stdout)."""
    status = _calibrate_status(tmp_path, *extra)
    return status, capsys.readouterr().out


def _not_trustworthy(tmp_path: Path) -> bool:
    """The shared session's calibration was written with a failed verdict that names the
    projection uncertainty: one sweep of 8 poses leaves the outer image regions without a corner."""
    return "uncertainty" in failed_checks(tmp_path / "calibration.yaml")


def _calibrate_status(tmp_path: Path, *extra: str) -> int:
    session = shared_session()["session"]
    return main(["calibrate", str(session), "--out", str(tmp_path / "calibration.yaml"),
                 "--recording", str(tmp_path / "calibration.rrd"), *extra])


def test_a_25_mm_square_given_for_a_30_mm_board_is_reported(capsys: pytest.CaptureFixture[str],
                                                            tmp_path: Path) -> None:
    status, out = _calibrate(capsys, tmp_path, "--target", WRONG_TARGET)
    assert status == 1 and _not_trustworthy(tmp_path) and "NOT TRUSTWORTHY" in out
    assert "warning: baseline" in out
    assert "the plan's nominal_baseline_m" in out
    assert "square size is probably wrong" in out
    assert "ratio 0.83" in out
    # against the plan's nominal 100 mm (the simulated rig's true baseline is 100.2 mm): 25 mm x
    # 100 / 83.47 measured = 29.95 mm, where the truth gave 30.0
    assert "known 100.000 mm" in out
    assert "squares measure about 29.95 mm" in out and "not the 25.00 mm given" in out


def test_json_carries_the_ratio_to_the_known_baseline(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    status, out = _calibrate(capsys, tmp_path, "--target", WRONG_TARGET, "--json")
    check = json.loads(out)["known_baseline"]
    assert status == 1 and _not_trustworthy(tmp_path)
    assert check["ok"] is False and check["source"] == "the plan's nominal_baseline_m"
    assert check["ratio"] == pytest.approx(25 / 30, abs=0.005)
    assert "square size is probably wrong" in check["message"]


def test_the_right_square_size_agrees(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    status, out = _calibrate(capsys, tmp_path, "--json")
    check = json.loads(out)["known_baseline"]
    assert status == 1 and _not_trustworthy(tmp_path) and check["ok"] is True
    assert check["ratio"] == pytest.approx(1.0, abs=0.02)


def test_a_measured_baseline_given_on_the_command_line_wins(capsys: pytest.CaptureFixture[str],
                                                            tmp_path: Path) -> None:
    truth = shared_session()["world"].truth_dict()["rig"]["baseline_m"]
    status, out = _calibrate(capsys, tmp_path, "--json", "--known-baseline", str(truth * 1.1))
    check = json.loads(out)["known_baseline"]
    assert status == 1 and _not_trustworthy(tmp_path)
    assert check["source"] == "--known-baseline" and check["ok"] is False
    assert check["ratio"] == pytest.approx(1 / 1.1, abs=0.02)


def test_a_known_baseline_must_be_a_length(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert _calibrate_status(tmp_path, "--known-baseline", "0") == 2
    assert "--known-baseline" in capsys.readouterr().err
    assert not (tmp_path / "calibration.yaml").exists()
