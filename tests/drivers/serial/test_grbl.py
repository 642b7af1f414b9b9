"""GRBL 1.1 driver against the emulator on a pty: protocol, motion, alarms and every transport fault."""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest

from rigcal.drivers.errors import DeviceDisconnectedError, DeviceNotFoundError, SoftLimitError
from rigcal.drivers.grbl import (
    GRBL_ALARMS,
    GRBL_ERRORS,
    GrblAlarmError,
    GrblCommandError,
    GrblProtocolError,
    GrblResetError,
    GrblStage,
    GrblStoppedError,
    GrblTimeoutError,
    parse_status,
)
from rigcal.drivers.protocols import Stage
from rigcal.drivers.sim.grbl_emulator import GrblEmulator, _Segment
from rigcal.drivers.sim.pty_server import TcpServer
from rigcal.drivers.specs import open_stage

SPEEDUP = 50.0


def g1_words(written: bytes) -> list[dict[str, float]]:
    """The axis words of every G1 line written."""
    out = []
    for line in written.split(b"\n"):
        text = line.decode("ascii", errors="replace")
        if " G1 " in f" {text} ":
            out.append({k: float(v) for k, v in re.findall(r"([XYZ])(-?[0-9.]+)", text)})
    return out


@pytest.fixture
def grbl_srv(grbl_emu, serve):
    return serve(grbl_emu)


@pytest.fixture
def stage(grbl_srv, grbl_opts):
    st = GrblStage(grbl_srv.path, **grbl_opts)
    st.open()
    yield st
    st.close()


def test_status_reports_parse_machine_and_work_positions():
    st = parse_status("<Run|MPos:1.500,-2.000,3.250|FS:500,0>")
    assert st.state == "Run" and st.mpos == {"X": 1.5, "Y": -2.0, "Z": 3.25} and st.feed == 500.0
    hold = parse_status("<Hold:0|WPos:1.000,1.000,1.000|FS:0,0|WCO:0.500,-1.000,2.000>")
    assert (hold.state, hold.sub) == ("Hold", "0") and hold.mpos == {"X": 1.5, "Y": 0.0, "Z": 3.0}
    assert parse_status("ok") is None and parse_status("<Idle|MPos:a,b,c>") is None


def test_codes_decode_to_the_documented_messages():
    e = GrblCommandError("grbl:test", 22, "G1 X1")
    assert e.code == 22 and "Feed rate has not yet been set or is undefined." in str(e)
    a = GrblAlarmError("grbl:test", 1)
    assert "Hard limit has been triggered." in str(a)
    assert len(GRBL_ERRORS) == 36 and sorted(GRBL_ALARMS) == list(range(1, 10))


def test_open_waits_for_the_banner_of_the_reset_and_reads_version_and_settings(grbl_emu, serve, grbl_opts):
    srv = serve(grbl_emu)
    st = open_stage(f"grbl:{srv.pts_path}", **grbl_opts)
    assert isinstance(st, Stage)
    st.open()
    try:
        assert st.banner == "Grbl 1.1h ['$' for help]"
        assert st.version.startswith("[VER:1.1h")
        assert st.settings[110] == 500.0 and st.settings[22] == 0 and len(st.settings) == 34
        assert srv.opens == 1 and grbl_emu.hardware_resets == 2  # power-up, then the open
        assert b"\x18" not in st.link.log.written_bytes()  # the banner of the open sufficed
    finally:
        st.close()


def test_a_missed_banner_is_asked_for_with_a_soft_reset(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, reset_on_open=False)
    time.sleep(0.5 / SPEEDUP * 3)
    srv = serve(emu)
    time.sleep(0.05)  # the banner went out before anyone listened
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    try:
        written = st.link.log.written_bytes()
        assert written.startswith(b"\r\n\r\n\x18") and emu.soft_resets == 1
        assert st.banner.startswith("Grbl 1.1")
    finally:
        st.close()


def test_absolute_move_completes_by_status_polling(stage, grbl_emu):
    t0 = time.monotonic()
    stage.move_to(A=90.0)
    elapsed = time.monotonic() - t0
    assert stage.position() == {"A": 90.0}
    assert grbl_emu.mpos[0] == pytest.approx(90.0)
    assert "G21 G90 G53 G1 X90.000 F500.000" in grbl_emu.lines
    # the move lasts what the trapezoidal profile says (500 mm/min, 10 mm/s²), scaled
    duration = _Segment(np.zeros(1), np.ones(1), 90.0, 0.0, 500 / 60, 10.0, 0.0).duration
    assert duration == pytest.approx(90 / (500 / 60) + (500 / 60) / 10.0)
    assert elapsed >= duration / SPEEDUP
    assert len(stage.poll_times) >= 3
    stage.move_to(A=-12.345)
    assert stage.position()["A"] == pytest.approx(-12.345)


def test_axes_map_onto_letters_with_scale(grbl_emu, serve, grbl_opts):
    srv = serve(grbl_emu)
    axes = {"A": {"unit": "deg", "min": -180, "max": 180, "letter": "Z", "scale": 2.0},
            "X": {"unit": "mm", "min": 0, "max": 100}}
    st = GrblStage(srv.path, axes=axes, **grbl_opts)
    st.open()
    try:
        st.move_to(A=10.0, X=5.0)
        assert grbl_emu.mpos.tolist() == pytest.approx([5.0, 0.0, 20.0])
        assert st.position() == pytest.approx({"A": 10.0, "X": 5.0})
        assert st.axes["A"].unit == "deg" and st.axes["X"].max == 100
    finally:
        st.close()


def test_character_counting_never_overflows_the_rx_buffer(stage, grbl_emu):
    lines = [f"G21 G90 G1 X{0.01 * i:.3f} Y{0.02 * i:.3f} Z{0.005 * i:.3f} F4000" for i in range(1, 41)]
    stage._stream(lines, timeout_s=2.0)
    assert grbl_emu.rx_overflows == 0
    assert 100 < grbl_emu.max_rx_fill <= 127  # the buffer was used, never overfilled
    assert grbl_emu.lines[-40:] == lines


def test_without_counting_the_same_lines_overflow(stage, grbl_emu):
    # the control experiment: the same 40 lines written at once lose bytes in GRBL's buffer
    lines = [f"G21 G90 G1 X{0.01 * i:.3f} Y{0.02 * i:.3f} Z{0.005 * i:.3f} F4000" for i in range(1, 41)]
    stage.link.write("".join(line + "\n" for line in lines).encode())
    time.sleep(0.2)
    assert grbl_emu.rx_overflows > 0


def test_soft_limits_are_checked_before_anything_is_written(stage):
    before = len(stage.link.log.written)
    for bad in ({"A": 360.5}, {"A": -1000.0}, {"A": float("nan")}, {"B": 1.0}):
        with pytest.raises(SoftLimitError):
            stage.move_to(**bad)
    assert len(stage.link.log.written) == before


def test_error_replies_raise_with_the_documented_message(stage):
    with pytest.raises(GrblCommandError) as e:
        stage.command("G1 X1")  # no feed rate yet: error:22
    assert e.value.code == 22 and "Undefined feed rate" in str(e.value)
    with pytest.raises(GrblCommandError) as e:
        stage.command("$Q")
    assert e.value.code == 3


def test_homing_enabled_boots_locked_and_home_unlocks(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, homing=True, homing_s=2.0)
    srv = serve(emu)
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    try:
        assert "[MSG:'$H'|'$X' to unlock]" in st.messages and emu.state == "Alarm"
        with pytest.raises(GrblAlarmError, match="home"):
            st.move_to(A=10.0)
        with pytest.raises(GrblAlarmError, match="rigcal capture --resume SESSION --unlock"):
            st.unlock()
        written = st.link.log.written_bytes()
        assert b"G1" not in written and b"$X" not in written
        st.home()
        assert b"$H\n" in st.link.log.written_bytes() and emu.state == "Idle"
        st.move_to(A=10.0)
        assert st.position() == {"A": 10.0}
    finally:
        st.close()


def test_unlock_is_sent_only_when_allowed(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, homing=True)
    srv = serve(emu)
    st = GrblStage(srv.path, allow_unlock=True, **grbl_opts)
    st.open()
    try:
        assert b"$X\n" in st.link.log.written_bytes() and emu.state == "Idle"
    finally:
        st.close()


def test_alarm_in_the_middle_of_a_move(stage, grbl_emu):
    grbl_emu.inject_alarm(code=1, at_fraction=0.5)
    with pytest.raises(GrblAlarmError) as e:
        stage.move_to(A=90.0)
    assert e.value.code == 1 and "Hard limit has been triggered" in str(e.value)
    assert 0.0 < grbl_emu.mpos[0] < 90.0  # it stopped where the limit tripped
    assert stage.link.log.written_bytes().endswith(b"\x18")  # GRBL asks for a reset to continue
    n = len(stage.link.log.written)
    with pytest.raises(GrblAlarmError, match="locked"):
        stage.move_to(A=10.0)
    assert b"G1" not in b"".join(b for _, b in stage.link.log.written[n:])


def test_no_reply_times_out_and_holds_the_motion(stage, grbl_emu, grbl_srv):
    stage.move_to(A=1.0)
    stage.feed = 100.0  # 2.4 s of real time at this speed-up: longer than the timeout
    grbl_srv.arm(b"X200.000", mute=True)
    t0 = time.monotonic()
    with pytest.raises(GrblTimeoutError):
        stage.move_to(A=200.0)
    elapsed = time.monotonic() - t0
    assert stage.timeout_s <= elapsed <= 4 * stage.timeout_s + 1.0
    after_g1 = stage.link.log.written_bytes().split(b"X200.000")[1]
    assert b"!" in after_g1  # feed hold sent after the silent line
    time.sleep(0.05)
    assert grbl_emu.state.startswith("Hold")  # the emulator did stop
    assert grbl_emu.mpos[0] < 200.0 and 0x21 in grbl_emu.realtime


def test_partial_lines_are_reassembled(stage, grbl_emu, grbl_srv):
    faults = grbl_srv.faults
    faults.split_lines, faults.split_pause_s = True, 0.02
    stage.move_to(A=30.0)
    assert stage.position() == {"A": 30.0}


def test_a_burst_of_garbage_is_a_protocol_error_that_stops_motion(stage, grbl_emu, grbl_srv):
    # one noise line is skipped (test_grbl_recovery); four in a row are not a GRBL board talking
    stage.move_to(A=1.0)
    grbl_srv.arm(b"X300.000", garbage=b"\xfe\n\x8f\n#\x07\n\xfa\xfb\n")
    with pytest.raises(GrblProtocolError, match="unexpected"):
        stage.move_to(A=300.0)
    tail = stage.link.log.written_bytes().split(b"X300.000")[1]
    assert tail.index(b"!") < tail.index(b"\x18")  # hold first, then flush
    assert grbl_emu.state == "Idle" and grbl_emu.mpos[0] < 300.0
    assert grbl_emu.soft_resets == 1 and not any("ALARM" in line for _, line in stage.link.log.lines)
    stage.move_to(A=5.0)  # and it goes on working
    assert stage.position() == {"A": 5.0}


def test_slow_replies_within_the_timeout_work_and_beyond_it_time_out(stage, grbl_emu, grbl_srv):
    faults = grbl_srv.faults
    faults.delay_s = 0.1
    stage.move_to(A=20.0)
    assert stage.position() == {"A": 20.0}
    faults.delay_s = stage.timeout_s * 2
    with pytest.raises(GrblTimeoutError):
        stage.position()


def test_an_unexpected_reset_banner_raises_and_position_is_not_trusted(stage, grbl_emu):
    grbl_emu.inject_reset(after_s=2.0)
    with pytest.raises(GrblResetError, match="reset unexpectedly"):
        stage.move_to(A=300.0)
    time.sleep(0.02)
    assert grbl_emu.hardware_resets == 3 and grbl_emu.mpos[0] == 0.0


def test_port_disappearing_and_coming_back(stage, grbl_emu, grbl_srv):
    srv = grbl_srv
    stage.move_to(A=45.0)
    srv.unplug()
    t0 = time.monotonic()
    with pytest.raises(DeviceDisconnectedError):
        stage.move_to(A=50.0)
    assert time.monotonic() - t0 <= stage.timeout_s + 1.0
    threading.Timer(0.2, srv.replug).start()
    # the board rebooted (USB power): the driver reconnects and says the position is lost
    with pytest.raises(GrblResetError, match="reconnected"):
        stage.move_to(A=50.0)
    assert stage.reconnects == 1 and srv.opens == 2
    stage.move_to(A=50.0)
    assert stage.position() == {"A": 50.0}


def test_stop_from_another_thread_holds_then_flushes_keeping_position(stage, grbl_emu):
    stage.move_to(A=1.0)
    timer = threading.Timer(0.1, stage.stop)
    timer.start()
    with pytest.raises(GrblStoppedError):
        stage.move_to(A=350.0)
    timer.join()
    tail = stage.link.log.written_bytes().split(b"X350.000")[1]
    assert tail.index(b"!") < tail.index(b"\x18")
    assert grbl_emu.state == "Idle" and 1.0 < grbl_emu.mpos[0] < 350.0
    assert not any("ALARM" in line for _, line in stage.link.log.lines)  # a reset in hold: no ALARM:3
    assert stage.position()["A"] == pytest.approx(grbl_emu.mpos[0], abs=1e-3)


def test_socket_url(grbl_emu, grbl_opts):
    with TcpServer(grbl_emu) as srv:
        st = open_stage(f"grbl:{srv.url}", **grbl_opts)
        st.open()
        try:
            st.move_to(A=15.0)
            assert st.position() == {"A": 15.0}
        finally:
            st.close()


class _FakePort:
    def __init__(self, device, serial_number):
        self.device, self.serial_number = device, serial_number
        self.description, self.vid, self.pid = "USB Serial", 0x1A86, 0x7523
        self.manufacturer, self.product, self.location = "QinHeng", "CH340", "1-1.2"


def test_open_by_usb_serial_number(serve, grbl_opts, monkeypatch):
    from serial.tools import list_ports

    srv = serve(GrblEmulator(speedup=SPEEDUP, boot_s=0.5), "ttyUSB7")
    monkeypatch.setattr(list_ports, "comports", lambda: [_FakePort(srv.path, "A6008isP")])
    st = open_stage("grbl:A6008isP", **grbl_opts)
    st.open()
    try:
        st.move_to(A=3.0)
        assert st.position() == {"A": 3.0}
    finally:
        st.close()
    with pytest.raises(DeviceNotFoundError, match="A6008isP \\(A6008isP\\)|no serial port"):
        GrblStage("B0000000", **grbl_opts).open()


def test_stop_from_a_signal_handler_in_the_moving_thread(stage, grbl_emu):
    # a SIGINT handler calls stop() in the thread that is inside move_to: it must only hold,
    # and leave the reading of the port to the move, which then stops cleanly
    polls = {"n": 0}
    poll = stage._poll

    def poll_then_interrupt():
        polls["n"] += 1
        if polls["n"] == 4:
            stage.stop()
        return poll()

    stage._poll = poll_then_interrupt
    with pytest.raises(GrblStoppedError):
        stage.move_to(A=300.0)
    stage._poll = poll
    assert grbl_emu.state == "Idle" and 0.0 < grbl_emu.mpos[0] < 300.0
    assert stage.position()["A"] == pytest.approx(grbl_emu.mpos[0], abs=1e-3)


def test_home_without_switches_returns_to_the_origin(stage, grbl_emu):
    stage.move_to(A=25.0)
    n = len(stage.link.log.written)
    stage.home()  # $22=0: no switches, home is the origin set at power-up
    written = b"".join(b for _, b in stage.link.log.written[n:])
    assert b"$H" not in written and b"G1 X0.000" in written
    assert stage.position() == {"A": 0.0} and grbl_emu.mpos[0] == 0.0


def test_an_error_in_a_stream_is_raised_after_every_line_is_answered(stage, grbl_emu):
    lines = ["G21 G90 G1 X1.000 F600", "G1 X2.000 Q5", "G1 X3.000 F600"]
    with pytest.raises(GrblCommandError) as e:
        stage._stream(lines, timeout_s=1.0)
    assert e.value.code == 20 and e.value.line == "G1 X2.000 Q5"
    assert "Unsupported or invalid g-code command found in block." in str(e.value)
    assert grbl_emu.lines[-3:] == lines  # GRBL went on with the next line, as it does
