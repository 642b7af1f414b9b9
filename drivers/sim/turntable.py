"""Simulated motion stages: a turntable (axis ``A``, degrees) and a linear stage (``X Y Z``, mm).

Motions follow a trapezoidal velocity profile (acceleration ``a``, cruise speed ``v``); all axes
of one move start together and the move lasts as long as its slowest axis. Time is simulated
by a :class:`SimClock` shared with the simulated cameras; the wall clock waits
``time_scale`` times the simulated duration (1 = real time, 0.01 = a hundred times faster,
0 = instantaneous), so tests run fast and frames still carry consistent timestamps.

A stage reports the *commanded* position, as an open-loop stepper controller does; the TRUE
position is kept apart (:meth:`SimStage.true_position`) and differs when a systematic
``step_error`` is injected: every move then travels that much further in its direction of
motion than commanded, relative to the previous position, so the error accumulates like lost
or gained steps. Homing returns both to the home position (the switch is exact).

A power cycle (:meth:`SimStage.power_cycle`) forgets the position, as a stepper controller
does: the reported position becomes 0 where the stage stands and it is no longer homed, so the
origin moves by the position it had; :meth:`SimStage.reference` tells (homed, position).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

from ..errors import DeviceSpecError, StageError
from ..protocols import Axis, StageReference, check_soft_limits

#: Wall-clock interval at which a running move updates its position and checks for stop().
_TICK_S = 0.005


class MotionStopped(StageError):
    """A move was interrupted by :meth:`SimStage.stop`; the stage stands where it stopped."""


class SimClock:
    """A thread-safe simulated clock, seconds since an arbitrary epoch."""

    def __init__(self, start_s: float = 1000.0) -> None:
        self._t = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt_s: float) -> float:
        """Move the clock ``dt_s`` >= 0 seconds forward; returns the new time."""
        if not dt_s >= 0:
            raise ValueError(f"a clock only moves forward; dt_s={dt_s!r}")
        with self._lock:
            self._t += float(dt_s)
            return self._t


def trapezoid_duration(distance: float, speed: float, accel: float) -> float:
    """Seconds to travel ``distance`` (>= 0) from rest to rest at ``speed`` and ``accel``."""
    d = abs(distance)
    if d == 0:
        return 0.0
    if d <= speed * speed / accel:  # never reaches cruise speed: triangular profile
        return 2.0 * math.sqrt(d / accel)
    return d / speed + speed / accel


def trapezoid_fraction(t: float, distance: float, speed: float, accel: float) -> float:
    """Fraction (0..1) of ``distance`` covered ``t`` seconds into a rest-to-rest move."""
    d = abs(distance)
    total = trapezoid_duration(d, speed, accel)
    if d == 0 or t >= total:
        return 1.0
    if t <= 0:
        return 0.0
    if d <= speed * speed / accel:
        half = total / 2.0
        if t <= half:
            s = 0.5 * accel * t * t
        else:
            s = d - 0.5 * accel * (total - t) ** 2
        return s / d
    ta = speed / accel
    if t <= ta:
        s = 0.5 * accel * t * t
    elif t <= total - ta:
        s = 0.5 * accel * ta * ta + speed * (t - ta)
    else:
        s = d - 0.5 * accel * (total - t) ** 2
    return s / d


@dataclass(frozen=True)
class AxisDynamics:
    """Cruise speed and acceleration of one axis, in the axis' unit per s and per s^2."""

    speed: float
    accel: float

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.accel > 0 and math.isfinite(self.speed + self.accel)):
            raise DeviceSpecError(
                f"axis speed and acceleration must be positive and finite, got {self.speed}, {self.accel}"
            )


@dataclass(frozen=True)
class MoveRecord:
    """One completed (or stopped) move: commanded and TRUE end positions, simulated times."""

    commanded: dict[str, float]
    true: dict[str, float]
    start_s: float
    end_s: float
    stopped: bool = False


class SimStage:
    """A simulated multi-axis stage implementing the ``Stage`` protocol.

    ``axes``: name -> Axis (unit, soft limits); ``dynamics``: name -> AxisDynamics;
    ``home``: the home position of each axis (inside its limits); ``step_error``: name -> the
    systematic over-travel per move in the axis' unit (0 = exact); ``time_scale`` >= 0: wall
    seconds per simulated second; ``clock``: the simulated clock (a new one if omitted).
    """

    #: the controller identity ``reference()`` reports
    controller = "sim-stage"

    def __init__(
        self,
        name: str,
        axes: Mapping[str, Axis],
        dynamics: Mapping[str, AxisDynamics],
        *,
        home: Mapping[str, float] | None = None,
        step_error: Mapping[str, float] | None = None,
        time_scale: float = 1.0,
        clock: SimClock | None = None,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale >= 0):
            raise DeviceSpecError(f"{name}: time_scale must be >= 0 (0 = instantaneous), got {time_scale!r}")
        if set(dynamics) != set(axes):
            raise DeviceSpecError(f"{name}: dynamics for axes {sorted(dynamics)} but axes are {sorted(axes)}")
        for ax in axes.values():
            if not (math.isfinite(ax.min) and math.isfinite(ax.max) and ax.min < ax.max):
                raise DeviceSpecError(
                    f"{name}: axis {ax.name} has soft limits [{ax.min:g}, {ax.max:g}]; min must be below max"
                )
        self.name = name
        self._axes = dict(axes)
        self._dyn = dict(dynamics)
        self._home = {a: 0.0 for a in axes} | dict(home or {})
        check_soft_limits(name, self._axes, self._home)
        self.step_error = {a: 0.0 for a in axes} | dict(step_error or {})
        unknown = set(self.step_error) - set(axes)
        if unknown:
            raise DeviceSpecError(f"{name}: step_error names unknown axes {sorted(unknown)}")
        self.time_scale = float(time_scale)
        self.clock = clock or SimClock()
        self._lock = threading.Lock()
        self._move_lock = threading.Lock()
        self._stop = threading.Event()
        self._pos = dict(self._home)
        self._true = dict(self._home)
        self._open = False
        self._homed = False
        self.history: list[MoveRecord] = []

    # --- Stage protocol ---------------------------------------------------------------
    @property
    def axes(self) -> dict[str, Axis]:
        return dict(self._axes)

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self.stop()
        self._open = False

    def home(self) -> None:
        """Move to the home position; afterwards the TRUE position equals the reported one."""
        self._require_open()
        self._run(dict(self._home), homing=True)
        with self._lock:
            self._true = dict(self._home)
            self._pos = dict(self._home)
        self._homed = True

    def move_to(self, **targets: float) -> None:
        """Move the named axes to absolute positions; returns when the motion is complete.

        Raises SoftLimitError (nothing moves) for a target beyond a soft limit or an unknown
        axis, MotionStopped when :meth:`stop` interrupts the move.
        """
        check_soft_limits(self.name, self._axes, targets)
        self._require_open()
        self._run({a: float(v) for a, v in targets.items()}, homing=False)

    def position(self) -> dict[str, float]:
        """The reported (commanded) position of every axis, also during a move."""
        with self._lock:
            return dict(self._pos)

    def stop(self) -> None:
        """Stop at once; callable from any thread. A running move raises MotionStopped."""
        self._stop.set()

    def reference(self) -> StageReference:
        """The controller (``controller``), homed since the last power cycle, the reported
        position as the machine position; no work offset."""
        return StageReference(self.controller, self._homed, self.position(), {a: 0.0 for a in self._axes})

    @property
    def homed(self) -> bool:
        """``home()`` ran since the stage was made or power-cycled."""
        return self._homed

    def power_cycle(self) -> None:
        """Lose power: a running move stops, the reported position becomes 0 on every axis where
        the stage stands (the TRUE position does not change) and the stage is no longer homed."""
        self._stop.set()
        with self._move_lock:  # the stopped move, if any, has returned
            with self._lock:
                self._pos = {a: 0.0 for a in self._axes}
            self._homed = False

    def set_dynamics(self, axis: str, *, speed: float | None = None, accel: float | None = None) -> None:
        """Change an axis' cruise speed and/or acceleration (axis unit per s, per s^2)."""
        if axis not in self._dyn:
            raise DeviceSpecError(f"{self.name}: no axis {axis!r}; axes are {', '.join(self._axes)}")
        old = self._dyn[axis]
        self._dyn[axis] = AxisDynamics(old.speed if speed is None else speed, old.accel if accel is None else accel)

    # --- truth ----------------------------------------------------------------------
    def true_position(self) -> dict[str, float]:
        """Where the stage really is (differs from :meth:`position` under step error)."""
        with self._lock:
            return dict(self._true)

    def move_duration(self, **targets: float) -> float:
        """Simulated seconds a move from the current position to ``targets`` takes."""
        with self._lock:
            start = dict(self._pos)
        return max(
            (trapezoid_duration(v - start[a], self._dyn[a].speed, self._dyn[a].accel) for a, v in targets.items()),
            default=0.0,
        )

    # --- motion ---------------------------------------------------------------------
    def _require_open(self) -> None:
        if not self._open:
            raise StageError(self.name, "stage is not open; call open() before moving")

    def _run(self, targets: dict[str, float], *, homing: bool) -> None:
        if not self._move_lock.acquire(blocking=False):
            raise StageError(self.name, "a move is already running; wait for it or call stop()")
        try:
            self._stop.clear()
            with self._lock:
                start_rep = dict(self._pos)
                start_true = dict(self._true)
            end_rep = dict(start_rep) | targets
            end_true = dict(start_true)
            for a, v in targets.items():
                delta = v - start_rep[a]
                if homing:
                    end_true[a] = v
                else:
                    err = math.copysign(self.step_error[a], delta) if delta != 0 else 0.0
                    end_true[a] = start_true[a] + delta + err
            durations = {
                a: trapezoid_duration(end_true[a] - start_true[a], self._dyn[a].speed, self._dyn[a].accel)
                for a in targets
            }
            total = max(durations.values(), default=0.0)
            t0_sim = self.clock.now()
            stopped = self._follow(start_rep, end_rep, start_true, end_true, durations, total, t0_sim)
            if not stopped:
                with self._lock:
                    self._pos = end_rep
                    self._true = end_true
            self.history.append(
                MoveRecord(
                    {a: self._pos[a] for a in targets},
                    {a: self._true[a] for a in targets},
                    t0_sim,
                    self.clock.now(),
                    stopped,
                )
            )
            if stopped:
                pos = ", ".join(f"{a}={self._pos[a]:.4g}" for a in targets)
                want = ", ".join(f"{a}={v:g}" for a, v in targets.items())
                raise MotionStopped(self.name, f"motion stopped at {pos} before reaching {want}")
        finally:
            self._move_lock.release()

    def _follow(self, start_rep, end_rep, start_true, end_true, durations, total, t0_sim) -> bool:
        """Advance along the profile, tick by tick; True when stop() interrupted the move."""
        if total == 0:
            return False
        if self.time_scale == 0:
            self.clock.advance(total)
            return False
        t_wall0 = time.monotonic()
        elapsed = 0.0
        while elapsed < total:
            if self._stop.wait(_TICK_S):
                self._set_along(start_rep, end_rep, start_true, end_true, durations, elapsed)
                return True
            elapsed = min(total, (time.monotonic() - t_wall0) / self.time_scale)
            self.clock.advance(max(0.0, t0_sim + elapsed - self.clock.now()))
            self._set_along(start_rep, end_rep, start_true, end_true, durations, elapsed)
        return False

    def _set_along(self, start_rep, end_rep, start_true, end_true, durations, t: float) -> None:
        with self._lock:
            for a, dur in durations.items():
                dyn = self._dyn[a]
                f = trapezoid_fraction(t, end_true[a] - start_true[a], dyn.speed, dyn.accel) if dur else 1.0
                self._true[a] = start_true[a] + f * (end_true[a] - start_true[a])
                self._pos[a] = start_rep[a] + f * (end_rep[a] - start_rep[a])


class SimTurntable(SimStage):
    """A rotary table: axis ``A`` in degrees, soft limits ``limits_deg``, home at 0 deg.

    ``step_error_deg``: systematic over-travel per move (degrees) in the direction of motion.
    ``tilt_limits_deg``: when given, the table stands on a tilt cradle, axis ``B`` in degrees with
    these soft limits, home at 0 deg, moved at ``tilt_speed_deg_s`` and ``accel_deg_s2`` (the
    world says where its hinge is: :class:`~rigcal.drivers.sim.world.TiltCradle`).
    """

    controller = "sim-turntable"

    def __init__(
        self,
        name: str = "sim:turntable",
        *,
        limits_deg: tuple[float, float] = (-360.0, 360.0),
        speed_deg_s: float = 30.0,
        accel_deg_s2: float = 60.0,
        step_error_deg: float = 0.0,
        tilt_limits_deg: tuple[float, float] | None = None,
        tilt_speed_deg_s: float = 10.0,
        time_scale: float = 1.0,
        clock: SimClock | None = None,
    ) -> None:
        lo, hi = (float(v) for v in limits_deg)
        axes = {"A": Axis("A", "deg", lo, hi)}
        dynamics = {"A": AxisDynamics(speed_deg_s, accel_deg_s2)}
        home = {"A": min(max(0.0, lo), hi)}
        if tilt_limits_deg is not None:
            blo, bhi = (float(v) for v in tilt_limits_deg)
            axes["B"] = Axis("B", "deg", blo, bhi)
            dynamics["B"] = AxisDynamics(tilt_speed_deg_s, accel_deg_s2)
            home["B"] = min(max(0.0, blo), bhi)
        super().__init__(
            name,
            axes,
            dynamics,
            home=home,
            step_error={"A": step_error_deg},
            time_scale=time_scale,
            clock=clock,
        )


class SimLinearStage(SimStage):
    """A three-axis linear stage: ``X Y Z`` in millimetres, soft limits per axis, home at 0."""

    controller = "sim-linear"

    def __init__(
        self,
        name: str = "sim:linear",
        *,
        limits_mm: Mapping[str, tuple[float, float]] | None = None,
        speed_mm_s: float = 20.0,
        accel_mm_s2: float = 100.0,
        step_error_mm: Mapping[str, float] | None = None,
        time_scale: float = 1.0,
        clock: SimClock | None = None,
    ) -> None:
        limits = {"X": (0.0, 300.0), "Y": (0.0, 300.0), "Z": (0.0, 100.0)} | dict(limits_mm or {})
        super().__init__(
            name,
            {a: Axis(a, "mm", float(lo), float(hi)) for a, (lo, hi) in limits.items()},
            {a: AxisDynamics(speed_mm_s, accel_mm_s2) for a in limits},
            home={a: min(max(0.0, lo), hi) for a, (lo, hi) in limits.items()},
            step_error=step_error_mm,
            time_scale=time_scale,
            clock=clock,
        )
