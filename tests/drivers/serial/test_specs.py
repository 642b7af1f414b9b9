"""Stage specs: ports, URLs, serial numbers and ``?key=value`` options of grbl: and zaber:."""

from __future__ import annotations

import math

import pytest

from rigcal.drivers.errors import DeviceNotFoundError, DeviceSpecError, SoftLimitError
from rigcal.drivers.ports import PortInfo, resolve_port
from rigcal.drivers.serial_link import split_query
from rigcal.drivers.specs import open_stage


def test_grbl_spec_options_describe_the_axis_and_link():
    st = open_stage("grbl:/dev/ttyUSB0?axis=X&unit=mm&min=0&max=300&feed=1200&baudrate=57600&allow_unlock=yes")
    assert st.axes["X"].unit == "mm" and (st.axes["X"].min, st.axes["X"].max) == (0.0, 300.0)
    assert st.feed == 1200.0 and st.link.settings.baudrate == 57600 and st.allow_unlock is True
    assert st.link.where == "/dev/ttyUSB0" and st.device.startswith("grbl:/dev/ttyUSB0")
    default = open_stage("grbl:/dev/ttyUSB0")
    assert default.axes["A"].unit == "deg" and default._map["A"].letter == "X"


def test_zaber_default_is_a_turntable_and_options_change_it():
    st = open_stage("zaber:/dev/ttyUSB1")
    ax = st._map["A"]
    assert (ax.unit, ax.min, ax.max, ax.per_microstep, ax.address, ax.axis) == ("deg", -360, 360, 0.000234375, 1, 1)
    lin = open_stage("zaber:/dev/ttyUSB1?axis=X&address=2&axis_number=1&max=50&require_home=false")
    x = lin._map["X"]
    assert (x.unit, x.address, x.max, x.per_microstep) == ("mm", 2, 50.0, 0.047625e-3) and lin.require_home is False


@pytest.mark.parametrize("spec,match", [
    ("grbl:/dev/ttyUSB0?speed=3", "key one of"),
    ("grbl:/dev/ttyUSB0?min=low", "not a valid float"),
    ("zaber:/dev/ttyUSB0?require_home=maybe", "not a valid bool"),
    ("zaber:/dev/ttyUSB0?address", "key=value"),
])
def test_bad_options_name_the_spec(spec, match):
    with pytest.raises(DeviceSpecError, match=match):
        open_stage(spec)


def test_split_query_keeps_urls():
    assert split_query("x", "socket://127.0.0.1:5000?timeout_s=0.5", {"timeout_s": float}) == (
        "socket://127.0.0.1:5000", {"timeout_s": 0.5})


def test_port_resolution(monkeypatch):
    from rigcal.drivers import ports

    fake = [PortInfo("/dev/ttyUSB3", "FT232R", 0x0403, 0x6001, "A6008isP", "FTDI", "FT232R", "1-1")]
    monkeypatch.setattr(ports, "list_ports", lambda: fake)
    assert resolve_port("grbl:A6008isP", "A6008isP") == "/dev/ttyUSB3"
    assert resolve_port("grbl:x", "serial:A6008isP") == "/dev/ttyUSB3"
    assert resolve_port("grbl:x", "/dev/ttyACM0") == "/dev/ttyACM0"
    assert resolve_port("grbl:x", "socket://h:1") == "socket://h:1"
    with pytest.raises(DeviceNotFoundError, match=r"no serial port with USB serial number 'B1'.*ttyUSB3 \(A6008isP\)"):
        resolve_port("grbl:B1", "B1")
    assert fake[0].usb_id == "0403:6001"


PLAN_AXES = {"X": {"address": 1, "axis": 1, "unit": "mm", "min": 0.0, "max": 40.0, "per_microstep": 0.047625e-3}}


def test_zaber_spec_limits_are_kept_when_the_plan_gives_axes():
    st = open_stage("zaber:/dev/ttyUSB1?min=2&max=10", axes=PLAN_AXES)
    assert (st.axes["X"].min, st.axes["X"].max) == (2.0, 10.0)
    assert st.limit_sources() == {"X": ["plan [0, 40] mm", "spec [2, 10] mm"]}
    with pytest.raises(SoftLimitError, match=r"X=12 mm is beyond the soft limits \[2, 10\]"):
        st.move_to(X=12.0)  # refused before the port is even opened
    wide = open_stage("zaber:/dev/ttyUSB1?axis=X&max=100", axes=PLAN_AXES)
    assert wide.axes["X"].max == 40.0  # a spec never widens the plan's range


def test_zaber_spec_options_fill_in_and_must_agree_with_the_plan():
    st = open_stage("zaber:/dev/ttyUSB1?address=3", axes={"X": {"unit": "mm", "min": 0, "max": 5}})
    assert (st._map["X"].address, st._map["X"].per_microstep) == (3, 0.047625e-3)
    with pytest.raises(DeviceSpecError, match="unit=m disagrees with the plan's axis X"):
        open_stage("zaber:/dev/ttyUSB1?unit=m", axes=PLAN_AXES)
    two = {**PLAN_AXES, "A": {"address": 2, "unit": "deg", "min": 0, "max": 90}}
    with pytest.raises(DeviceSpecError, match="axis=NAME"):
        open_stage("zaber:/dev/ttyUSB1?max=10", axes=two)
    assert open_stage("zaber:/dev/ttyUSB1?axis=A&max=10", axes=two).axes["A"].max == 10.0
    with pytest.raises(DeviceSpecError, match="axis=Q is not one of"):
        open_stage("zaber:/dev/ttyUSB1?axis=Q&max=10", axes=two)
    with pytest.raises(SoftLimitError, match="do not overlap"):
        open_stage("zaber:/dev/ttyUSB1?min=50", axes=PLAN_AXES)


def test_zaber_spec_units_scale_the_default_range():
    lin = open_stage("zaber:/dev/ttyUSB1?axis=X&unit=m")
    x = lin._map["X"]
    assert (x.unit, x.min, x.max, x.per_microstep) == ("m", 0.0, 0.025, 0.047625e-3)  # per_microstep in mm
    assert x.steps(0.010) == 209974
    rot = open_stage("zaber:/dev/ttyUSB1?unit=rad")
    assert rot.axes["A"].max == pytest.approx(2 * math.pi) and rot._map["A"].steps(math.pi) == 768000
    assert lin.limit_sources() == {"X": ["default [0, 0.025] m"]}
