"""The desktop program's first hour at the bench, offscreen: every button does what it says,
a reopened session shows what it holds, export and run say where their files went."""

from __future__ import annotations

from pathlib import Path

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
