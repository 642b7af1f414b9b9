"""The desktop program's first hour at the bench, offscreen: every button does what it says,
a reopened session shows what it holds, export and run say where their files went."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from rigcal.testing.verdicts import failed_checks, failed_labels

from .conftest import CAMERA_SPEC, POSES, wait_jobs


def connect(qtbot, window, camera: str = CAMERA_SPEC, stage: str = "sim:turntable") -> None:
    panel = window.devices_panel
    panel.camera_combo.setCurrentText(camera)
    panel.stage_combo.setCurrentText(stage)
    panel.camera_connect.click()
    panel.stage_connect.click()
    wait_jobs(qtbot, window)


def test_open_in_rerun_viewer_starts_the_viewer_on_the_recording(qtbot, window, captured_session, monkeypatch):
    launched: list[Path] = []

    def fake_viewer(recording, launch=launched.append):
        return launch(Path(recording))

    monkeypatch.setattr("rigcal.app.gui.calibrate_panel.open_rerun_viewer", fake_viewer)
    window.open_session(captured_session)
    qtbot.waitUntil(window.calibrate_panel.rerun_button.isEnabled)
    window.calibrate_panel.rerun_button.click()
    assert launched == [captured_session / "recording.rrd"]
    assert window.error_boxes == []


def test_a_failed_plan_edit_takes_the_last_dry_run_away(qtbot, window):
    connect(qtbot, window)
    pp = window.plan_panel
    pp.sim_plan(POSES)
    pp.dry_button.click()
    wait_jobs(qtbot, window)
    assert "every pose within" in pp.dry_text.text()
    pp.set_text("steps: [not a plan")
    assert pp.plan_status.text().startswith("invalid")
    assert "every pose within" not in pp.dry_text.text()


@pytest.fixture(scope="session")
def finished_session(captured_session, tmp_path_factory) -> Path:
    """The captured session, calibrated and validated as the panels would (no Qt)."""
    from rigcal.app.gui_state.calibration import CalibrationState
    from rigcal.app.gui_state.validation import ValidationState

    out = tmp_path_factory.mktemp("finished") / "session"
    shutil.copytree(captured_session, out)
    CalibrationState().run(out)
    ValidationState().validate(out)
    return out


def test_a_reopened_session_shows_everything_it_holds(qtbot, window, finished_session, monkeypatch):
    monkeypatch.chdir(finished_session.parent)  # paths shown as a person started it: session/results/…
    window.open_session(finished_session)
    cp, vp, pp = window.calibrate_panel, window.validate_panel, window.plan_panel
    qtbot.waitUntil(lambda: "RMS" in cp.status.text())
    assert "no calibration yet" not in cp.status.text()
    assert cp.params.rowCount() > 0
    assert "cam0: RMS" in cp.rms.text() and "baseline" in cp.rms.text()
    assert cp.views.rowCount() == POSES
    assert [cp.views.item(i, 0).text() for i in range(POSES)] == [str(i) for i in range(POSES)]
    assert cp.view_choice.count() == POSES
    from rigcal.app.output.report.verdicts import session_verdict
    from rigcal.calib.io.calibration_yaml import read_calibration

    stored = read_calibration(finished_session / "results" / "calibration.yaml").verdict
    assert cp.verdict.text() == session_verdict(stored).line  # the file's verdict, as it is stored
    assert vp.verdict.text().startswith("PASS" if stored is not None and stored.passed else "FAIL")
    assert "stage validation pass" in vp.verdict.text()
    assert cp.method.currentText() == "stereo"  # the method the session was calibrated with
    assert vp.checks.rowCount() >= 4
    assert "step_deg" in [vp.checks.item(i, 0).text() for i in range(vp.checks.rowCount())]
    assert pp.plan_status.text().startswith("valid:") and f"{POSES} captures" in pp.plan_status.text()
    assert set(pp.heatmaps) == {"cam0", "cam1"}
    assert not pp.heatmaps["cam0"].pixmap().isNull()
    assert pp.poses.rowCount() == POSES
    assert [pp.poses.item(i, 2).text() for i in range(POSES)] == ["pass"] * POSES
    assert pp.poses.item(0, 3).text().startswith("cam0 ")
    assert window.error_boxes == []
    folder = os.environ.get("RIGCAL_SCREENSHOTS")  # docs/screenshots: the reopened session's panels
    if folder:
        window.resize(1200, 760)
        Path(folder).mkdir(parents=True, exist_ok=True)
        for panel, name in ((pp, "plan"), (cp, "calibrate"), (vp, "validate_export")):
            window.tabs.setCurrentWidget(panel)
            window.repaint()
            assert window.grab().save(str(Path(folder) / f"reopened_{name}.png"), "PNG", 0)


def test_export_goes_on_past_a_format_that_fails_and_says_which(qtbot, window, finished_session, monkeypatch):
    import rigcal.calib.io.formats as formats
    from rigcal.app.gui_state.validation import ValidationState

    real = formats.write_any

    def kalibr_breaks(cal, fmt, *args, **kwargs):
        if fmt == "kalibr":
            raise OSError("disk full")
        return real(cal, fmt, *args, **kwargs)

    monkeypatch.setattr(formats, "write_any", kalibr_breaks)
    vp = window.validate_panel
    vp.val = ValidationState()  # in this process, where the failing writer is
    window.open_session(finished_session)
    qtbot.waitUntil(vp.export_button.isEnabled)
    for cb in vp.formats.values():
        cb.setChecked(True)
    vp.export_button.click()
    wait_jobs(qtbot, window)
    listed = [vp.written.item(i).text() for i in range(vp.written.count())]
    assert "kalibr FAILED: disk full" in listed
    written = [f for f in listed if "FAILED" not in f and "refitted" not in f]
    assert any(f.endswith(".json") for f in written)  # json comes after kalibr, and was written
    assert all(Path(f).is_file() for f in written)
    assert "failed: kalibr" in vp.export_status.text()
    assert window.error_boxes == []


def test_run_without_a_session_asks_where_offering_the_data_folder(qtbot, window, user_dirs, tmp_path, monkeypatch):
    from PySide6.QtWidgets import QFileDialog

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    asked: list[str] = []
    answer = {"path": ""}

    def dialog(parent, title, proposed, *args, **kwargs):
        asked.append(proposed)
        return answer["path"], ""

    monkeypatch.setattr(QFileDialog, "getSaveFileName", staticmethod(dialog))
    connect(qtbot, window)
    pp = window.plan_panel
    pp.sim_plan(POSES)
    pp.run_button.click()  # cancelled: nothing runs, nothing is created
    wait_jobs(qtbot, window)
    assert len(asked) == 1
    proposed = Path(asked[0])
    assert proposed.parent == user_dirs["data"] / "rigcal" / "sessions"
    assert proposed.name.startswith("session-")
    assert list(work.iterdir()) == [] and not proposed.exists()

    answer["path"] = str(tmp_path / "bench" / "first")
    pp.run_button.click()
    wait_jobs(qtbot, window)
    assert window.error_boxes == []
    assert (tmp_path / "bench" / "first" / "session.yaml").is_file()
    assert list(work.iterdir()) == []


def test_every_button_says_what_it_does(window):
    from PySide6.QtWidgets import QAbstractButton

    buttons = [b for b in window.findChildren(QAbstractButton) if b.text()]
    silent = [b.text() for b in buttons if not b.toolTip().strip()]
    assert buttons and silent == []


def test_an_empty_views_table_has_a_named_header(window):
    views = window.calibrate_panel.views
    assert views.rowCount() == 0
    assert [views.horizontalHeaderItem(c).text() for c in range(views.columnCount())] == ["view"]


def test_the_validation_box_reads_as_a_person_would_read_it(qtbot, window, finished_session):
    import yaml

    window.resize(1200, 760)
    window.open_session(finished_session)
    vp = window.validate_panel
    window.tabs.setCurrentWidget(vp)
    qtbot.waitUntil(lambda: "stage validation pass" in vp.verdict.text())
    shown = vp.report.toPlainText()
    stored = yaml.safe_load((finished_session / "results" / "validation.yaml").read_text(encoding="utf-8"))
    # every stage check passes, but the six poses' calibration is NOT TRUSTWORTHY: the box says FAIL
    # and names what the calibration's verdict failed
    assert stored["pass"] is True and stored["ok"] is False
    assert [vp.checks.item(i, 4).text() for i in range(vp.checks.rowCount())] == ["pass"] * 5
    assert failed_checks(stored) == {"coverage", "uncertainty", "rig_uncertainty", "cross_validation"}
    assert vp.verdict.text().startswith("FAIL — NOT TRUSTWORTHY: ")
    assert all(label in vp.verdict.text() for label in failed_labels(stored))
    assert "Result: FAIL" in shown
    assert "**" not in shown and "|---" not in shown and "| check |" not in shown
    assert "step_deg" in shown  # the checks' table is a table
    assert "largest |measured − commanded| turn of one step" in shown  # one cell, not split at its "|"
    fm = vp.checks.fontMetrics()
    for i in range(vp.checks.rowCount()):
        name = vp.checks.item(i, 0).text()
        assert fm.horizontalAdvance(name) <= vp.checks.columnWidth(0), f"{name} is cut"


def test_the_report_button_writes_the_report_page(qtbot, window, finished_session, tmp_path):
    out = tmp_path / "session"
    shutil.copytree(finished_session, out)
    window.open_session(out)
    vp = window.validate_panel
    qtbot.waitUntil(vp.report_button.isEnabled)
    vp.report_button.click()
    wait_jobs(qtbot, window, 300)
    assert window.error_boxes == []
    page = out / "results" / "report.html"
    assert page.is_file() and "<html" in page.read_text(encoding="utf-8")[:2000].lower()
    assert vp.report_status.text().startswith("report written to")


def test_the_coverage_heatmap_has_a_colour_scale(qtbot, window, finished_session):
    import numpy as np
    import yaml

    window.open_session(finished_session)
    pp = window.plan_panel
    qtbot.waitUntil(lambda: "cam0" in pp.scales)
    cov = yaml.safe_load((finished_session / "results" / "coverage.yaml").read_text())
    top = int(np.max(cov["cameras"]["cam0"]["heatmap"]))
    assert f"0 (dark) … {top} (yellow)" in pp.scales["cam0"].text()
    assert "corners per cell" in pp.scales["cam0"].text()
    bar = pp.scales["cam0"].parentWidget().findChildren(type(pp.scales["cam0"]))
    scale_bars = [w for w in bar if w.pixmap() is not None and not w.pixmap().isNull()
                  and w.pixmap().height() < 20]
    assert scale_bars
    img = scale_bars[0].pixmap().toImage()
    dark, bright = img.pixelColor(0, 0), img.pixelColor(img.width() - 1, 0)
    assert dark.lightness() < bright.lightness()


def test_the_calibrate_panel_offers_the_command_line_options(qtbot, window, captured_session, tmp_path):
    from rigcal.calib.io.calibration_yaml import read_calibration

    out = tmp_path / "session"
    shutil.copytree(captured_session, out)
    window.open_session(out)
    cp = window.calibrate_panel
    cp.method.setCurrentText("stereo")
    cp.model.setCurrentText("pinhole")  # the five-term lens, k3 among them (auto may choose fewer)
    assert cp.fix.isEnabled() and cp.outliers.isEnabled() and cp.fix_aspect.isEnabled()
    assert "start value" in cp.fix.toolTip() and cp.outliers.toolTip()
    cp.fix.setText("k3")
    cp.outliers.setCurrentText("keep")
    cp.detector.setCurrentText("sb")  # the chessboard detector, refused for this ChArUco board
    qtbot.waitUntil(cp.run_button.isEnabled)
    cp.run_button.click()
    wait_jobs(qtbot, window)
    assert len(window.error_boxes) == 1 and "'sb' applies to chessboards only" in window.error_boxes[0].text()
    window.error_boxes.clear()
    cp.detector.setCurrentText("auto")
    cp.run_button.click()
    wait_jobs(qtbot, window)
    assert [b.text() for b in window.error_boxes] == []
    assert ", 0 outliers" in cp.status.text()  # kept: plain least squares
    cal = read_calibration(out / "results" / "calibration.yaml")
    for cam in cal.cameras.values():
        assert cam.model.params_dict()["k3"] == 0.0  # held at its start value
    k3_rows = [cp.params.item(i, 3).text() for i in range(cp.params.rowCount()) if cp.params.item(i, 1).text() == "k3"]
    assert k3_rows and all(s == "–" for s in k3_rows)  # no uncertainty for a held parameter


def test_the_dry_run_estimate_is_the_run_it_announces(qtbot, window, tmp_path):
    connect(qtbot, window)
    pp = window.plan_panel
    pp.sim_plan(POSES)
    pp.dry_button.click()
    wait_jobs(qtbot, window)
    text = pp.dry_text.text()
    assert "estimate: moves" in text and "from the stage's own speeds and accelerations" in text
    assert "settle" in text and "per pose" in text
    pp.run(str(tmp_path / "session"))
    wait_jobs(qtbot, window)
    took = window.state.run.progress.summary["duration_s"]
    pp.dry_button.click()  # the session is open now: its poses measure capture and detection
    wait_jobs(qtbot, window)
    text = pp.dry_text.text()
    assert f"measured over {POSES - 1} poses of the open session" in text
    estimated = float(text.split("(")[1].split(" s)")[0])
    assert 0.5 * took <= estimated <= 2.0 * took, (estimated, took, text)


def test_views_sort_in_numeric_order():
    from rigcal.app.gui_state.calibration import natural_key

    assert sorted(["10", "2", "1", "0", "left"], key=natural_key) == ["0", "1", "2", "10", "left"]


def test_rigcal_gui_session_shows_the_session_s_plan_not_the_last_plan_file(qtbot, user_dirs, gui_log, sim_world,
                                                                           finished_session, tmp_path):
    from rigcal.app.gui.main import make_window
    from rigcal.app.gui_state.settings import Settings, save_settings, settings_path

    other = tmp_path / "other-plan.yaml"
    other.write_text("camera: sim:stereo\nposes:\n  - {}\n", encoding="utf-8")
    save_settings(Settings(plan_path=str(other)), settings_path())
    w = make_window(settings_path(), session=str(finished_session), reopen=False)
    qtbot.addWidget(w)
    try:
        qtbot.waitUntil(lambda: "stage validation pass" in w.validate_panel.verdict.text())
        assert f"valid: {POSES} captures" in w.plan_panel.plan_status.text()
        assert "RMS" in w.calibrate_panel.status.text()
    finally:
        w.state.close()
