"""The desktop program's capture path (state objects, no Qt): a resume continues the session's
one recording, and refuses a stage that lost its reference."""

from __future__ import annotations

import pytest

from rigcal.app.capture.session import Session
from rigcal.app.capture.stage_reference import StageReferenceError
from rigcal.app.gui_state.app_state import AppState
from rigcal.app.gui_state.settings import Settings

from .conftest import CAMERA_SPEC


@pytest.fixture
def state(tmp_path, sim_world):
    s = AppState(Settings(), tmp_path / "settings.yaml")
    yield s
    s.close()


def _stage_rows(path) -> int:
    from rerun.chunk import RrdReader

    return sum(c.num_rows for c in RrdReader(str(path)).stream() if str(c.entity_path) == "/stage/A")


def test_resume_from_the_desktop_program(state, tmp_path, sim_world):
    from rigcal.app.demos.turntable import demo_plan

    state.devices.connect_camera(CAMERA_SPEC)
    state.devices.connect_stage("sim:turntable?time_scale=0")
    plan = state.plan.set_mapping(demo_plan(sim_world, 3))
    out = tmp_path / "s"
    assert state.run.run(plan, out)["captured"] == 3
    lines = (out / "poses.jsonl").read_text().splitlines(keepends=True)
    (out / "poses.jsonl").write_text("".join(lines[:1]))  # as if stopped after the first pose
    stage = sim_world.stage
    at = dict(stage.position())
    stage.power_cycle()
    with pytest.raises(StageReferenceError, match=f"machine position of A was {at['A']:g}, is now 0"):
        state.run.run(plan, out, resume=True)
    summary = state.run.run(plan, out, resume=True, home=True)  # the "Re-home and continue" button
    assert summary["state"] == "done" and summary["captured"] == 2 and summary["skipped"] == 1
    assert summary["notes"] == [f"sim:turntable re-homed after machine position of A was "
                                f"{at['A']:g}, is now 0: machine origin restored by its homing switches"]
    assert len(Session.open(out).records()) == 3
    assert sorted(p.name for p in out.glob("*.rrd")) == ["recording.rrd"]
    assert _stage_rows(out / "recording.rrd") == 3 + 2


def test_a_refused_continue_offers_re_homing(qtbot, window, captured_session, monkeypatch):
    from .test_window import wait_jobs

    panel = window.plan_panel
    window.open_session(captured_session)
    calls = []

    def refuse(plan, path, resume=False, home=False):
        calls.append(home)
        if not home:
            raise StageReferenceError("sim:turntable is not referenced as when the session was captured")
        return {"state": "done", "captured": 0}

    monkeypatch.setattr(window.state.run, "run", refuse)
    window.refresh()
    assert window.state.session is not None and panel.continue_button.isEnabled()
    assert not panel.rehome_button.isEnabled()
    panel.continue_button.click()
    wait_jobs(qtbot, window)
    assert calls == [False] and panel.rehome_button.isEnabled()
    panel.rehome_button.click()
    wait_jobs(qtbot, window)
    assert calls == [False, True] and not panel.rehome_button.isEnabled()


def test_dry_run_says_which_limits_it_checked(state):
    state.plan.set_text("schema_version: 1\nstage: {device: sim:turntable, axes: {A: {unit: deg, min: -90, max: 90}}}\n"
                        "poses:\n  - sweep: {A: [-20, 20, 10]}\n")
    alone = state.plan.dry_run(state.devices)
    assert alone.limits_checked == "plan stage.axes only (no stage connected)" and alone.limits == {}
    state.devices.connect_stage("sim:turntable")
    dry = state.plan.dry_run(state.devices)
    assert dry.limits_checked == "sim:turntable soft limits"
    assert dry.limits == {"A": "A [-360, 360] deg"}  # the simulated turntable's own limits
