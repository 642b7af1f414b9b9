"""GRBL faults as real firmware makes them: critical alarms and their reset timing, a lost status
reply, a noise line, a controller that falls silent; and the stage's reference across a power cycle."""

from __future__ import annotations

import time

import pytest

from rigcal.drivers.grbl import GrblAlarmError, GrblStage, GrblTimeoutError
from rigcal.drivers.sim.grbl_emulator import GrblEmulator

SPEEDUP = 50.0


def talk(emu: GrblEmulator, data: bytes, advance_s: float = 0.0) -> list[str]:
    with emu.lock:
        emu.receive(data)
        if advance_s:
            emu._t0 -= advance_s / emu.speedup  # let emulated time pass
        emu.tick()
        return [s for s in emu.take_output().decode().split("\r\n") if s]


# -- alarms ----------------------------------------------------------------------------------------
def test_emulator_discards_a_reset_sent_before_reset_to_continue():
    emu = GrblEmulator(speedup=1.0, boot_s=0.0, homing=True, settings={20: 1}, critical_delay_s=5.0)
    talk(emu, b"")
    talk(emu, b"$X\n")
    assert talk(emu, b"G53 G1 X10 F100\n") == ["ALARM:2"]  # X10 > 0: beyond GRBL's machine space
    assert talk(emu, b"\x18") == [] and emu.discarded_resets == 1 and emu.state == "Alarm"
    assert talk(emu, b"", advance_s=5.0) == ["[MSG:Reset to continue]"]
    out = talk(emu, b"\x18")
    assert out == ["ok", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"] and emu.soft_resets == 1


def test_a_soft_limit_alarm_is_reset_after_grbl_asks_and_keeps_its_messages(serve, grbl_opts):
    # the controller's travel shrank after the driver read it: GRBL raises ALARM:2 itself
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, homing=True, settings={20: 1, 130: 200.0},
                       critical_delay_s=0.3 * SPEEDUP)  # 0.3 s of wall time until the message
    srv = serve(emu)
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    try:
        st.home()
        emu.settings[130] = 10.0
        with pytest.raises(GrblAlarmError) as e:
            st.move_to(A=-50.0)
        msg = str(e.value)
        assert e.value.code == 2 and "Soft limit alarm" in msg
        assert "Reset to continue" in msg and "'$H'|'$X' to unlock" in msg
        assert "rigcal capture --resume SESSION --home" in msg  # homing is enabled ($22=1)
        assert emu.discarded_resets == 0 and emu.soft_resets == 1
        t_msg = next(t for t, line in st.link.log.lines if line == "[MSG:Reset to continue]")
        t_reset = next(t for t, b in st.link.log.written if b == b"\x18")
        assert t_reset >= t_msg
        assert emu.mpos[0] == pytest.approx(-1.0) and emu.state == "Alarm"  # position kept, locked
        assert b"$X" not in st.link.log.written_bytes()
    finally:
        st.close()


def test_a_hard_limit_keeps_check_limits_and_names_unlock_when_homing_is_off(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, settings={21: 1}, reset_on_open=False,
                       critical_delay_s=0.2 * SPEEDUP)
    srv = serve(emu)
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    try:
        emu.inject_alarm(code=1, at_fraction=0.5)
        with pytest.raises(GrblAlarmError) as e:
            st.move_to(A=90.0)
        msg = str(e.value)
        assert e.value.code == 1 and "Check Limits" in e.value.messages and "Check Limits" in msg
        assert "Homing is disabled ($22=0)" in msg and "rigcal capture --resume SESSION --unlock" in msg
        assert "--home" not in msg and emu.discarded_resets == 0
        with pytest.raises(GrblAlarmError, match="--unlock"):
            st.move_to(A=10.0)
        assert b"$X" not in st.link.log.written_bytes()
    finally:
        st.close()
    # what the message says works: the operator's unlock
    again = GrblStage(srv.path, allow_unlock=True, **grbl_opts)
    again.open()
    try:
        assert b"$X\n" in again.link.log.written_bytes()
        again.move_to(A=10.0)
        assert again.position() == {"A": 10.0}
    finally:
        again.close()


# -- lost replies, noise, silence ------------------------------------------------------------------
@pytest.fixture
def stage(grbl_emu, serve, grbl_opts):
    srv = serve(grbl_emu)
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    st.srv = srv
    yield st
    st.close()


def test_one_lost_status_reply_is_asked_for_again(stage, grbl_emu):
    stage.srv.arm(b"X90.000 F500.000\n?", drop_lines=1)  # the first report after the move line
    stage.move_to(A=90.0)
    assert stage.lost_status_replies == 1 and grbl_emu.soft_resets == 0
    assert stage.position() == {"A": 90.0}
    stage.srv.arm(b"?", drop_lines=1)
    assert stage.position() == {"A": 90.0} and stage.lost_status_replies == 2


def test_one_garbage_line_is_skipped(stage, grbl_emu):
    stage.srv.arm(b"X300.000", garbage=b"\xfe\x8f#\x07\n")
    stage.move_to(A=300.0)
    assert stage.garbage_lines == 1 and grbl_emu.soft_resets == 0
    assert stage.position() == {"A": 300.0} and grbl_emu.mpos[0] == pytest.approx(300.0)


@pytest.mark.parametrize("trigger", [b"X200.000", b"F100.000\n?"], ids=["after the move line", "mid-move"])
def test_a_silent_controller_is_given_up_on_within_one_timeout(grbl_emu, serve, grbl_opts, trigger):
    opts = {**grbl_opts, "timeout_s": 0.8}
    srv = serve(grbl_emu)
    st = GrblStage(srv.path, feed=100.0, **opts)  # a 200 deg move takes 2.4 s of wall time
    st.open()
    try:
        srv.arm(trigger, mute=True)
        t0 = time.monotonic()
        with pytest.raises(GrblTimeoutError):
            st.move_to(A=200.0)
        ratio = (time.monotonic() - t0) / st.timeout_s
        assert 0.9 <= ratio <= 1.3, ratio
        assert st.link.log.written[-1][1] == b"!"  # the hold went out
        time.sleep(0.05)
        assert grbl_emu.state.startswith("Hold") and grbl_emu.mpos[0] < 200.0
    finally:
        st.close()


# -- reference -------------------------------------------------------------------------------------
def test_reference_before_and_after_a_power_cycle(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, reset_on_open=False)
    srv = serve(emu)
    st = GrblStage(srv.path, axes={"A": {"unit": "rad", "min": -7, "max": 7}}, **grbl_opts)
    st.open()
    try:
        st.command("G10 L2 P1 X90")  # a work offset of 90 deg (EEPROM)
        st.move_to(A=0.5)
        before = st.reference()
        assert before.controller == "[VER:1.1h.20190825:] [OPT:V,15,128]" and not before.homed
        assert before.machine_position["A"] == pytest.approx(0.5, abs=1e-4)
        assert before.work_offset["A"] == pytest.approx(1.5707963, abs=1e-6)  # in the axis unit
    finally:
        st.close()
    emu.power_cycle()
    st.open()
    try:
        after = st.reference()
        assert after.machine_position == {"A": 0.0} and after.work_offset == before.work_offset
        (diff,) = before.differences(after)  # 0.5 rad is 28.648 deg on the wire: 0.500002 back
        assert diff.startswith("machine position of A was 0.5") and diff.endswith(", is now 0")
    finally:
        st.close()


def test_reference_says_homed_until_a_power_cycle(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, homing=True, reset_on_open=False)
    srv = serve(emu)
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    try:
        assert not st.reference().homed
        st.home()
        homed = st.reference()
        assert homed.homed and homed.machine_position == {"A": -1.0}  # $27 pull-off from the switch
        st.move_to(A=-20.0)
        st.stop()  # our own hold and flush keep the position, and the homing
        assert st.reference().homed
    finally:
        st.close()
    emu.power_cycle()
    st.open()
    try:
        now = st.reference()
        assert not now.homed and "the stage was homed and is not any more (power cycle or reset)" in \
            homed.differences(now)
    finally:
        st.close()
