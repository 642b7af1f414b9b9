"""GRBL work coordinates: the driver moves, checks and reports in machine coordinates whatever work
offset the controller holds and whatever ``$10`` says; the emulator models GRBL 1.1's offsets and
the cadence of its ``WCO`` field."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigcal.calib.units import convert, factor, native_unit
from rigcal.drivers.errors import DeviceError, SoftLimitError
from rigcal.drivers.grbl import GrblPositionError, GrblStage
from rigcal.drivers.sim.grbl_emulator import GrblEmulator
from rigcal.drivers.sim.pty_server import PtyServer

SPEEDUP = 50.0
TURNTABLE = {"A": {"unit": "deg", "min": -360, "max": 360}}


def talk(emu: GrblEmulator, data: bytes) -> list[str]:
    """Lines the emulator sends after receiving ``data`` (no transport)."""
    with emu.lock:
        emu.receive(data)
        emu.tick()
        return [s for s in emu.take_output().decode().split("\r\n") if s]


def booted(**kw) -> GrblEmulator:
    emu = GrblEmulator(speedup=1e6, boot_s=0.0, **kw)
    talk(emu, b"")
    return emu


# -- the emulator ----------------------------------------------------------------------------------
def test_emulator_g10_l20_sets_the_work_offset_so_the_position_reads_the_given_value():
    emu = booted()
    assert talk(emu, b"G10 L20 P1 X-300\n") == ["ok"]
    assert emu.wco.tolist() == [300.0, 0.0, 0.0]
    assert "[G54:300.000,0.000,0.000]" in talk(emu, b"$#\n")
    assert talk(emu, b"G10 L2 P1 X12.5 Y-4\n") == ["ok"]
    assert emu.coord[0].tolist() == [12.5, -4.0, 0.0]
    assert talk(emu, b"G92 X1\n") == ["ok"]  # the current position (0) reads 1: G92 = 0 - 12.5 - 1
    assert emu.g92.tolist() == [-13.5, 0.0, 0.0] and emu.wco.tolist() == [-1.0, -4.0, 0.0]
    assert talk(emu, b"G92.1\n") == ["ok"] and emu.g92.tolist() == [0.0, 0.0, 0.0]


def test_emulator_moves_in_work_coordinates_unless_g53():
    emu = booted()
    talk(emu, b"G10 L20 P1 X-300\n")
    talk(emu, b"G21 G90 G1 X10 F500\n")
    emu._advance(emu.now() + 1e6)
    assert emu.mpos[0] == pytest.approx(310.0)  # work 10 = machine 310
    talk(emu, b"G21 G90 G53 G1 X10 F500\n")
    emu._advance(emu.now() + 1e6)
    assert emu.mpos[0] == pytest.approx(10.0)
    talk(emu, b"G91\n")
    assert talk(emu, b"G53 X20\n") == ["ok"]  # G53 is absolute machine coordinates even in G91
    emu._advance(emu.now() + 1e6)
    assert emu.mpos[0] == pytest.approx(20.0)


def test_emulator_g53_needs_g0_or_g1_as_grbl_does():
    emu = booted()
    assert talk(emu, b"G80\n") == ["ok"]
    assert talk(emu, b"G53 X10\n") == ["error:30"]  # G53 only allowed with G0 and G1 motion modes
    assert talk(emu, b"G53 G4 P1\n") == ["error:21"]  # two non-modal commands in one block
    assert talk(emu, b"G53 G0 X0\n") == ["ok"]


def test_emulator_status_reports_wpos_with_wco_every_tenth_report_when_idle():
    emu = booted(settings={10: 0})
    talk(emu, b"G10 L20 P1 X-300\n")
    reports = [talk(emu, b"?")[0] for _ in range(25)]
    with_wco = [i for i, r in enumerate(reports) if "|WCO:" in r]
    assert with_wco == [0, 10, 20]  # right after the change, then every 10 (REPORT_WCO_REFRESH_IDLE_COUNT)
    assert all(r.startswith("<Idle|WPos:-300.000,0.000,0.000|") for r in reports)
    assert reports[0].endswith("|WCO:300.000,0.000,0.000>")
    emu.settings[10] = 1
    assert talk(emu, b"?")[0].startswith("<Idle|MPos:0.000,0.000,0.000|")


def test_emulator_reset_clears_g92_but_keeps_g54_and_a_power_cycle_zeroes_the_machine():
    emu = booted()
    talk(emu, b"G10 L2 P1 X5\n")
    talk(emu, b"G92 X0\n")
    talk(emu, b"\x18")
    assert emu.g92.tolist() == [0.0, 0.0, 0.0] and emu.coord[0][0] == 5.0
    talk(emu, b"G53 G1 X7 F500\n")
    emu._advance(emu.now() + 1e6)
    emu.power_cycle()
    talk(emu, b"")
    assert emu.mpos[0] == 0.0 and emu.coord[0][0] == 5.0  # G54 is in EEPROM


# -- the driver ------------------------------------------------------------------------------------
@pytest.fixture
def offset_emu() -> GrblEmulator:
    return GrblEmulator(speedup=SPEEDUP, boot_s=0.5)


def open_stage_on(srv, opts, axes=TURNTABLE) -> GrblStage:
    st = GrblStage(srv.path, axes=axes, **opts)
    st.open()
    return st


@pytest.mark.parametrize("mask", [1, 0])
def test_a_work_offset_of_300_never_takes_a_300_degree_pose_to_machine_600(serve, grbl_opts, mask):
    # the issue: G10 L20 P1 X-300 (WCO:300) and a plan limit of ±360; {A: 300} went to MPos 600
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, settings={10: mask})
    srv = serve(emu)
    emu.execute("G10 L20 P1 X-300")
    st = open_stage_on(srv, grbl_opts)
    try:
        st.move_to(A=300.0)
        assert emu.mpos[0] == pytest.approx(300.0, abs=1e-3)  # machine 300, never 600
        assert st.position() == {"A": 300.0}
        assert any(line.startswith("G21 G90 G53 G1 X300.000") for line in emu.lines)
        with pytest.raises(SoftLimitError):
            st.move_to(A=361.0)
        assert emu.mpos[0] == pytest.approx(300.0, abs=1e-3)
    finally:
        st.close()


def test_with_wpos_reports_forty_positions_are_all_machine_positions(serve, grbl_opts):
    # $10=0: 36 of 40 reports carry WPos alone, 4 carry WCO; the driver must never mix them
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, settings={10: 0})
    srv = serve(emu)
    emu.execute("G10 L20 P1 X-300")
    st = open_stage_on(srv, grbl_opts)
    try:
        st.move_to(A=30.0)
        mark = len(st.link.log.lines)
        positions = [st.position()["A"] for _ in range(40)]
        reports = [line for _, line in st.link.log.lines[mark:] if line.startswith("<")]
        assert len(reports) == 40 and 1 <= sum("|WCO:" in r for r in reports) <= 5  # the rest: WPos alone
        assert all(r.startswith("<Idle|WPos:-270.000") for r in reports)
        assert positions == [30.0] * 40
    finally:
        st.close()


def test_wpos_without_a_known_offset_is_resolved_by_asking_for_it(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5, settings={10: 0})
    srv = serve(emu)
    st = open_stage_on(srv, grbl_opts)
    try:
        st.command("G10 L20 P1 X-50")  # GRBL sends WCO in the next report; pretend it was lost
        st._wco = None
        with emu.lock:
            emu._wco_counter = 5
        n = emu.lines.count("$#")
        assert st.position() == {"A": 0.0}
        assert emu.lines.count("$#") == n + 1
    finally:
        st.close()


def test_a_move_that_ends_elsewhere_is_a_position_fault(serve, grbl_opts):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5)
    srv = serve(emu)
    st = open_stage_on(srv, grbl_opts)
    try:
        emu.inject_short_move(0.5)
        with pytest.raises(GrblPositionError, match=r"X45\.000.*not the commanded X90\.000"):
            st.move_to(A=90.0)
        assert emu.mpos[0] == pytest.approx(45.0, abs=1e-3) and emu.state == "Idle"
    finally:
        st.close()


# -- property: any offset, plan and unit -----------------------------------------------------------
@pytest.fixture(scope="module")
def fast_rig(tmp_path_factory):
    emu = GrblEmulator(speedup=2000.0, boot_s=0.5)
    srv = PtyServer(emu, link=tmp_path_factory.mktemp("pty") / "ttyW").start()
    yield emu, srv
    srv.stop()


offsets = st.tuples(st.sampled_from(["G10 L20 P1", "G10 L2 P1", "G92"]),
                    st.floats(-400, 400).map(lambda v: round(v, 3)))
UNITS = {"deg": "rotary", "rad": "rotary", "mm": "linear", "m": "linear", "um": "linear"}


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(offset=offsets, mask=st.sampled_from([0, 1]), unit=st.sampled_from(sorted(UNITS)),
       lo=st.floats(-300, 0), span=st.floats(1, 300),
       fractions=st.lists(st.floats(-0.5, 1.5), min_size=1, max_size=3))
def test_no_move_ends_beyond_a_limit_in_machine_coordinates(fast_rig, offset, mask, unit, lo, span, fractions):
    emu, srv = fast_rig
    hi = lo + span  # native units (deg or mm) = GRBL units
    with emu.lock:
        emu.coord[:] = 0.0
        emu.g92[:] = 0.0
        emu.settings[10] = mask
    emu.execute(f"{offset[0]} X{offset[1]}")
    per = factor(unit, native_unit(unit))
    axes = {"A": {"unit": unit, "min": convert(lo, native_unit(unit), unit),
                  "max": convert(hi, native_unit(unit), unit)}}
    st_ = GrblStage(srv.path, axes=axes, timeout_s=0.5, boot_timeout_s=0.5, poll_interval_s=0.001)
    st_.open()
    try:
        amin, amax = st_.axes["A"].min, st_.axes["A"].max
        for f in fractions:
            target = amin + f * (amax - amin)
            before = float(emu.mpos[0])
            try:
                st_.move_to(A=target)
            except SoftLimitError:
                assert not amin <= target <= amax
                assert float(emu.mpos[0]) == before  # refused: nothing moved
            except DeviceError as e:
                pytest.fail(f"unexpected fault {e}")
            else:
                assert st_.position()["A"] == pytest.approx(target, abs=0.0011 / per)
                # where the controller ended, in machine coordinates (GRBL units)
                assert lo - 0.0011 <= float(emu.mpos[0]) <= hi + 0.0011
        words = [float(v) for _, b in st_.link.log.written for v in re.findall(rb"G53 G1 X(-?[0-9.]+)", b)]
        assert all(lo - 0.0011 <= w <= hi + 0.0011 for w in words) and all(math.isfinite(w) for w in words)
    finally:
        st_.close()
