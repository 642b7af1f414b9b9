"""The devices panel's Unlock button: GRBL's alarm lock left without homing, offscreen."""

from __future__ import annotations

import pytest

from rigcal.calib.errors import InputError

from .test_window import connect, wait_jobs


@pytest.fixture
def locked_grbl(tmp_path):
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    emu = GrblEmulator(speedup=20.0, boot_s=0.2, homing=True)  # $22=1: boots locked until homed
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    yield emu, f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
    srv.stop()


def test_unlock_button_leaves_the_alarm_lock_of_a_grbl_stage(qtbot, window, locked_grbl):
    emu, spec = locked_grbl
    dp = window.devices_panel
    connect(qtbot, window, stage=spec)
    assert window.state.devices.stage is not None and emu.state == "Alarm"
    assert dp.unlock.isEnabled() and "$X" not in emu.lines
    dp.unlock.click()
    wait_jobs(qtbot, window)
    assert emu.lines.count("$X") == 1 and emu.state == "Idle" and "$H" not in emu.lines
    window.state.devices.move_to(A=10.0)  # unlocked: the stage moves
    assert float(emu.mpos[0]) == pytest.approx(10.0, abs=0.002)


def test_the_operators_consent_is_for_one_unlock(locked_grbl):
    from rigcal.app.gui_state.devices import DevicesState

    emu, spec = locked_grbl
    d = DevicesState()
    try:
        d.connect_stage(spec)
        assert d.can_unlock and d.stage.allow_unlock is False
        assert d.unlock() == {"A": 0.0}
        assert emu.lines.count("$X") == 1 and emu.state == "Idle"
        assert d.stage.allow_unlock is False  # a later alarm needs the button (or --unlock) again
    finally:
        d.close()


def test_unlock_button_is_off_for_a_stage_without_an_alarm_lock(qtbot, window):
    dp = window.devices_panel
    connect(qtbot, window, stage="sim:turntable?time_scale=0")
    assert window.state.devices.stage is not None and not dp.unlock.isEnabled()
    with pytest.raises(InputError, match="has no alarm lock to leave"):
        window.state.devices.unlock()
