"""The desktop program shows a calibration's verdict as calibration.yaml stores it: the line, the
checks coloured by their result, a green badge only for a pass; the toolbar names the session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration
from rigcal.calib.verdict import Verdict, VerdictCheck

from .test_first_hour import finished_session  # noqa: F401 (the calibrated and validated session)

ACTION = "capture views with the board in the image corners"
FAILING = Verdict([VerdictCheck("fit", 0.07, 0.5, "px", True, "RMS 0.07 px over 812 corners"),
                   VerdictCheck("uncertainty", 47.3, 0.5, "px", False, "1σ 47.3 px in the top-left corner", ACTION,
                                camera="cam0")])
PASSING = Verdict([VerdictCheck("fit", 0.07, 0.5, "px", True, "RMS 0.07 px over 812 corners")])
GREEN, RED = "#2e7d32", "#c62828"


def session_with(src: Path, out: Path, verdict: Verdict | None) -> Path:
    shutil.copytree(src, out)
    path = out / "results" / "calibration.yaml"
    cal = read_calibration(path)
    cal.verdict = verdict
    write_calibration(cal, path)
    return out


def reopen(qtbot, window, session: Path):
    window.open_session(session)
    cp, vp = window.calibrate_panel, window.validate_panel
    qtbot.waitUntil(lambda: "RMS" in cp.status.text() and "stage validation" in vp.verdict.text())
    assert window.error_boxes == []
    return cp, vp


def rows(table) -> list[list[str]]:
    return [[table.item(i, j).text() for j in range(table.columnCount())] for i in range(table.rowCount())]


def test_a_reopened_session_with_a_failing_verdict_shows_it(qtbot, window, finished_session, tmp_path):  # noqa: F811
    cp, vp = reopen(qtbot, window, session_with(finished_session, tmp_path / "session", FAILING))
    assert cp.verdict.text() == FAILING.line()
    assert cp.verdict.text().startswith("NOT TRUSTWORTHY: uncertainty[cam0]") and ACTION in cp.verdict.text()
    assert RED in cp.verdict.styleSheet() and GREEN not in cp.verdict.styleSheet()
    assert cp.verdict_checks.isVisibleTo(cp)
    shown = rows(cp.verdict_checks)
    assert shown == [["fit", "0.07", "0.5", "px", "pass", "RMS 0.07 px over 812 corners", ""],
                     ["uncertainty[cam0]", "47.3", "0.5", "px", "FAIL", "1σ 47.3 px in the top-left corner", ACTION]]
    assert cp.verdict_checks.item(0, 4).background().color().name() == GREEN
    assert cp.verdict_checks.item(1, 4).background().color().name() == RED
    # the stage passes, the calibration does not: the validate panel's badge is not a pass
    assert vp.verdict.text().startswith("FAIL — NOT TRUSTWORTHY: uncertainty[cam0]")
    assert "stage validation pass" in vp.verdict.text() and RED in vp.verdict.styleSheet()
    assert "step_deg" in [r[0] for r in rows(vp.checks)] and all(r[4] == "pass" for r in rows(vp.checks))


def test_a_passing_verdict_is_the_only_green_badge(qtbot, window, finished_session, tmp_path):  # noqa: F811
    cp, vp = reopen(qtbot, window, session_with(finished_session, tmp_path / "session", PASSING))
    assert cp.verdict.text() == "TRUSTWORTHY" and GREEN in cp.verdict.styleSheet()
    assert vp.verdict.text().startswith("PASS — TRUSTWORTHY") and GREEN in vp.verdict.styleSheet()


def test_a_calibration_written_without_a_verdict_says_calibrate_again(qtbot, window, finished_session,  # noqa: F811
                                                                      tmp_path):
    cp, vp = reopen(qtbot, window, session_with(finished_session, tmp_path / "session", None))
    assert "no verdict: calibrate again" in cp.verdict.text() and RED in cp.verdict.styleSheet()
    assert not cp.verdict_checks.isVisibleTo(cp)
    assert vp.verdict.text().startswith("FAIL") and "no verdict: calibrate again" in vp.verdict.text()


@pytest.mark.parametrize("depth", [1, 12])
def test_the_toolbar_names_the_whole_session(qtbot, window, finished_session, tmp_path, monkeypatch,  # noqa: F811
                                            depth):
    """A short path is shown whole; a long one is elided in the middle, keeping the session
    folder's name at its end; the tooltip always holds the whole path."""
    folder = tmp_path.joinpath(*[f"bench-{i:02d}-calibrations" for i in range(depth)]) / "rig-7-left-right"
    folder.parent.mkdir(parents=True)
    shutil.copytree(finished_session, folder)
    monkeypatch.chdir(tmp_path)
    window.resize(1200, 760)
    window.open_session(folder)
    label = window.session_label
    qtbot.waitUntil(lambda: label.toolTip() == f"session {folder.resolve()}")
    full = f"session {folder.relative_to(tmp_path)}"
    text = label.text()
    assert label.fontMetrics().horizontalAdvance(text) <= label.width()
    if depth == 1:
        assert text == full
    else:
        assert text != full and "…" in text
        assert text.startswith("session bench-00") and text.endswith("rig-7-left-right")
    assert label.width() >= label.fontMetrics().horizontalAdvance("session " + "x" * 40)
