"""Zaber ASCII driver against the emulated daisy chain on a pty: addressing, units, flags, faults."""

from __future__ import annotations

import math
import threading
import time

import pytest

from rigcal.calib.units import UnitError
from rigcal.drivers.errors import DeviceDisconnectedError, SoftLimitError
from rigcal.drivers.protocols import Stage
from rigcal.drivers.sim.pty_server import TcpServer
from rigcal.drivers.sim.zaber_emulator import ZaberEmulator
from rigcal.drivers.specs import open_stage
from rigcal.drivers.zaber import (
    ZaberAxis,
    ZaberFaultError,
    ZaberInterruptedError,
    ZaberNotHomedError,
    ZaberPositionError,
    ZaberProtocolError,
    ZaberRejectedError,
    ZaberStage,
    ZaberStoppedError,
    ZaberTimeoutError,
    lrc,
    parse_reply,
)

SPEEDUP = 50.0
UM = 0.047625e-3  # mm per microstep of an X-LSM linear stage
AXES = {"X": {"address": 1, "axis": 1, "unit": "mm", "min": 0.0, "max": 40.0, "per_microstep": UM}}


@pytest.fixture
def chain(zaber_emu, serve):
    return serve(zaber_emu)


@pytest.fixture
def stage(chain, zaber_opts):
    st = ZaberStage(chain.path, axes=AXES, **zaber_opts)
    st.open()
    yield st
    st.close()


def test_replies_parse_and_checksums_are_verified():
    r = parse_reply("@01 2 07 OK BUSY WR 12345")
    assert (r.address, r.axis, r.mid, r.ok, r.busy, r.flag, r.data) == (1, 2, 7, True, True, "WR", "12345")
    r = parse_reply("@03 0 RJ IDLE -- BADDATA")
    assert r.mid is None and not r.ok and r.data == "BADDATA"
    body = "01 1 OK IDLE -- 0"
    assert lrc(body) == f"{(256 - sum(body.encode()) % 256) % 256:02X}"
    assert parse_reply(f"@{body}:{lrc(body)}").data == "0"
    with pytest.raises(ValueError, match="checksum"):
        parse_reply(f"@{body}:00" if lrc(body) != "00" else f"@{body}:01")
    assert parse_reply("!01 1 IDLE --") is None


def test_move_converts_units_to_microsteps_and_polls_until_idle(stage, zaber_emu):
    assert isinstance(stage, Stage)
    stage.move_to(X=10.0)
    steps = round(10.0 / UM)
    assert zaber_emu.axes[(1, 1)].pos == steps
    assert any(c.endswith(f"move abs {steps}") for c in zaber_emu.commands)
    assert stage.position()["X"] == pytest.approx(steps * UM, abs=1e-12)
    assert abs(stage.position()["X"] - 10.0) <= UM / 2
    assert sum("get pos" in c for c in zaber_emu.commands) >= 3


def test_daisy_chain_addressing(serve, zaber_opts):
    emu = ZaberEmulator((1, 2), speedup=SPEEDUP, homed=True)
    srv = serve(emu)
    axes = {"X": {"address": 1, "axis": 1, "unit": "mm", "min": 0, "max": 40, "per_microstep": UM},
            "A": {"address": 2, "axis": 2, "unit": "deg", "min": 0, "max": 90, "per_microstep": 0.000234375}}
    st = open_stage(f"zaber:{srv.pts_path}", axes=axes, **zaber_opts)
    st.open()
    try:
        st.move_to(X=5.0, A=30.0)
        assert emu.axes[(1, 1)].pos == round(5.0 / UM)
        assert emu.axes[(2, 2)].pos == 128000 and emu.axes[(2, 1)].pos == 0
        assert st.position() == pytest.approx({"X": 5.0, "A": 30.0}, abs=UM / 2)
        assert any(c.startswith("/2 2 ") and "move abs 128000" in c for c in emu.commands)
    finally:
        st.close()


def test_unhomed_axis_refuses_to_move_until_homed(serve, zaber_opts):
    emu = ZaberEmulator(speedup=SPEEDUP, homed=False)
    srv = serve(emu)
    st = ZaberStage(srv.path, axes=AXES, **zaber_opts)
    st.open()
    try:
        assert "WR" in st.flags["X"]
        with pytest.raises(ZaberNotHomedError, match="WR"):
            st.move_to(X=1.0)
        assert not any("move" in c for c in emu.commands)
        st.home()
        assert "WR" not in emu.axes[(1, 1)].flags
        st.move_to(X=1.0)
        assert emu.axes[(1, 1)].pos == round(1.0 / UM)
    finally:
        st.close()


def test_soft_limits_before_anything_is_written(stage):
    n = len(stage.link.log.written)
    for bad in ({"X": 40.001}, {"X": -0.1}, {"X": float("inf")}, {"Y": 1.0}):
        with pytest.raises(SoftLimitError):
            stage.move_to(**bad)
    assert len(stage.link.log.written) == n


def test_rejection_names_the_reason(chain, zaber_emu, zaber_opts):
    st = ZaberStage(chain.path, axes=AXES, **zaber_opts)
    st.open()
    zaber_emu.axes[(1, 1)].limit_max = 100_000  # the device's range shrinks after open() read it
    try:
        with pytest.raises(ZaberRejectedError) as e:
            st.move_to(X=10.0)
        assert e.value.reason == "BADDATA" and "limit" in str(e.value)
    finally:
        st.close()


def test_fault_flag_on_open_and_in_the_middle_of_a_move(chain, zaber_emu, zaber_opts):
    zaber_emu.set_flag(1, 1, "FZ")
    st = ZaberStage(chain.path, axes=AXES, **zaber_opts)
    with pytest.raises(ZaberFaultError, match="FZ \\(peripheral inactive\\)"):
        st.open()
    st.close()
    zaber_emu.axes[(1, 1)].flags.clear()
    st.open()
    try:
        threading.Timer(0.1, zaber_emu.set_flag, args=(1, 1, "FS")).start()
        with pytest.raises(ZaberFaultError, match="stalled"):
            st.move_to(X=35.0)
        assert st.link.log.written_bytes().rstrip().endswith(b"stop")
        time.sleep(0.02)
        ax = zaber_emu.axes[(1, 1)]
        assert ax.seg is None and 0 < ax.pos < round(35.0 / UM)  # stopped short
    finally:
        st.close()


def test_interruption_by_someone_else_is_reported(stage, zaber_emu):
    def other_client_stops():
        with zaber_emu.lock:
            zaber_emu.receive(b"/1 1 stop\n")

    threading.Timer(0.1, other_client_stops).start()
    with pytest.raises(ZaberInterruptedError, match="NI"):
        stage.move_to(X=35.0)
    assert stage.stale_replies >= 1  # the other client's reply was not taken for ours


def test_stop_from_another_thread(stage, zaber_emu):
    threading.Timer(0.1, stage.stop).start()
    with pytest.raises(ZaberStoppedError):
        stage.move_to(X=35.0)
    time.sleep(0.02)
    ax = zaber_emu.axes[(1, 1)]
    assert ax.seg is None and 0 < ax.pos < round(35.0 / UM)
    assert stage.position()["X"] == pytest.approx(ax.pos * UM, abs=1e-12)


def test_no_reply_retries_then_stops_and_raises(chain, stage, zaber_emu):
    chain.faults.mute = True
    n = len(zaber_emu.commands)
    t0 = time.monotonic()
    with pytest.raises(ZaberTimeoutError, match="3 attempt"):
        stage.position()
    elapsed = time.monotonic() - t0
    assert 3 * stage.timeout_s <= elapsed <= 3 * stage.timeout_s + 1.0
    assert stage.link.log.written_bytes().rstrip().endswith(b"stop")
    time.sleep(0.05)
    sent = zaber_emu.commands[n:]
    assert sum(c.endswith("get pos") for c in sent) == 3 and sent[-1].endswith("stop")


def test_silence_in_the_middle_of_a_move_stops_it(chain, stage, zaber_emu):
    zaber_emu.axes[(1, 1)].maxspeed /= 10  # a move of 1.6 s real time, longer than the retries
    chain.arm(b"move abs", mute=True)
    t0 = time.monotonic()
    with pytest.raises(ZaberTimeoutError, match="no reply to 'move abs 734908'"):
        stage.move_to(X=35.0)
    elapsed = time.monotonic() - t0
    assert (stage.retries + 1) * stage.timeout_s <= elapsed <= (stage.retries + 1) * stage.timeout_s + 1.0
    written = stage.link.log.written_bytes()
    assert written.count(b"move abs 734908") == stage.retries + 1 and written.rstrip().endswith(b"stop")
    time.sleep(0.05)
    ax = zaber_emu.axes[(1, 1)]
    assert ax.seg is None and 0 < ax.pos < round(35.0 / UM)  # the device heard the stop


def test_a_lost_reply_is_recovered_by_retry(chain, stage, zaber_emu):
    chain.faults.drop_lines = 1
    assert stage.position()["X"] == 0.0
    assert sum(c.endswith("get pos") for c in zaber_emu.commands) == 2


def test_partial_lines_and_slow_replies(chain, stage):
    chain.faults.split_lines, chain.faults.split_pause_s = True, 0.03
    chain.faults.delay_s = 0.1
    stage.move_to(X=2.0)
    assert stage.position()["X"] == pytest.approx(round(2.0 / UM) * UM)


def test_garbage_is_a_protocol_error_and_stops(chain, stage, zaber_emu):
    chain.arm(b"move abs", garbage=b"\x00\xff\x13junk\r\n")
    with pytest.raises(ZaberProtocolError, match="junk"):
        stage.move_to(X=30.0)
    assert stage.link.log.written_bytes().rstrip().endswith(b"stop")
    time.sleep(0.02)
    assert zaber_emu.axes[(1, 1)].seg is None


def test_checksums(chain, zaber_emu, zaber_opts):
    st = ZaberStage(chain.path, axes=AXES, checksums=True, **zaber_opts)
    st.open()
    try:
        st.move_to(X=1.0)
        assert all(":" in c for c in zaber_emu.commands) and zaber_emu.checksum_errors == 0
    finally:
        st.close()


def test_port_disappearing_and_coming_back(chain, stage, zaber_emu):
    stage.move_to(X=3.0)
    chain.unplug()
    with pytest.raises(DeviceDisconnectedError):
        stage.position()
    threading.Timer(0.2, chain.replug, kwargs={"power_cycle": False}).start()
    assert stage.position()["X"] == pytest.approx(round(3.0 / UM) * UM)
    assert stage.reconnects == 1


def test_socket_url(zaber_emu, zaber_opts):
    with TcpServer(zaber_emu) as srv:
        st = open_stage(f"zaber:{srv.url}", axes=AXES, **zaber_opts)
        st.open()
        try:
            st.move_to(X=0.5)
            assert st.position()["X"] == pytest.approx(round(0.5 / UM) * UM)
        finally:
            st.close()


# -- units: converted, not labelled ----------------------------------------------------------------
DEG = 0.000234375  # deg per microstep of an X-RSW rotary stage


def test_plan_units_are_converted_to_microsteps(serve, zaber_opts):
    emu = ZaberEmulator((2,), speedup=SPEEDUP, homed=True)
    srv = serve(emu)
    axes = {"X": {"address": 1, "axis": 1, "unit": "m", "min": 0.0, "max": 0.040, "per_microstep": UM},
            "R": {"address": 1, "axis": 2, "unit": "rad", "min": 0.0, "max": 3.0, "per_microstep": DEG}}
    st = ZaberStage(srv.path, axes=axes, **zaber_opts)
    st.open()
    try:
        st.move_to(X=0.010, R=math.pi / 6)
        assert emu.axes[(1, 1)].pos == round(10.0 / UM) == 209974  # 10 mm, not 10 µm
        assert emu.axes[(1, 2)].pos == 128000  # 30 deg
        assert st.axes["X"].unit == "m" and st.axes["X"].max == 0.040
        pos = st.position()
        assert pos["X"] == pytest.approx(0.010, abs=UM / 2 * 1e-3)
        assert pos["R"] == pytest.approx(math.pi / 6, abs=1e-12)
        with pytest.raises(SoftLimitError, match="0.05 m"):
            st.move_to(X=0.050)  # 50 mm: beyond 40 mm, although 50 < 40 000 µm-steps of the plan's unit
    finally:
        st.close()


def test_a_unit_outside_the_closed_set_is_refused():
    with pytest.raises(UnitError, match="furlong"):
        ZaberStage("/dev/null", axes={"X": {"unit": "furlong", "min": 0, "max": 1}})
    with pytest.raises(UnitError, match="furlong"):
        open_stage("zaber:/dev/ttyUSB1?axis=X&unit=furlong")
    with pytest.raises(UnitError):
        ZaberAxis("X", 1, 1, "inch", 0.0, 1.0, UM)


# -- limits: plan, spec and device intersected -----------------------------------------------------
def test_the_devices_own_limits_are_read_on_open_and_intersected(chain, zaber_emu, zaber_opts):
    zaber_emu.axes[(1, 1)].limit_min = 20_000
    zaber_emu.axes[(1, 1)].limit_max = 500_000
    st = open_stage(f"zaber:{chain.path}?max=30", axes=AXES, **zaber_opts)
    assert (st.axes["X"].min, st.axes["X"].max) == (0.0, 30.0)  # plan ∩ spec before open
    st.open()
    try:
        assert st.axes["X"].min == pytest.approx(20_000 * UM) and st.axes["X"].max == pytest.approx(500_000 * UM)
        assert st.limit_sources() == {"X": ["plan [0, 40] mm", "spec [-inf, 30] mm",
                                            "device limit.min/limit.max [0.9525, 23.8125] mm"]}
        n = len(st.link.log.written)
        with pytest.raises(SoftLimitError, match=r"beyond the soft limits \[0.9525, 23.8125\]"):
            st.move_to(X=25.0)
        with pytest.raises(SoftLimitError):
            st.move_to(X=0.5)
        assert len(st.link.log.written) == n  # refused before anything was sent
        st.move_to(X=23.8125)
        assert zaber_emu.axes[(1, 1)].pos == 500_000
    finally:
        st.close()


def test_device_limits_that_miss_the_plan_refuse_to_open(chain, zaber_emu, zaber_opts):
    zaber_emu.axes[(1, 1)].limit_min = 900_000  # 42.86 mm: above the plan's whole range
    zaber_emu.axes[(1, 1)].limit_max = 1_000_000
    st = ZaberStage(chain.path, axes=AXES, **zaber_opts)
    with pytest.raises(SoftLimitError, match=r"\[0, 40\] mm and the device's limit.min/limit.max limits "
                                             r"\[42.8625, 47.625\] mm do not overlap"):
        st.open()
    st.close()


def test_a_move_that_ends_off_target_is_a_fault(stage, zaber_emu):
    zaber_emu.axes[(1, 1)].shortfall = 3  # the drive slips three microsteps on every move
    with pytest.raises(ZaberPositionError, match=r"stopped at 209971 microsteps .* not the commanded 209974"):
        stage.move_to(X=10.0)


# -- recovery: our own NI, a stall ------------------------------------------------------------------
def test_a_resume_after_our_own_stop_is_not_refused_for_ni(chain, stage, zaber_emu, zaber_opts):
    threading.Timer(0.1, stage.stop).start()
    with pytest.raises(ZaberStoppedError):
        stage.move_to(X=35.0)
    time.sleep(0.02)
    assert "NI" in zaber_emu.axes[(1, 1)].flags  # the device flags the move we stopped
    stage.move_to(X=2.0)  # the same process carries on
    assert zaber_emu.axes[(1, 1)].pos == round(2.0 / UM)

    threading.Timer(0.1, stage.stop).start()
    with pytest.raises(ZaberStoppedError):
        stage.move_to(X=35.0)
    stage.close()
    resumed = ZaberStage(chain.path, axes=AXES, **zaber_opts)  # the next process: rigcal capture --resume
    resumed.open()
    try:
        assert resumed.cleared["X"] == ["NI"] and "NI" not in zaber_emu.axes[(1, 1)].flags
        resumed.home()
        resumed.move_to(X=4.0)
        assert zaber_emu.axes[(1, 1)].pos == round(4.0 / UM)
    finally:
        resumed.close()


def test_a_stall_is_recovered_by_resume_with_home(chain, stage, zaber_emu, zaber_opts):
    threading.Timer(0.1, zaber_emu.stall, args=(1, 1)).start()
    with pytest.raises(ZaberFaultError) as e:
        stage.move_to(X=35.0)
    msg = str(e.value)
    assert "FS (stalled and stopped)" in msg and "rigcal capture --resume SESSION --home" in msg
    assert "ZaberStage" not in msg and "()" not in msg
    stalled_at = zaber_emu.axes[(1, 1)].pos
    assert 0 < stalled_at < round(35.0 / UM)
    stage.close()

    for _ in range(2):  # a resume without --home refuses, every time: the stall stays latched
        resumed = ZaberStage(chain.path, axes=AXES, **zaber_opts)
        resumed.open()
        n = len(zaber_emu.commands)
        with pytest.raises(ZaberNotHomedError, match=r"FS .*rigcal capture --resume SESSION --home"):
            resumed.move_to(X=1.0)
        assert not any("move" in c for c in zaber_emu.commands[n:])
        assert resumed.reference().homed is False
        resumed.close()
    assert "FS" in zaber_emu.axes[(1, 1)].flags

    resumed = ZaberStage(chain.path, axes=AXES, **zaber_opts)  # rigcal capture --resume SESSION --home
    resumed.open()
    try:
        resumed.home()
        assert zaber_emu.axes[(1, 1)].flags == set() and zaber_emu.axes[(1, 1)].pos == 0
        assert resumed.reference().homed is True
        resumed.move_to(X=6.0)
        assert zaber_emu.axes[(1, 1)].pos == round(6.0 / UM)
    finally:
        resumed.close()


def test_other_faults_name_the_command_not_a_method(chain, zaber_emu, zaber_opts):
    zaber_emu.set_flag(1, 1, "FD")
    st = ZaberStage(chain.path, axes=AXES, **zaber_opts)
    with pytest.raises(ZaberFaultError, match=r"FD \(driver disabled\).*rigcal capture --resume SESSION --home") as e:
        st.open()
    assert "clear_warnings" not in str(e.value)
    st.close()


# -- reference ----------------------------------------------------------------------------------------
def test_reference_names_the_device_and_its_homing(chain, stage, zaber_emu):
    stage.move_to(X=5.0)
    ref = stage.reference()
    assert ref.controller == "zaber device 1 id 30222 serial 51001 firmware 7.38"
    assert ref.homed is True and ref.work_offset == {"X": 0.0}
    assert ref.machine_position == {"X": pytest.approx(round(5.0 / UM) * UM, abs=1e-12)}
    zaber_emu.power_cycle()  # the device forgets its position and its homing
    now = stage.reference()
    assert now.homed is False and now.machine_position == {"X": 0.0}
    assert ref.differences(now) == ["the stage was homed and is not any more (power cycle or reset)",
                                    "machine position of X was 5.00001, is now 0"]
    zaber_emu.identity[1] = (30222, 51002, "7.38")  # another device of the same kind on the port
    assert "controller 'zaber device 1 id 30222 serial 51001" in ref.differences(stage.reference())[0]


def test_reference_of_a_chain_of_devices(serve, zaber_opts):
    emu = ZaberEmulator((1, 2), speedup=SPEEDUP, homed=False, serials=(70001, 70002))
    srv = serve(emu)
    axes = {"X": {"address": 1, "axis": 1, "unit": "mm", "min": 0, "max": 40, "per_microstep": UM},
            "A": {"address": 2, "axis": 2, "unit": "deg", "min": 0, "max": 90, "per_microstep": DEG}}
    st = ZaberStage(srv.path, axes=axes, **zaber_opts)
    st.open()
    try:
        assert isinstance(st, Stage)
        ref = st.reference()
        assert ref.controller == ("zaber device 1 id 30222 serial 70001 firmware 7.38; "
                                  "zaber device 2 id 30222 serial 70002 firmware 7.38")
        assert ref.homed is False  # WR on both devices since power-up
        assert not any(c.endswith(("move abs", "home")) for c in emu.commands)
        st.home()
        assert st.reference().homed is True
    finally:
        st.close()
