"""No sequence of requests ever writes a move outside the soft limits (property tests)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigcal.calib.units import UNITS, axis_kind, convert, native_unit
from rigcal.drivers.errors import SoftLimitError
from rigcal.drivers.grbl import GrblStage, format_within
from rigcal.drivers.protocols import Axis, check_soft_limits
from rigcal.drivers.sim.grbl_emulator import GrblEmulator
from rigcal.drivers.sim.pty_server import PtyServer
from rigcal.drivers.sim.zaber_emulator import ZaberEmulator
from rigcal.drivers.zaber import ZaberAxis, ZaberStage

LIMITS = {"A": (-90.0, 120.0), "X": (0.0, 7.5)}
value = st.one_of(
    st.floats(-500, 500, allow_nan=False),
    st.sampled_from([-90.0, 120.0, 120.0004, 120.0006, -90.0004, 7.5, 7.5004, 0.0, -0.0004]),
    st.just(float("nan")),
    st.just(float("inf")),
)
request = st.dictionaries(st.sampled_from(["A", "X", "Q"]), value, min_size=1, max_size=2)


@given(v=st.floats(-1e4, 1e4, allow_nan=False), lo=st.floats(-1e3, 0), span=st.floats(0, 1e3))
def test_formatted_values_stay_within_limits(v, lo, span):
    hi = lo + span
    if math.floor(hi * 1000) < math.ceil(lo * 1000):  # no 3-decimal number in [lo, hi]
        with pytest.raises(ValueError):
            format_within(v, lo, hi)
        return
    text = format_within(min(max(v, lo), hi), lo, hi)
    assert lo - 1e-9 <= float(text) <= hi + 1e-9
    assert abs(float(text) - min(max(v, lo), hi)) <= 1e-3 + 1e-9


@given(v=st.floats(0, 7.5))
def test_microsteps_stay_within_limits(v):
    ax = ZaberAxis("X", 1, 1, "mm", 0.0, 7.5, 0.047625e-3)
    n = ax.steps(v)
    assert 0.0 <= n * ax.per_microstep <= 7.5
    assert abs(n * ax.per_microstep - v) <= ax.per_microstep


NATIVE_PER_MICROSTEP = {"rotary": 0.000234375, "linear": 0.047625e-3}


@given(unit=st.sampled_from(sorted(UNITS)), lo=st.floats(-50, 50), span=st.floats(0.01, 100),
       v=st.floats(-1e3, 1e3, allow_nan=False))
def test_microsteps_in_any_unit_land_on_the_converted_value_within_the_limits(unit, lo, span, v):
    per = NATIVE_PER_MICROSTEP[axis_kind(unit)]  # per_microstep is in mm or deg whatever the plan's unit
    lo_u, hi_u = convert(lo, native_unit(unit), unit), convert(lo + span, native_unit(unit), unit)
    ax = ZaberAxis("X", 1, 1, unit, lo_u, hi_u, per)
    n = ax.steps(v)
    reached = convert(n * per, native_unit(unit), unit)  # where the device goes, in the plan's unit
    tol = 1e-9 * max(1.0, abs(hi_u), abs(lo_u))
    assert lo_u - tol <= reached <= hi_u + tol
    assert abs(reached - min(max(v, lo_u), hi_u)) <= convert(per, native_unit(unit), unit) + tol


@pytest.mark.parametrize("target,shown", [("ten", "'ten'"), (None, "None"), (10**5000, "too large"),
                                          ([1], "[1]"), (1e400, "inf")],
                         ids=["string", "none", "5001-digit-int", "list", "inf"])
def test_a_target_that_is_not_a_number_is_a_soft_limit_error(target, shown):
    axes = {"A": Axis("A", "deg", -90, 120)}
    with pytest.raises(SoftLimitError, match=re.escape(shown)):
        check_soft_limits("stage", axes, {"A": target})


@pytest.fixture(scope="module")
def grbl_rig(tmp_path_factory):
    emu = GrblEmulator(speedup=2000.0, boot_s=0.5)
    srv = PtyServer(emu, link=tmp_path_factory.mktemp("pty") / "ttyG").start()
    axes = {"A": {"unit": "deg", "min": -90, "max": 120, "letter": "X"},
            "X": {"unit": "mm", "min": 0, "max": 7.5, "letter": "Y"}}
    stage = GrblStage(srv.path, axes=axes, timeout_s=0.5, boot_timeout_s=0.5, poll_interval_s=0.001)
    stage.open()
    yield stage, emu
    stage.close()
    srv.stop()


@pytest.fixture(scope="module")
def zaber_rig(tmp_path_factory):
    emu = ZaberEmulator((2,), speedup=2000.0, homed=True, limit_max=10_000_000)
    srv = PtyServer(emu, link=tmp_path_factory.mktemp("pty") / "ttyZ").start()
    axes = {"A": {"address": 1, "axis": 1, "unit": "deg", "min": 0, "max": 120, "per_microstep": 0.000234375},
            "X": {"address": 1, "axis": 2, "unit": "mm", "min": 0, "max": 7.5, "per_microstep": 0.047625e-3}}
    stage = ZaberStage(srv.path, axes=axes, timeout_s=0.5, poll_interval_s=0.001)
    stage.open()
    yield stage, emu
    stage.close()
    srv.stop()


def _grbl_moves(written: bytes) -> list[tuple[str, float]]:
    return [(k, float(v)) for line in written.split(b"\n") if b" G1 " in line
            for k, v in re.findall(r"([XY])(-?[0-9.]+)", line.decode())]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(requests=st.lists(request, min_size=1, max_size=4))
def test_grbl_never_writes_a_move_beyond_the_limits(grbl_rig, requests):
    stage, emu = grbl_rig
    mark = len(stage.link.log.written)
    for req in requests:
        try:
            stage.move_to(**req)
        except SoftLimitError:
            assert any(k == "Q" or not (LIMITS[k][0] <= v <= LIMITS[k][1]) for k, v in req.items())
    written = b"".join(b for _, b in stage.link.log.written[mark:])
    for letter, v in _grbl_moves(written):
        lo, hi = LIMITS["A"] if letter == "X" else LIMITS["X"]
        assert lo <= v <= hi
    assert -90.0 <= emu.mpos[0] <= 120.0 and 0.0 <= emu.mpos[1] <= 7.5


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(requests=st.lists(request, min_size=1, max_size=4))
def test_zaber_never_writes_a_move_beyond_the_limits(zaber_rig, requests):
    stage, emu = zaber_rig
    mark = len(stage.link.log.written)
    for req in requests:
        try:
            stage.move_to(**req)
        except SoftLimitError:
            assert any(k == "Q" or not (0.0 if k == "A" else LIMITS[k][0]) <= v <= LIMITS[k][1]
                       for k, v in req.items())
    written = b"".join(b for _, b in stage.link.log.written[mark:]).decode()
    for axis, steps in re.findall(r"/1 (\d) \d+ move abs (-?\d+)", written):
        per, hi = (0.000234375, 120.0) if axis == "1" else (0.047625e-3, 7.5)
        assert 0.0 <= int(steps) * per <= hi


@pytest.fixture(scope="module")
def zaber_port(tmp_path_factory):
    emu = ZaberEmulator((2,), speedup=2000.0, homed=True)
    srv = PtyServer(emu, link=tmp_path_factory.mktemp("pty") / "ttyZU").start()
    yield srv, emu
    srv.stop()


DEG_STEP, MM_STEP = 0.000234375, 0.047625e-3
fraction = st.one_of(st.floats(-0.5, 1.5), st.sampled_from([0.0, 1.0, 1.0001, -0.0001]), st.just(float("nan")))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rot_unit=st.sampled_from(["deg", "rad"]), lin_unit=st.sampled_from(["mm", "m", "um", "µm"]),
       plan=st.tuples(st.floats(-200, 0), st.floats(1, 300), st.floats(0, 5), st.floats(0.5, 20)),
       device=st.tuples(st.integers(-1_000_000, 0), st.integers(0, 1_500_000),
                        st.integers(0, 50_000), st.integers(100_000, 500_000)),
       requests=st.lists(st.tuples(fraction, fraction), min_size=1, max_size=3))
def test_zaber_in_any_unit_never_goes_beyond_plan_or_device_limits(zaber_port, rot_unit, lin_unit, plan, device,
                                                                    requests):
    srv, emu = zaber_port
    a_lo, a_span, x_lo, x_span = plan
    native = {"A": (a_lo, a_lo + a_span), "X": (x_lo, x_lo + x_span)}  # deg, mm
    units, per = {"A": rot_unit, "X": lin_unit}, {"A": DEG_STEP, "X": MM_STEP}
    emu.axes[(1, 1)].limit_min, emu.axes[(1, 1)].limit_max = device[0], device[1]
    emu.axes[(1, 2)].limit_min, emu.axes[(1, 2)].limit_max = device[2], device[3]
    dev = {"A": (device[0], device[1]), "X": (device[2], device[3])}
    axes = {n: {"address": 1, "axis": 1 if n == "A" else 2, "unit": units[n], "per_microstep": per[n],
                "min": convert(native[n][0], native_unit(units[n]), units[n]),
                "max": convert(native[n][1], native_unit(units[n]), units[n])} for n in native}
    # the effective range in the native unit: plan ∩ device
    eff = {n: (max(native[n][0], dev[n][0] * per[n]), min(native[n][1], dev[n][1] * per[n])) for n in native}
    stage = ZaberStage(srv.path, axes=axes, timeout_s=0.5, poll_interval_s=0.001)
    try:
        try:
            stage.open()
        except SoftLimitError:
            assert any(lo > hi for lo, hi in eff.values())
            return
        for n in native:
            got = stage.axes[n]
            assert convert(got.min, units[n], native_unit(units[n])) == pytest.approx(eff[n][0], abs=1e-9)
            assert convert(got.max, units[n], native_unit(units[n])) == pytest.approx(eff[n][1], abs=1e-9)
        mark = len(stage.link.log.written)
        for fa, fx in requests:
            want = {n: native[n][0] + f * (native[n][1] - native[n][0]) for n, f in (("A", fa), ("X", fx))}
            inside = all(eff[n][0] <= v <= eff[n][1] for n, v in want.items())
            edge = any(min(abs(v - eff[n][0]), abs(v - eff[n][1])) < 1e-6 for n, v in want.items())
            req = {n: convert(v, native_unit(units[n]), units[n]) for n, v in want.items()}
            try:
                stage.move_to(**req)
            except SoftLimitError:
                assert edge or not inside
                continue
            assert edge or inside
            pos = stage.position()
            for n, v in want.items():  # the device went where the plan's unit says, to a microstep
                reached = convert(pos[n], units[n], native_unit(units[n]))
                assert abs(reached - v) <= per[n] + 1e-9  # rounded, or clamped inside the limits
        written = b"".join(b for _, b in stage.link.log.written[mark:]).decode()
        for axis, steps in re.findall(r"/1 (\d) \d+ move abs (-?\d+)", written):
            n = "A" if axis == "1" else "X"
            assert dev[n][0] <= int(steps) <= dev[n][1]
            assert native[n][0] - 1e-9 <= int(steps) * per[n] <= native[n][1] + 1e-9
    finally:
        stage.close()
