"""Zaber motion devices over the Zaber ASCII protocol, as a ``Stage``.

Protocol (Zaber ASCII protocol manual): a command ``/d a id command data`` goes to device ``d``
(1–99 on a daisy chain; 0 for all) and axis ``a`` (0 for the whole device); each addressed device
replies ``@dd a id OK|RJ IDLE|BUSY FL data``. ``id`` is a message id (0–99) that lets the driver
drop stale replies after a retry; ``FL`` is the highest-priority warning flag (``--`` when none):
``F…`` are faults (the driver stops and raises), ``W…`` warnings (``WR``/``WH``: no reference
position, the axis must be homed), ``N…`` notices (``NI``: a move was interrupted).

Units: positions on the wire are integer microsteps. Each plan axis has a ``unit`` from
``rigcal.calib.units`` (``deg``/``rad`` rotary, ``mm``/``m``/``um`` linear) and ``per_microstep``
(> 0) in the axis kind's *native* unit: millimetres per microstep for a linear axis (0.047625e-3
for an X-LSM), degrees per microstep for a rotary one (0.000234375 for an X-RSW), whatever the
plan's unit. The driver converts: ``position()`` and the soft limits are in the plan's unit.

Soft limits: the plan's, those of the device spec (``zaber:PORT?min=0&max=10``, in the axis
unit) and the device's own ``limit.min``/``limit.max`` (read on ``open()``) are intersected;
``axes`` gives the effective limits after ``open()``, ``limit_sources()`` where each came from.

A move is complete when ``get pos`` replies IDLE at the target; idle anywhere else is a fault.
Any timeout or protocol error sends ``stop`` to the devices involved, then raises.

Recovery: notices such as ``NI`` (left by our own ``stop``) are cleared on ``open()`` and before
every move; a stall (``FS``) or another motion fault is cleared too, but the axis must then be
homed before it moves again (``rigcal capture --resume SESSION --home``). Other faults refuse.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from rigcal.calib.units import axis_kind, check_unit, factor, native_unit

from .errors import (
    DeviceDisconnectedError,
    DeviceError,
    DeviceSpecError,
    DeviceTimeoutError,
    SoftLimitError,
    StageError,
)
from .protocols import Axis, StageReference
from .serial_link import split_query
from .serial_stage import SerialStage
from .spec_axis import merge_spec_axis

#: warning flags -> meaning (Zaber ASCII protocol manual, "Warning Flags")
ZABER_FLAGS: dict[str, str] = {
    "FF": "critical system error", "FZ": "peripheral inactive", "FD": "driver disabled",
    "FQ": "encoder error", "FS": "stalled and stopped", "FT": "excessive twist",
    "FB": "stream bounds error", "FP": "interpolated path deviation", "FE": "limit error",
    "FV": "overvoltage or undervoltage: driver disabled", "FH": "hardware emergency stop",
    "FN": "peripheral not supported", "FI": "index error", "FA": "analog encoder sync error",
    "WH": "device not homed", "WL": "unexpected limit trigger", "WS": "stalled with recovery",
    "WV": "voltage out of range", "WT": "controller temperature high", "WM": "displaced when stationary",
    "WR": "no reference position", "WP": "invalid calibration type", "NC": "manual control",
    "NI": "movement interrupted", "ND": "stream discontinuity", "NU": "setting update pending",
    "NJ": "joystick calibrating", "NR": "value rounded", "NT": "value truncated",
}  # fmt: skip

#: faults a move leaves latched: cleared on open or before homing, but the axis must be homed
#: again before it moves (its position is no longer trusted), and warnings that say the same
REHOME_FLAGS: frozenset[str] = frozenset({"FS", "FT", "FE", "FP", "FB", "WS", "WL", "WM"})

#: what the operator types to re-reference the axes of an interrupted capture
RESUME_HOME = "rigcal capture --resume SESSION --home"

#: rejection reasons in the data field of an RJ reply
ZABER_REJECTIONS: dict[str, str] = {
    "AGAIN": "the command cannot be processed now; send it again",
    "BADAXIS": "the axis number is not on this device",
    "BADCOMMAND": "the command is unknown or not allowed in the current state",
    "BADDATA": "the data is out of range or malformed (a target beyond the device's limit.min/limit.max?)",
    "BADMESSAGEID": "the message id is not 0–99",
    "DEVICEONLY": "the command must go to axis 0",
    "FULL": "the device's buffer is full",
    "LOCKSTEP": "the axis is part of a lockstep group",
    "NOACCESS": "the setting needs a higher access level",
    "PARKED": "the device is parked; unpark it first",
    "STATUSBUSY": "the device is busy; wait for IDLE",
}  # fmt: skip

_REPLY_RE = re.compile(
    r"^@(\d{2}) (\d+) (?:(\d{1,3}) )?(OK|RJ) (IDLE|BUSY) (\S\S) ?(.*?)(?::([0-9A-Fa-f]{2}))?$"
)


class ZaberError(StageError):
    """A Zaber device fault."""


class ZaberRejectedError(ZaberError):
    """The device answered RJ; ``reason`` is its data word (BADDATA, BADCOMMAND, …)."""

    def __init__(self, device: str, command: str, reason: str) -> None:
        why = ZABER_REJECTIONS.get(reason, "see the Zaber ASCII protocol manual")
        super().__init__(device, f"rejected {command!r}: {reason} ({why})")
        self.command, self.reason = command, reason


def _fault_advice(flag: str) -> str:
    """What the operator does about fault ``flag``, as commands, not driver methods."""
    if flag in REHOME_FLAGS:
        return (f"free the axis (obstruction, load, speed or acceleration too high), then run {RESUME_HOME}: "
                "homing re-references the axis")
    return f"clear the cause (the flag goes with it, or power-cycle the device), then run {RESUME_HOME}"


class ZaberFaultError(ZaberError):
    """A fault flag (F…) is active on an axis; motion was stopped."""

    def __init__(self, device: str, where: str, flag: str) -> None:
        super().__init__(
            device, f"fault {flag} ({ZABER_FLAGS.get(flag, 'unknown flag')}) on {where}; motion stopped. "
            + _fault_advice(flag),
        )
        self.flag = flag


class ZaberNotHomedError(ZaberError):
    """The axis has no trusted reference position (WR/WH at power-up, or after a stall); it must
    be homed before it moves."""


class ZaberInterruptedError(ZaberError):
    """A move ended early (NI): stopped by a command or another client, not by this driver."""


class ZaberPositionError(ZaberError):
    """A move ended idle at a position other than the commanded one (and was not interrupted)."""


class ZaberStoppedError(ZaberError):
    """The move was stopped by ``stop()``."""


class ZaberProtocolError(ZaberError):
    """A reply that is not Zaber ASCII (noise, wrong baud rate, bad checksum)."""


class ZaberTimeoutError(DeviceTimeoutError):
    """No reply after every retry, or a move not complete in time; motion was stopped."""


@dataclass(frozen=True)
class ZaberReply:
    """One reply: device number, axis, message id (or None), ok (False for RJ), busy, flag, data."""

    address: int
    axis: int
    mid: int | None
    ok: bool
    busy: bool
    flag: str
    data: str


def lrc(payload: str) -> str:
    """Zaber's longitudinal redundancy check of ``payload``: two uppercase hex digits."""
    return f"{(256 - sum(payload.encode('ascii')) % 256) % 256:02X}"


def parse_reply(line: str) -> ZaberReply | None:
    """Parse ``@01 1 07 OK IDLE -- 12345``; None for other message kinds (alerts ``!``, info ``#``).
    Raises ValueError on a checksum mismatch."""
    m = _REPLY_RE.match(line.strip())
    if not m:
        return None
    if m.group(8) is not None:
        body = line.strip()[1 : line.strip().rindex(":")]
        if not body.isascii():  # bytes the link could not decode: the line was corrupted
            raise ValueError(f"checksummed reply {line!r} is not ASCII")
        if lrc(body) != m.group(8).upper():
            raise ValueError(f"checksum {m.group(8)} of {line!r} should be {lrc(body)}")
    return ZaberReply(int(m.group(1)), int(m.group(2)), int(m.group(3)) if m.group(3) else None,
                      m.group(4) == "OK", m.group(5) == "BUSY", m.group(6), m.group(7).strip())


@dataclass(frozen=True)
class ZaberAxis:
    """A plan axis on a Zaber device: ``address`` 1–99, ``axis`` 1–9; ``unit`` from
    ``rigcal.calib.units`` (UnitError otherwise); soft limits ``min``/``max`` in ``unit``;
    ``per_microstep`` (> 0) in the *native* unit of the axis kind: mm per microstep for a linear
    axis, deg per microstep for a rotary one, whatever ``unit`` is."""

    name: str
    address: int
    axis: int
    unit: str
    min: float
    max: float
    per_microstep: float

    def __post_init__(self) -> None:
        check_unit(self.unit)

    def as_axis(self) -> Axis:
        return Axis(self.name, self.unit, self.min, self.max)

    @property
    def unit_per_microstep(self) -> float:
        """One microstep in ``unit`` (``per_microstep`` converted from the native unit)."""
        return self.per_microstep / factor(self.unit, native_unit(self.unit))

    def value(self, steps: int) -> float:
        """``steps`` microsteps in ``unit``."""
        return steps * self.unit_per_microstep

    def steps(self, value: float) -> int:
        """Microsteps for ``value`` (in ``unit``), rounded but never past the soft limits."""
        per = self.unit_per_microstep
        lo = math.ceil(self.min / per - 1e-9)
        hi = math.floor(self.max / per + 1e-9)
        return int(min(max(round(value / per), lo), hi))


#: the largest position a device can be sent, in microsteps (a 32-bit signed integer)
MAX_MICROSTEPS = 2**31 - 1

#: native units per microstep when an axis does not say (X-RSW rotary, X-LSM linear)
DEFAULT_PER_MICROSTEP = {"rotary": 0.000234375, "linear": 0.047625e-3}


def _axis_map(axes: Mapping[str, Any] | None) -> dict[str, ZaberAxis]:
    if not axes:
        axes = {"X": {"address": 1, "axis": 1, "unit": "mm", "min": 0.0, "max": 25.0,
                      "per_microstep": 0.047625e-3}}
    out: dict[str, ZaberAxis] = {}
    for name, spec in axes.items():
        if isinstance(spec, ZaberAxis):
            ax = spec
        else:
            d = dict(spec if isinstance(spec, Mapping) else vars(spec))
            unit = check_unit(str(d.get("unit", "mm")))
            try:
                per = float(d.get("per_microstep", DEFAULT_PER_MICROSTEP[axis_kind(unit)]))
                ax = ZaberAxis(str(name), int(d.get("address", 1)), int(d.get("axis", 1)), unit,
                               float(d.get("min", -math.inf)), float(d.get("max", math.inf)), per)
            except (TypeError, ValueError, OverflowError) as e:
                raise DeviceSpecError(f"zaber axis {name!r}: address, axis, min, max and per_microstep must be "
                                      f"numbers ({e})") from None
        if not (1 <= ax.address <= 99 and 1 <= ax.axis <= 9):
            raise DeviceSpecError(f"zaber axis {name!r}: address must be 1–99 and axis 1–9, got {ax}")
        if not (ax.per_microstep > 0 and math.isfinite(ax.per_microstep) and math.isfinite(ax.min)
                and math.isfinite(ax.max) and ax.min <= ax.max):
            raise DeviceSpecError(
                f"zaber axis {name!r}: need 0 < per_microstep < inf and finite min <= max, got {ax}")
        if max(abs(ax.min), abs(ax.max)) / ax.unit_per_microstep > MAX_MICROSTEPS:
            raise DeviceSpecError(
                f"zaber axis {name!r}: limits [{ax.min:g}, {ax.max:g}] {ax.unit} are beyond ±2^31 microsteps of "
                f"{ax.per_microstep:g} {native_unit(ax.unit)}; is per_microstep in {native_unit(ax.unit)}?")
        out[str(name)] = ax
    return out


def _describe(lo: float, hi: float, unit: str) -> str:
    return f"[{lo:g}, {hi:g}] {unit}"


def _intersect(device: str, ax: ZaberAxis, lo: float, hi: float, source: str) -> ZaberAxis:
    """``ax`` with its limits narrowed to [lo, hi]; SoftLimitError when nothing is left."""
    new_lo, new_hi = max(ax.min, lo), min(ax.max, hi)
    if not new_lo <= new_hi:
        raise SoftLimitError(
            device, f"axis {ax.name}: the limits {_describe(ax.min, ax.max, ax.unit)} and the {source} limits "
            f"{_describe(lo, hi, ax.unit)} do not overlap; correct the plan's stage axes or the device spec",
        )
    return replace(ax, min=new_lo, max=new_hi)


class ZaberStage(SerialStage):
    """Zaber devices on one port as a ``Stage``. ``where``: port path, ``socket://`` URL or USB
    serial number. ``timeout_s`` per reply, ``retries`` re-sends before giving up (every command
    the driver sends is idempotent: absolute moves and reads), ``require_home``: refuse to move
    an axis without a reference position.

    ``axes``: the axes with their limits, which came from ``limits_from`` (``"plan"``, ``"spec"``,
    ``"default"``); ``spec_limits``: axis -> (min, max) in the axis unit from the device spec,
    intersected with them; ``device_limits``: also read the devices' ``limit.min``/``limit.max``
    on ``open()`` and intersect them.
    """

    _stopped_error = ZaberStoppedError

    def __init__(
        self,
        where: str,
        *,
        device: str | None = None,
        axes: Mapping[str, Any] | None = None,
        limits_from: str = "plan",
        spec_limits: Mapping[str, tuple[float, float]] | None = None,
        device_limits: bool = True,
        baudrate: int = 115200,
        timeout_s: float = 0.5,
        retries: int = 2,
        poll_interval_s: float = 0.05,
        move_timeout_s: float = 60.0,
        home_timeout_s: float = 120.0,
        open_retries: int = 3,
        retry_interval_s: float = 0.5,
        reconnect_timeout_s: float = 5.0,
        require_home: bool = True,
        checksums: bool = False,
    ) -> None:
        device = device or f"zaber:{where}"
        self._map = _axis_map(axes)
        self._sources: dict[str, list[str]] = {
            n: [f"{limits_from} {_describe(a.min, a.max, a.unit)}"] for n, a in self._map.items()}
        for name, (lo, hi) in (spec_limits or {}).items():
            if math.isnan(lo) or math.isnan(hi):
                raise DeviceSpecError(f"{device}: min/max of axis {name!r} must be numbers, got {lo}, {hi}")
            if name not in self._map:
                raise DeviceSpecError(f"{device}: limits for axis {name!r}, but the axes are {', '.join(self._map)}")
            self._map[name] = _intersect(device, self._map[name], float(lo), float(hi), "device spec")
            self._sources[name].append(f"spec {_describe(float(lo), float(hi), self._map[name].unit)}")
        self._configured = dict(self._map)  # before the devices' own limits are known
        self._configured_sources = {n: list(v) for n, v in self._sources.items()}
        super().__init__(
            where, device, {n: a.as_axis() for n, a in self._map.items()},
            baudrate=baudrate, timeout_s=timeout_s, poll_interval_s=poll_interval_s,
            move_timeout_s=move_timeout_s, home_timeout_s=home_timeout_s, open_retries=open_retries,
            retry_interval_s=retry_interval_s, reconnect_timeout_s=reconnect_timeout_s,
        )
        self.device_limits = device_limits
        self.retries = retries
        self.require_home = require_home
        self.checksums = checksums
        self.flags: dict[str, set[str]] = {n: set() for n in self._map}  # flags seen per axis
        self.cleared: dict[str, list[str]] = {n: [] for n in self._map}  # flags this driver cleared
        self.stale_replies = 0
        self._mid = 0
        self._must_home: dict[str, str] = {}  # axis -> the flag that made its position untrusted

    # -- extras ----------------------------------------------------------------------------------
    def limit_sources(self) -> dict[str, list[str]]:
        """Axis -> where its limits came from, one ``"source [min, max] unit"`` per source
        (``plan``/``spec``/``default``, ``spec``, ``device limit.min/limit.max``); ``axes`` holds
        their intersection."""
        return {n: list(v) for n, v in self._sources.items()}

    def warnings(self, name: str) -> list[str]:
        """The flags active on axis ``name`` (``warnings`` command)."""
        with self._operation():
            return self._warnings(self._map[name])

    def clear_warnings(self, name: str) -> list[str]:
        """``warnings clear`` on axis ``name``; returns the flags that were active."""
        with self._operation():
            flags = self._warnings(self._map[name], clear=True)
            self.flags[name].clear()
            return flags

    def reference(self) -> StageReference:
        """Device id, serial number and firmware of every device in use (``get deviceid``,
        ``get system.serial``, ``get version``); homed when no axis has ``WR``/``WH`` (nor an
        untrusted position after a stall); the position in the axis units; no work offset."""
        with self._operation():
            self._ready()
            ids = []
            for address in sorted({a.address for a in self._map.values()}):
                words = [f"{label} {self._device_setting(address, setting)}"
                         for label, setting in (("id", "deviceid"), ("serial", "system.serial"),
                                                ("firmware", "version"))]
                ids.append(f"zaber device {address} " + " ".join(words))
            homed = True
            for n, ax in self._map.items():
                flags = self._warnings(ax)
                self.flags[n] |= set(flags)
                if "WR" in flags or "WH" in flags or n in self._must_home:
                    homed = False
            return StageReference("; ".join(ids), homed, self._read_position(), {n: 0.0 for n in self._map})

    # -- SerialStage protocol --------------------------------------------------------------------
    def _connect(self) -> None:
        """Drop what the devices sent before; clear the notices a stop left behind (NI); note the
        axes a stall left untrusted (FS stays latched until they are homed, also across processes);
        raise ZaberFaultError for any other fault; read the devices' own limits."""
        self.link.drain(quiet_s=0.02, max_s=0.2)
        for n, ax in self._map.items():
            flags = self._warnings(ax)
            self.flags[n] = set(flags)
            where = f"device {ax.address} axis {ax.axis} ({n})"
            for f in flags:
                if f.startswith("F") and f not in REHOME_FLAGS:
                    raise ZaberFaultError(self.device, where, f)
            self._clear_left_over(n, flags, rehome=False)
        self._read_device_limits()

    def _home(self) -> None:
        for n, ax in self._map.items():
            flags = self._warnings(ax)
            for f in flags:
                if f.startswith("F") and f not in REHOME_FLAGS:
                    raise ZaberFaultError(self.device, f"device {ax.address} axis {ax.axis} ({n})", f)
            self._clear_left_over(n, flags, rehome=True)
        for ax in self._map.values():
            self._request(ax, "home")
        self._wait(list(self._map), None, self.home_timeout_s, "home")
        for n in self._map:
            self.flags[n] -= {"WR", "WH"}
            self._must_home.pop(n, None)

    def _move(self, targets: Mapping[str, float]) -> None:
        goal = {n: self._map[n].steps(float(v)) for n, v in targets.items()}
        for n in goal:
            if n in self._must_home and (self.require_home or self._must_home[n].startswith("F")):
                flag = self._must_home[n]
                raise ZaberNotHomedError(
                    self.device, f"axis {n} reported {flag} ({ZABER_FLAGS.get(flag, 'unknown flag')}): its position "
                    f"is no longer trusted; run {RESUME_HOME} (homing re-references the axis)",
                )
            r = self._request(self._map[n], "")
            self._check_flags(n, r, moving=False)
            if r.flag.startswith("N"):  # left by an earlier stop or interruption, already reported
                self._clear_left_over(n, self._warnings(self._map[n]), rehome=False)
        for n, steps in goal.items():
            self._request(self._map[n], f"move abs {steps}")
        self._wait(list(goal), goal, self.move_timeout_s, f"move to {dict(targets)}")

    def _read_position(self) -> dict[str, float]:
        return {n: ax.value(self._pos_steps(ax)[0]) for n, ax in self._map.items()}

    def _send_stop(self) -> None:
        """``stop`` to every device in use; the replies are left to the thread owning the port."""
        for address in sorted({a.address for a in self._map.values()}):
            self._send(address, 0, "stop")

    def _finish_stop(self) -> None:
        self.link.drain(quiet_s=0.02, max_s=0.2)
        self._stop_flag.clear()

    def _timed_out(self, what: str, timeout_s: float) -> ZaberTimeoutError:
        """Sends ``stop`` first: a move that did not complete in time must not go on."""
        self._halt()
        return ZaberTimeoutError(self.device, f"{what} not complete after {timeout_s:g} s; stop sent")

    # -- internals -------------------------------------------------------------------------------
    def _send(self, address: int, axis: int, command: str) -> int:
        self._mid = (self._mid + 1) % 100
        body = f"{address} {axis} {self._mid} {command}".rstrip()
        line = "/" + body + (":" + lrc(body) if self.checksums else "")
        self.link.write(line.encode("ascii") + b"\n")
        return self._mid

    def _request(self, ax: ZaberAxis, command: str) -> ZaberReply:
        """Send ``command`` to ``ax``, re-sending on silence; RJ raises ZaberRejectedError."""
        return self._ask(ax.address, ax.axis, command)

    def _ask(self, address: int, axis: int, command: str) -> ZaberReply:
        """Send ``command`` to device ``address`` axis ``axis`` (0: the device), re-sending on
        silence; RJ raises ZaberRejectedError."""
        for _attempt in range(self.retries + 1):
            mid = self._send(address, axis, command)
            deadline = time.monotonic() + self.timeout_s
            while True:
                line = self.link.readline(max(0.0, deadline - time.monotonic()))
                if line is None:
                    break
                try:
                    r = parse_reply(line)
                except ValueError as e:
                    self._halt()
                    raise ZaberProtocolError(self.device, str(e)) from e
                if r is None:
                    if line[:1] in ("!", "#"):
                        continue  # alerts and info messages are not replies
                    self._halt()
                    raise ZaberProtocolError(
                        self.device, f"unexpected {line!r} waiting for the reply to {command!r}; is the "
                        "baud rate right and is this a Zaber device in ASCII mode?"
                    )
                if r.mid != mid or r.address != address:
                    self.stale_replies += 1
                    continue
                if not r.ok:
                    raise ZaberRejectedError(self.device, f"/{address} {axis} {command}", r.data)
                return r
        self._halt()
        raise ZaberTimeoutError(
            self.device, f"no reply to {command!r} from device {address} axis {axis} after "
            f"{self.retries + 1} attempt(s) of {self.timeout_s:g} s; stop sent",
        )

    def _warnings(self, ax: ZaberAxis, clear: bool = False) -> list[str]:
        """The flags active on ``ax`` (``warnings``, or ``warnings clear`` which also clears them)."""
        return self._request(ax, "warnings clear" if clear else "warnings").data.split()[1:]

    def _clear_left_over(self, name: str, flags: list[str], rehome: bool) -> None:
        """``warnings clear`` when ``flags`` holds notices (NI after a stop), so that the next
        move's flags are its own. A latched motion fault (FS after a stall) leaves the axis to be
        homed before it moves; it is cleared only when ``rehome`` (just before homing), so that it
        is still there for the next process until then. WR/WH stay until the axis is homed."""
        latched = [f for f in flags if f in REHOME_FLAGS]
        for f in latched:
            self._must_home.setdefault(name, f)
        if latched and not rehome:
            return  # clearing the notices would clear the stall with them
        if not latched and not any(f.startswith("N") for f in flags):
            return
        self._warnings(self._map[name], clear=True)
        self.cleared[name] += [f for f in flags if f not in ("WR", "WH")]
        self.flags[name] &= {"WR", "WH"}

    def _device_setting(self, address: int, setting: str) -> str:
        """``get SETTING`` of a whole device; "?" when the device does not know the setting."""
        try:
            return self._ask(address, 0, f"get {setting}").data.strip() or "?"
        except ZaberRejectedError:
            return "?"

    def _read_device_limits(self) -> None:
        """Intersect the configured limits with each axis' ``limit.min``/``limit.max`` (microsteps)."""
        self._map = dict(self._configured)
        self._sources = {n: list(v) for n, v in self._configured_sources.items()}
        if self.device_limits:
            for n, ax in self._configured.items():
                try:
                    lo, hi = (int(self._request(ax, f"get {s}").data.split()[0]) for s in ("limit.min", "limit.max"))
                except ZaberRejectedError:
                    continue  # a device without these settings: the configured limits stand
                except (ValueError, IndexError) as e:
                    raise ZaberProtocolError(self.device, f"axis {n}: limit.min/limit.max are not numbers ({e})") from e
                vlo, vhi = ax.value(lo), ax.value(hi)
                self._map[n] = _intersect(self.device, ax, vlo, vhi, "device's limit.min/limit.max")
                self._sources[n].append(f"device limit.min/limit.max {_describe(vlo, vhi, ax.unit)}")
        self._axes = {n: a.as_axis() for n, a in self._map.items()}

    def _pos_steps(self, ax: ZaberAxis) -> tuple[int, ZaberReply]:
        with self._timed_poll():
            r = self._request(ax, "get pos")
        try:
            return int(r.data.split()[0]), r
        except (ValueError, IndexError) as e:
            self._halt()
            raise ZaberProtocolError(self.device, f"'get pos' answered {r.data!r}, not a number") from e

    def _check_flags(self, name: str, r: ZaberReply, moving: bool) -> None:
        if r.flag == "--":
            return
        self.flags[name].add(r.flag)
        ax = self._map[name]
        where = f"device {ax.address} axis {ax.axis} ({name})"
        if r.flag.startswith("F"):
            self._halt()
            if r.flag in REHOME_FLAGS:
                self._must_home.setdefault(name, r.flag)
            raise ZaberFaultError(self.device, where, r.flag)
        if not moving and self.require_home and r.flag in ("WR", "WH"):
            raise ZaberNotHomedError(
                self.device, f"{where} has no reference position ({r.flag}: {ZABER_FLAGS[r.flag]}); home it "
                f"first: rigcal capture … --home (or {RESUME_HOME})",
            )

    def _wait(self, names: list[str], goal: dict[str, int] | None, timeout_s: float, what: str) -> None:
        pending = list(names)

        def done() -> bool:
            for n in list(pending):
                ax = self._map[n]
                steps, r = self._pos_steps(ax)
                self._check_flags(n, r, moving=True)
                if r.busy:
                    continue
                if goal is not None and steps == goal[n]:
                    pending.remove(n)  # the reported position is the commanded one
                    continue
                if r.flag == "NI":
                    self.clear_warnings(n)
                    raise ZaberInterruptedError(
                        self.device, f"{what} was interrupted (NI) on axis {n} at {steps} microsteps "
                        f"({ax.value(steps):g} {ax.unit}); run the capture again with --resume"
                    )
                if goal is not None:
                    raise ZaberPositionError(
                        self.device, f"{what}: axis {n} stopped at {steps} microsteps ({ax.value(steps):g} "
                        f"{ax.unit}), not the commanded {goal[n]} ({ax.value(goal[n]):g} {ax.unit}); check for "
                        f"an obstruction or a limit sensor, then run {RESUME_HOME}",
                    )
                pending.remove(n)
            return not pending

        self._wait_until(done, timeout_s, what)

    def _halt(self) -> None:
        """``stop`` to every device in use; best effort (the port may be the problem)."""
        try:
            self._send_stop()
        except (DeviceDisconnectedError, DeviceError):
            return


_SPEC_OPTIONS: dict[str, type] = {
    "axis": str, "address": int, "axis_number": int, "unit": str, "min": float, "max": float,
    "per_microstep": float, "baudrate": int, "timeout_s": float, "retries": int, "poll_interval_s": float,
    "move_timeout_s": float, "home_timeout_s": float, "open_retries": int, "retry_interval_s": float,
    "reconnect_timeout_s": float, "require_home": bool, "checksums": bool, "device_limits": bool,
}
_AXIS_KEYS = ("axis", "address", "axis_number", "unit", "min", "max", "per_microstep")


def _same_value(key: str, plan: Any, spec: Any) -> bool:
    """A plan's and a spec's value of ``key`` agree: the plan gives none, or as text, or as numbers."""
    return plan is None or str(plan) == str(spec) or _same_number(plan, spec)


def _same_number(a: Any, b: Any) -> bool:
    try:
        return float(a) == float(b)
    except (TypeError, ValueError):
        return False


def open_zaber_stage(where: str, **options: Any) -> ZaberStage:
    """Factory for ``zaber:WHERE[?key=value&…]`` specs (see ``drivers/specs.py``).

    One axis can be described in the spec: ``zaber:/dev/ttyUSB1?axis=X&unit=mm&min=0&max=25&per_microstep=0.000047625``
    (``per_microstep`` in mm for a linear axis, deg for a rotary one; ``min``/``max`` in ``unit``);
    the default is a rotary stage ``A`` in degrees on device 1 axis 1 (X-RSW: 0.000234375 deg per
    microstep, soft limits ±360), so that a turntable plan runs unchanged; ``axes=`` (a plan's
    axes) for several. With ``axes=``, the spec's ``min``/``max`` narrow the named axis (``axis=``,
    or the only one) and its other keys fill in what the plan leaves out."""
    spec = f"zaber:{where}"
    port, opts = split_query(spec, where, _SPEC_OPTIONS)
    opts.update(options)
    axis = {k: opts.pop(k) for k in _AXIS_KEYS if k in opts}
    if opts.get("axes"):
        name = axis.pop("axis", None)
        if "axis_number" in axis:
            axis["axis"] = axis.pop("axis_number")
        spec_limits: dict[str, tuple[float, float]] = {}
        if axis:  # a spec naming only the axis leaves the plan's axes as they are
            opts["axes"], spec_limits = merge_spec_axis(spec, opts["axes"], name, axis, _same_value)
        return ZaberStage(port, device=spec, spec_limits=spec_limits, **opts)
    opts.pop("axes", None)
    name = str(axis.pop("axis", "A"))
    kind = axis_kind(check_unit(str(axis.get("unit", "deg" if name == "A" else "mm"))))
    base = ({"unit": "deg", "min": -360.0, "max": 360.0} if kind == "rotary"
            else {"unit": "mm", "min": 0.0, "max": 25.0})
    if "unit" in axis and axis["unit"] != base["unit"] and not ("min" in axis and "max" in axis):
        u = str(axis["unit"])  # the default range, in the unit asked for
        base = {"unit": u, "min": base["min"] * factor(base["unit"], u), "max": base["max"] * factor(base["unit"], u)}
    if "axis_number" in axis:
        axis["axis"] = axis.pop("axis_number")
    source = "spec" if "min" in axis or "max" in axis else "default"
    opts["axes"] = {name: {**base, "per_microstep": DEFAULT_PER_MICROSTEP[kind], "address": 1, **axis}}
    return ZaberStage(port, device=spec, limits_from=source, **opts)
