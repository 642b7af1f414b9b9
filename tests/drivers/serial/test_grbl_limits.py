"""GRBL limits, units and settings: the controller's soft limits and the spec's are intersected
with the plan's, units are converted to what GRBL counts, and settings that make a move
impossible are refused by name."""

from __future__ import annotations

import math

import pytest

from rigcal.calib.units import UnitError
from rigcal.drivers.errors import DeviceSpecError, SoftLimitError
from rigcal.drivers.grbl import GrblSettingError, GrblStage
from rigcal.drivers.sim.grbl_emulator import GrblEmulator
from rigcal.drivers.specs import open_stage

SPEEDUP = 50.0
TURNTABLE = {"A": {"unit": "deg", "min": -360, "max": 360}}


def emulator(**kw) -> GrblEmulator:
    return GrblEmulator(speedup=SPEEDUP, boot_s=0.5, **kw)


def g1_lines(emu: GrblEmulator) -> list[str]:
    return [line for line in emu.lines if " G1 " in f" {line} "]


@pytest.mark.parametrize("unit, lo", [("deg", -100.0), ("rad", -100.0 * math.pi / 180)])
def test_the_controllers_soft_limits_are_read_and_intersected(serve, grbl_opts, unit, lo):
    emu = emulator(homing=True, settings={20: 1, 130: 100.0})  # machine space X in [-100, 0]
    srv = serve(emu)
    axes = {"A": {"unit": unit, "min": -360 if unit == "deg" else -2 * math.pi,
                  "max": 360 if unit == "deg" else 2 * math.pi}}
    st = GrblStage(srv.path, axes=axes, **grbl_opts)
    st.open()
    try:
        assert st.axes["A"].min == pytest.approx(lo) and st.axes["A"].max == 0.0
        sources = st.limit_sources()["A"]
        assert sources[0].startswith("plan [") and sources[1].startswith("controller $20=1 $130=100: [")
        st.home()
        n = len(st.link.log.written)
        with pytest.raises(SoftLimitError):
            st.move_to(A=abs(lo) / 10)  # within the plan's ±360, beyond the controller's 0
        assert not any(b"G1" in b for _, b in st.link.log.written[n:])
        st.move_to(A=lo / 2)
        assert emu.mpos[0] == pytest.approx(-50.0, abs=1e-3) and emu.state == "Idle"
    finally:
        st.close()


def test_controller_soft_limits_off_are_said_so(serve, grbl_opts):
    srv = serve(emulator())
    st = GrblStage(srv.path, axes=TURNTABLE, **grbl_opts)
    st.open()
    try:
        assert st.limit_sources() == {"A": ["plan [-360, 360] deg", "controller soft limits off ($20=0)"]}
        assert (st.axes["A"].min, st.axes["A"].max) == (-360.0, 360.0)
    finally:
        st.close()


def test_limits_in_the_device_spec_are_kept_when_the_plan_gives_axes(serve, grbl_opts):
    emu = emulator()
    srv = serve(emu)
    st = open_stage(f"grbl:{srv.path}?min=-10&max=10", axes=TURNTABLE, **grbl_opts)
    st.open()
    try:
        assert (st.axes["A"].min, st.axes["A"].max) == (-10.0, 10.0)
        assert st.limit_sources()["A"][:2] == ["plan [-360, 360] deg", "spec [-10, 10] deg"]
        with pytest.raises(SoftLimitError):
            st.move_to(A=20.0)
        st.move_to(A=-10.0)
        assert emu.mpos[0] == pytest.approx(-10.0) and g1_lines(emu)[-1].startswith("G21 G90 G53 G1 X-10.000")
    finally:
        st.close()


def test_limits_from_the_spec_alone_are_named_as_such():
    st = open_stage("grbl:/dev/null?min=-10&max=10")
    assert st.limit_sources() == {"A": ["default [-360, 360] deg", "spec [-10, 10] deg"]}
    assert (st.axes["A"].min, st.axes["A"].max) == (-10.0, 10.0)


def test_spec_axis_options_that_disagree_with_the_plan_are_refused():
    with pytest.raises(DeviceSpecError, match="letter=Y disagrees"):
        open_stage("grbl:/dev/null?letter=Y&min=0", axes={"A": {"unit": "deg", "letter": "X"}})
    with pytest.raises(DeviceSpecError, match="axis=NAME"):
        open_stage("grbl:/dev/null?max=5", axes={"A": {"unit": "deg"}, "Z": {"unit": "mm"}})
    with pytest.raises(DeviceSpecError, match="do not overlap"):
        open_stage("grbl:/dev/null?min=400", axes=TURNTABLE)


@pytest.mark.parametrize("unit, target, sent, axis_min, axis_max", [
    ("rad", math.pi / 2, "X90.000", -math.pi, math.pi),
    ("m", 0.05, "X50.000", -0.2, 0.2),
    ("um", 250.0, "X0.250", -1000.0, 1000.0),
    ("mm", 12.5, "X12.500", -100.0, 100.0),
])
def test_units_are_converted_to_what_grbl_counts(serve, grbl_opts, unit, target, sent, axis_min, axis_max):
    emu = emulator()
    srv = serve(emu)
    st = GrblStage(srv.path, axes={"A": {"unit": unit, "min": axis_min, "max": axis_max}}, **grbl_opts)
    st.open()
    try:
        st.move_to(A=target)
        assert g1_lines(emu)[-1] == f"G21 G90 G53 G1 {sent} F500.000"
        assert st.position()["A"] == pytest.approx(target, rel=1e-4)
        assert st.axes["A"].unit == unit and st.axes["A"].max == pytest.approx(axis_max)
    finally:
        st.close()


def test_a_unit_outside_the_closed_set_is_refused():
    with pytest.raises(UnitError, match="furlong"):
        GrblStage("/dev/null", axes={"A": {"unit": "furlong", "min": 0, "max": 1}})


def test_home_without_switches_refuses_when_zero_is_outside_the_limits(serve, grbl_opts):
    emu = emulator()
    srv = serve(emu)
    st = GrblStage(srv.path, axes={"A": {"unit": "deg", "min": 10, "max": 100}}, home_mode="zero", **grbl_opts)
    st.open()
    try:
        with pytest.raises(SoftLimitError, match=r"0, which is outside the soft limits of A \[10, 100\] deg"):
            st.home()
        assert g1_lines(emu) == [] and emu.mpos[0] == 0.0  # not silently sent to the nearest limit
    finally:
        st.close()


@pytest.mark.parametrize("settings, name", [({110: 0.0}, r"\$110 \(max rate of X\) is 0"),
                                            ({120: 0.0}, r"\$120 \(acceleration of X\) is 0")])
def test_a_zero_rate_setting_is_refused_by_name(serve, grbl_opts, settings, name):
    emu = emulator(settings=settings)
    srv = serve(emu)
    st = GrblStage(srv.path, **grbl_opts)
    st.open()
    try:
        with pytest.raises(GrblSettingError, match=name):
            st.move_to(A=10.0)
        assert g1_lines(emu) == []
    finally:
        st.close()


def test_a_zero_feed_is_refused():
    with pytest.raises(GrblSettingError, match="feed=0"):
        GrblStage("/dev/null", feed=0.0)
    with pytest.raises(GrblSettingError, match="feed"):
        open_stage("grbl:/dev/null?feed=0")
