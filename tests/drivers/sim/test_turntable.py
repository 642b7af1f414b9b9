"""Simulated stages: motion profile and timing, soft limits, stop from another thread, step error."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rigcal.drivers.errors import DeviceSpecError, SoftLimitError, StageError
from rigcal.drivers.protocols import Stage
from rigcal.drivers.sim.turntable import (
    MotionStopped,
    SimClock,
    SimLinearStage,
    SimTurntable,
    trapezoid_duration,
    trapezoid_fraction,
)


def opened(stage):
    stage.open()
    return stage


def test_protocol_and_axes():
    tt = SimTurntable(limits_deg=(-90, 120))
    assert isinstance(tt, Stage)
    ax = tt.axes["A"]
    assert (ax.unit, ax.min, ax.max) == ("deg", -90, 120)
    assert tt.position() == {"A": 0.0}


def test_trapezoid_profile():
    # 90 deg at 30 deg/s, 60 deg/s^2: 0.5 s up, 2.5 s cruise, 0.5 s down.
    assert trapezoid_duration(90, 30, 60) == pytest.approx(3.5)
    # 10 deg never reaches cruise: triangular, 2 sqrt(10 / 60) s.
    assert trapezoid_duration(10, 30, 60) == pytest.approx(2 * np.sqrt(10 / 60))
    for d in (10.0, 90.0):
        T = trapezoid_duration(d, 30, 60)
        t = np.linspace(0, T, 201)
        f = np.array([trapezoid_fraction(x, d, 30, 60) for x in t])
        assert f[0] == 0 and f[-1] == 1 and np.all(np.diff(f) >= 0)
        assert f[100] == pytest.approx(0.5)  # symmetric profile
        v = np.diff(f * d) / np.diff(t)
        assert v.max() <= 30 * 1.0001


def test_instantaneous_moves_advance_the_simulated_clock():
    clock = SimClock(0.0)
    tt = opened(SimTurntable(time_scale=0.0, clock=clock))
    tt.move_to(A=90)
    assert tt.position()["A"] == 90 and tt.true_position()["A"] == 90
    assert clock.now() == pytest.approx(3.5)
    assert tt.move_duration(A=0) == pytest.approx(3.5)
    rec = tt.history[-1]
    assert rec.end_s - rec.start_s == pytest.approx(3.5) and not rec.stopped


def test_time_scale_sets_the_wall_time():
    tt = opened(SimTurntable(time_scale=0.05))
    sim = tt.move_duration(A=90)
    t0 = time.monotonic()
    tt.move_to(A=90)
    wall = time.monotonic() - t0
    # Sleeps never end early: the wall time is at least the scaled simulated time.
    assert wall >= 0.05 * sim
    assert tt.history[-1].end_s - tt.history[-1].start_s == pytest.approx(sim, rel=0.05)
    # A faster scale spends less wall time than the slower one on the same move (ratio 10).
    fast = opened(SimTurntable(time_scale=0.005))
    t0 = time.monotonic()
    fast.move_to(A=90)
    assert time.monotonic() - t0 < wall


def test_position_moves_during_a_move():
    tt = opened(SimTurntable(time_scale=0.2))
    seen = []
    th = threading.Thread(target=tt.move_to, kwargs={"A": 45})
    th.start()
    while th.is_alive():
        seen.append(tt.position()["A"])
        time.sleep(0.01)
    th.join()
    assert tt.position()["A"] == 45
    inner = [a for a in seen if 0 < a < 45]
    assert inner and np.all(np.diff(seen) >= 0)


def test_soft_limits_send_nothing():
    tt = opened(SimTurntable(limits_deg=(-90, 90), time_scale=0))
    with pytest.raises(SoftLimitError, match=r"A=100 deg is beyond the soft limits \[-90, 90\]"):
        tt.move_to(A=100)
    with pytest.raises(SoftLimitError, match="no axis 'B'"):
        tt.move_to(B=1)
    with pytest.raises(SoftLimitError):
        tt.move_to(A=float("nan"))
    assert tt.position() == {"A": 0.0} and tt.history == []


def test_stop_from_another_thread():
    tt = opened(SimTurntable(time_scale=0.5))  # 180 deg: 6.5 s simulated, 3.25 s wall
    errors = []

    def run():
        try:
            tt.move_to(A=180)
        except MotionStopped as e:
            errors.append(e)

    th = threading.Thread(target=run)
    th.start()
    while tt.position()["A"] < 2.0:
        time.sleep(0.005)
    tt.stop()
    th.join(timeout=5)
    assert not th.is_alive()
    assert len(errors) == 1 and "sim:turntable" in str(errors[0]) and "before reaching A=180" in str(errors[0])
    a = tt.position()["A"]
    assert 2.0 <= a < 180
    assert tt.history[-1].stopped and tt.history[-1].commanded["A"] == a
    # The stage is usable again.
    tt.time_scale = 0
    tt.move_to(A=10)
    assert tt.position()["A"] == 10


def test_step_error_accumulates_in_the_direction_of_motion():
    tt = opened(SimTurntable(step_error_deg=0.05, time_scale=0))
    expected_true = []
    for target, true in ((10, 10.05), (20, 20.10), (10, 10.05), (-30, -30.0), (-30, -30.0)):
        tt.move_to(A=target)
        assert tt.position()["A"] == target  # the controller believes it is there
        assert tt.true_position()["A"] == pytest.approx(true)
        expected_true.append(true)
    assert [m.true["A"] for m in tt.history] == pytest.approx(expected_true)
    assert [m.commanded["A"] for m in tt.history] == [10, 20, 10, -30, -30]
    tt.home()
    assert tt.true_position()["A"] == 0 and tt.position()["A"] == 0


def test_closed_stage_and_concurrent_moves_are_refused():
    tt = SimTurntable(time_scale=0.2)
    with pytest.raises(StageError, match="not open"):
        tt.move_to(A=5)
    tt.open()
    th = threading.Thread(target=tt.move_to, kwargs={"A": 30})
    th.start()
    while tt.position()["A"] == 0:
        time.sleep(0.002)
    with pytest.raises(StageError, match="already running"):
        tt.move_to(A=1)
    th.join()
    assert tt.position()["A"] == 30


def test_bad_configuration():
    with pytest.raises(DeviceSpecError, match="time_scale"):
        SimTurntable(time_scale=-1)
    with pytest.raises(DeviceSpecError, match="speed"):
        SimTurntable(speed_deg_s=0)
    with pytest.raises(DeviceSpecError, match=r"limits \[30, 10\]"):
        SimTurntable(limits_deg=(30, 10))
    with pytest.raises(DeviceSpecError, match="step_error"):
        SimLinearStage(step_error_mm={"Q": 0.1})
    # Home is the limit nearest 0 when 0 lies outside the limits.
    assert SimTurntable(limits_deg=(10, 20)).position() == {"A": 10.0}


def test_linear_stage_moves_axes_together():
    clock = SimClock(0.0)
    st = opened(SimLinearStage(speed_mm_s=20, accel_mm_s2=100, time_scale=0, clock=clock))
    assert {a.unit for a in st.axes.values()} == {"mm"}
    st.move_to(X=100, Y=20)
    assert st.position() == {"X": 100, "Y": 20, "Z": 0}
    # The move lasts as long as its longest axis: 100 mm at 20 mm/s, 100 mm/s^2.
    assert clock.now() == pytest.approx(trapezoid_duration(100, 20, 100))
    with pytest.raises(SoftLimitError):
        st.move_to(Z=150)


def test_reference_tells_homing_and_position():
    tt = opened(SimTurntable(limits_deg=(-90, 120), time_scale=0.0))
    ref = tt.reference()
    assert (ref.controller, ref.homed, ref.machine_position, ref.work_offset) == (
        "sim-turntable", False, {"A": 0.0}, {"A": 0.0})
    tt.home()
    tt.move_to(A=30)
    ref = tt.reference()
    assert ref.homed is True and ref.machine_position == {"A": 30.0}
    lin = SimLinearStage(time_scale=0)
    assert lin.reference().controller == "sim-linear" and lin.reference().work_offset == {"X": 0.0, "Y": 0.0, "Z": 0.0}


def test_a_power_cycle_moves_the_origin_to_where_the_stage_stands():
    tt = opened(SimTurntable(limits_deg=(-90, 120), time_scale=0.0))
    tt.home()
    tt.move_to(A=30)
    before = tt.reference()
    tt.power_cycle()
    assert tt.position() == {"A": 0.0} and tt.true_position() == {"A": 30.0}  # the platter did not turn
    now = tt.reference()
    assert now.homed is False and tt.homed is False
    assert before.differences(now) == ["the stage was homed and is not any more (power cycle or reset)",
                                       "machine position of A was 30, is now 0"]
    tt.move_to(A=90)  # 90 from the new origin: 120 at the platter
    assert tt.true_position()["A"] == pytest.approx(120.0)
    tt.home()
    assert tt.true_position() == {"A": 0.0} and tt.reference().homed is True


def test_a_power_cycle_during_a_move_stops_it():
    tt = opened(SimTurntable(time_scale=0.2))
    errors = []

    def move():
        try:
            tt.move_to(A=90)
        except MotionStopped as e:
            errors.append(e)

    t = threading.Thread(target=move)
    t.start()
    time.sleep(0.15)
    tt.power_cycle()
    t.join(2.0)
    assert not t.is_alive() and len(errors) == 1
    assert tt.position() == {"A": 0.0} and 0.0 < tt.true_position()["A"] < 90.0
