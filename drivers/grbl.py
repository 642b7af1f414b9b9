"""GRBL 1.1 motion controllers over serial, as a ``Stage`` (turntable in degrees, linear axes in mm).

Protocol (GRBL 1.1 documentation, "Interface" page, and the firmware's ``report.c``/``protocol.c``):

- the board resets when the port opens (DTR) and sends ``Grbl 1.1h ['$' for help]`` after booting;
  pyserial flushes its input on open, so the banner may be missed: then the driver wakes the board
  (``\\r\\n\\r\\n``) and asks for a soft reset (``0x18``), which answers with a new banner.
- every line is answered ``ok`` or ``error:N``; push messages (``ALARM:N``, ``[MSG:…]``, a banner)
  come at any time. Codes are decoded to the messages of GRBL's ``error_codes_en_US.csv`` and
  ``alarm_codes_en_US.csv``.
- streaming uses character counting: the bytes of sent but unacknowledged lines never exceed the
  127 usable bytes of GRBL's RX buffer.
- real-time bytes, never buffered: ``?`` status, ``!`` feed hold, ``~`` resume, ``0x18`` soft reset.

Coordinates: everything the driver sends, checks and reports is in GRBL's *machine* coordinates.
Moves are ``G53 G1`` (machine coordinates whatever work offset the controller holds); a status
report gives ``MPos`` or, with ``$10`` bit 0 clear, ``WPos`` with a ``WCO`` field only every 10–30
reports: the last WCO is kept (GRBL sends it in the first report after any change) and read with
``$#``/``$G`` when unknown, so ``position()`` never mixes work and machine positions. A move is
complete when a report says ``Idle`` at the target; ``Idle`` anywhere else is a ``GrblPositionError``.

Limits: an axis' soft limits are the plan's (or the default turntable's), intersected with those of
the device spec and, when the controller's soft limits are on (``$20=1``), with GRBL's machine space
``[-$130, 0]`` per axis (``system_check_travel_limits``; ``[0, $130]`` for an axis whose ``$23`` bit
is set when the firmware was built with ``HOMING_FORCE_SET_ORIGIN``: ``force_set_origin=True``).
``axes`` after ``open()`` are the effective limits; ``limit_sources()`` says where each came from.

Units: a plan axis' ``unit`` is one of ``rigcal.calib.units`` (others raise ``UnitError``). GRBL's
unit is the native one (degrees for a rotary axis configured in steps/degree, mm for a linear one);
values are converted, so a ``rad`` axis sends degrees and an ``m`` axis mm; ``scale`` multiplies
further (GRBL units per native unit). Positions and limits stay in the plan unit.

Faults: one lost status reply or a few garbage lines are retried/skipped (``status_retries``,
``max_garbage``); a controller that stays silent is given up on after about ``timeout_s``. Any
timeout or protocol error stops motion first (feed hold, then a soft reset that flushes the planner
once the hold is confirmed), then raises. A critical alarm (``ALARM:1`` hard limit, ``ALARM:2`` soft
limit) is reset only after GRBL says ``[MSG:Reset to continue]`` (it discards an earlier reset); the
raised error keeps every ``[MSG:…]`` the controller gave and names what the operator types next:
``--home`` when homing is enabled (``$22=1``), else ``--unlock``. ``$X`` is never sent unless the
stage was opened with ``allow_unlock``.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from rigcal.calib.units import check_unit, factor, native_unit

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

#: GRBL 1.1 error codes -> (v1.0 short message, description), from error_codes_en_US.csv
GRBL_ERRORS: dict[int, tuple[str, str]] = {
    1: ("Expected command letter", "G-code words consist of a letter and a value. Letter was not found."),
    2: ("Bad number format", "Missing the expected G-code word value or numeric value format is not valid."),
    3: ("Invalid statement", "Grbl '$' system command was not recognized or supported."),
    4: ("Value < 0", "Negative value received for an expected positive value."),
    5: ("Setting disabled", "Homing cycle failure. Homing is not enabled via settings."),
    6: ("Value < 3 usec", "Minimum step pulse time must be greater than 3usec."),
    7: ("EEPROM read fail. Using defaults",
        "An EEPROM read failed. Auto-restoring affected EEPROM to default values."),
    8: ("Not idle", "Grbl '$' command cannot be used unless Grbl is IDLE. Ensures smooth operation during a job."),
    9: ("G-code lock", "G-code commands are locked out during alarm or jog state."),
    10: ("Homing not enabled", "Soft limits cannot be enabled without homing also enabled."),
    11: ("Line overflow", "Max characters per line exceeded. Received command line was not executed."),
    12: ("Step rate > 30kHz", "Grbl '$' setting value cause the step rate to exceed the maximum supported."),
    13: ("Check Door", "Safety door detected as opened and door state initiated."),
    14: ("Line length exceeded",
         "Build info or startup line exceeded EEPROM line length limit. Line not stored."),
    15: ("Travel exceeded", "Jog target exceeds machine travel. Jog command has been ignored."),
    16: ("Invalid jog command", "Jog command has no '=' or contains prohibited g-code."),
    17: ("Setting disabled", "Laser mode requires PWM output."),
    20: ("Unsupported command", "Unsupported or invalid g-code command found in block."),
    21: ("Modal group violation", "More than one g-code command from same modal group found in block."),
    22: ("Undefined feed rate", "Feed rate has not yet been set or is undefined."),
    23: ("Invalid gcode ID:23", "G-code command in block requires an integer value."),
    24: ("Invalid gcode ID:24", "More than one g-code command that requires axis words found in block."),
    25: ("Invalid gcode ID:25", "Repeated g-code word found in block."),
    26: ("Invalid gcode ID:26",
         "No axis words found in block for g-code command or current modal state which requires them."),
    27: ("Invalid gcode ID:27", "Line number value is invalid."),
    28: ("Invalid gcode ID:28", "G-code command is missing a required value word."),
    29: ("Invalid gcode ID:29", "G59.x work coordinate systems are not supported."),
    30: ("Invalid gcode ID:30", "G53 only allowed with G0 and G1 motion modes."),
    31: ("Invalid gcode ID:31", "Axis words found in block when no command or current modal state uses them."),
    32: ("Invalid gcode ID:32", "G2 and G3 arcs require at least one in-plane axis word."),
    33: ("Invalid gcode ID:33", "Motion command target is invalid."),
    34: ("Invalid gcode ID:34", "Arc radius value is invalid."),
    35: ("Invalid gcode ID:35", "G2 and G3 arcs require at least one in-plane offset word."),
    36: ("Invalid gcode ID:36", "Unused value words found in block."),
    37: ("Invalid gcode ID:37", "G43.1 dynamic tool length offset is not assigned to configured tool length axis."),
    38: ("Invalid gcode ID:38", "Tool number greater than max supported value."),
}  # fmt: skip

#: GRBL 1.1 alarm codes -> (v1.0 short message, description), from alarm_codes_en_US.csv
GRBL_ALARMS: dict[int, tuple[str, str]] = {
    1: ("Hard limit", "Hard limit has been triggered. Machine position is likely lost due to sudden halt. "
        "Re-homing is highly recommended."),
    2: ("Soft limit", "Soft limit alarm. G-code motion target exceeds machine travel. Machine position "
        "retained. Alarm may be safely unlocked."),
    3: ("Abort during cycle", "Reset while in motion. Machine position is likely lost due to sudden halt. "
        "Re-homing is highly recommended."),
    4: ("Probe fail", "Probe fail. Probe is not in the expected initial state before starting probe cycle "
        "when G38.2 and G38.3 is not triggered and G38.4 and G38.5 is triggered."),
    5: ("Probe fail", "Probe fail. Probe did not contact the workpiece within the programmed travel for "
        "G38.2 and G38.4."),
    6: ("Homing fail", "Homing fail. The active homing cycle was reset."),
    7: ("Homing fail", "Homing fail. Safety door was opened during homing cycle."),
    8: ("Homing fail", "Homing fail. Pull off travel failed to clear limit switch. Try increasing pull-off "
        "setting or check wiring."),
    9: ("Homing fail", "Homing fail. Could not find limit switch within search distances. Try increasing "
        "max travel, decreasing pull-off distance, or check wiring."),
}  # fmt: skip

RX_BUFFER = 128  # bytes of GRBL's serial receive buffer; one is kept free
_LETTERS = "XYZ"

#: what the operator types to leave an alarm, with homing enabled or not
HOME_ADVICE = "rigcal capture --resume SESSION --home"
UNLOCK_ADVICE = "rigcal capture --resume SESSION --unlock"
#: the start of every line GRBL 1.1 sends; anything else is noise on the line
_PROTOCOL_STARTS = ("ok", "error:", "ALARM:", "<", "[", "$", ">", "Grbl ")


class GrblError(StageError):
    """A GRBL controller fault."""


class GrblCommandError(GrblError):
    """GRBL answered ``error:N`` to a line. ``code``, ``line`` and the documented ``description``."""

    def __init__(self, device: str, code: int, line: str) -> None:
        short, text = GRBL_ERRORS.get(code, ("Unknown error", "Not in the GRBL 1.1 error table."))
        super().__init__(device, f"GRBL error:{code} ({short}) for {line!r}: {text}")
        self.code, self.line, self.description = code, line, text


class GrblAlarmError(GrblError):
    """GRBL is in alarm (``ALARM:N``): motion stopped and the controller is locked. ``messages``:
    the ``[MSG:…]`` texts the controller gave with it (``Reset to continue``, ``Check Limits``)."""

    def __init__(self, device: str, code: int, what_next: str = "", messages: tuple[str, ...] = ()) -> None:
        short, text = GRBL_ALARMS.get(code, ("Alarm", "The controller is locked in alarm state."))
        label = f"ALARM:{code} ({short})" if code else "alarm state"
        said = f" The controller said: {'; '.join(messages)}." if messages else ""
        super().__init__(device, f"GRBL {label}: {text}{said} {what_next}".rstrip())
        self.code, self.description, self.messages = code, text, tuple(messages)


class GrblProtocolError(GrblError):
    """GRBL sent something that is not GRBL 1.1 protocol (noise, a wrong baud rate, another device)."""


class GrblResetError(GrblError):
    """The controller reset on its own, or came back after the port vanished: its position is not trusted."""


class GrblStoppedError(GrblError):
    """The move was stopped by ``stop()`` before it completed."""


class GrblPositionError(GrblError):
    """A move ended (``Idle``) with the machine position elsewhere than commanded; motion is stopped."""


class GrblSettingError(GrblError):
    """A controller setting (``$110`` max rate, ``$120`` acceleration, ``$130`` travel) or the feed
    makes a move impossible or the limits empty; nothing was sent."""


class GrblTimeoutError(DeviceTimeoutError):
    """GRBL did not answer, or a move did not complete, within its timeout; motion was held."""


@dataclass(frozen=True)
class GrblAxis:
    """A plan axis on a GRBL axis: ``letter`` X/Y/Z, ``unit`` from ``rigcal.calib.units``, soft
    limits ``min``/``max`` in that unit (machine coordinates), ``scale`` GRBL units per native
    unit (deg or mm, > 0)."""

    name: str
    letter: str
    unit: str
    min: float
    max: float
    scale: float = 1.0

    @property
    def per_unit(self) -> float:
        """GRBL units (degrees or mm as the controller counts them) per one plan unit."""
        return factor(self.unit, native_unit(self.unit)) * self.scale

    def axis(self) -> Axis:
        return Axis(self.name, self.unit, self.min, self.max)


@dataclass(frozen=True)
class GrblStatus:
    """One status report: ``state`` (Idle, Run, Hold, Alarm, Home, …), ``sub`` (Hold:0 -> "0"),
    machine position per letter in GRBL units (None when the report gave ``WPos`` and no work
    offset is known), feed in units/min, the raw line, and the ``WCO`` field when it carried one."""

    state: str
    sub: str
    mpos: dict[str, float] | None
    feed: float
    raw: str
    wco: dict[str, float] | None = None
    wpos: dict[str, float] | None = None


_STATUS_RE = re.compile(r"^<([A-Za-z]+)(?::(\d))?\|(.*)>$")


def _xyz(text: str) -> dict[str, float] | None:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        return None
    if len(values) < len(_LETTERS) or not all(math.isfinite(v) for v in values):
        return None
    return dict(zip(_LETTERS, values))


def parse_status(line: str, wco: Mapping[str, float] | None = None) -> GrblStatus | None:
    """Parse ``<Idle|MPos:1.000,2.000,3.000|FS:0,0>``; None when the line is not a status report.
    ``WPos`` is converted to machine position with the report's ``WCO``, else with ``wco`` (the
    last one known); with neither, ``mpos`` is None."""
    m = _STATUS_RE.match(line)
    if not m:
        return None
    state, sub, rest = m.group(1), m.group(2) or "", m.group(3)
    fields = dict(f.split(":", 1) for f in rest.split("|") if ":" in f)
    own_wco = _xyz(fields["WCO"]) if "WCO" in fields else None
    if "WCO" in fields and own_wco is None:
        return None
    wpos = None
    if "MPos" in fields:
        pos = _xyz(fields["MPos"])
        if pos is None:
            return None
    elif "WPos" in fields:
        wpos = _xyz(fields["WPos"])
        if wpos is None:
            return None
        offset = own_wco if own_wco is not None else wco
        pos = None if offset is None else {c: wpos[c] + offset[c] for c in _LETTERS}
    else:
        return None
    try:
        feed = float(fields.get("FS", fields.get("F", "0")).split(",")[0])
    except ValueError:
        return None
    return GrblStatus(state, sub, pos, feed, line, own_wco, wpos)


def _axis_map(axes: Mapping[str, Any] | None) -> dict[str, GrblAxis]:
    """Axes from a plan's ``{A: {unit: deg, min: -360, max: 360, letter: X, scale: 1}}`` (letters are
    assigned X, Y, Z in order when not given; a plan axis named X/Y/Z keeps its letter). A unit
    outside ``rigcal.calib.units`` raises ``UnitError``."""
    if not axes:
        axes = {"A": {"unit": "deg", "min": -360.0, "max": 360.0}}
    out: dict[str, GrblAxis] = {}
    used: set[str] = set()
    for name, spec in axes.items():
        if isinstance(spec, GrblAxis):
            out[name] = spec
        else:
            d = dict(spec if isinstance(spec, Mapping) else vars(spec))
            letter = str(d.get("letter", name if name in _LETTERS else "")).upper()
            if not letter:
                free = [c for c in _LETTERS if c not in used and c not in axes]
                if not free:
                    raise StageError("grbl", f"no GRBL axis letter left for plan axis {name!r}")
                letter = free[0]
            try:
                lo, hi = float(d.get("min", -math.inf)), float(d.get("max", math.inf))
                scale = float(d.get("scale", 1.0))
            except (TypeError, ValueError) as e:
                raise StageError("grbl", f"axis {name!r}: min, max and scale must be numbers ({e})") from None
            out[name] = GrblAxis(name, letter, check_unit(str(d.get("unit", "mm"))), lo, hi, scale)
        ax = out[name]
        check_unit(ax.unit)
        if ax.letter not in _LETTERS or ax.letter in used:
            raise StageError("grbl", f"axis {name!r}: GRBL letter {ax.letter!r} must be one of X, Y, Z, once")
        if not (ax.scale > 0 and math.isfinite(ax.scale)) or not ax.min <= ax.max:
            raise StageError("grbl", f"axis {name!r}: need scale > 0 and min <= max, got {ax}")
        used.add(ax.letter)
    return out


def format_within(value: float, lo: float, hi: float, decimals: int = 3) -> str:
    """``value`` with ``decimals`` digits, nudged by one last digit so that rounding never leaves
    ``[lo, hi]`` (a soft limit must hold for what is written, not only for what was asked).
    ValueError when no such value exists (limits closer than the last digit)."""
    q = 10.0**decimals
    n = round(value * q)
    if n / q > hi:
        n = math.floor(hi * q)
    if n / q < lo:
        n = math.ceil(lo * q)
    if not lo <= n / q <= hi:
        raise ValueError(f"no {decimals}-decimal value lies in [{lo:g}, {hi:g}]")
    return f"{n / q:.{decimals}f}"


def _span(lo: float, hi: float, unit: str) -> str:
    return f"[{lo:g}, {hi:g}] {unit}"


class GrblStage(SerialStage):
    """A GRBL 1.1 controller as a ``Stage``.

    ``where``: port path, ``socket://host:port`` or USB serial number. ``axes``: the plan's axes (see
    ``_axis_map``; ``axes_source`` names them in ``limit_sources``); ``spec_limits``: axis -> (min, max)
    from the device spec, intersected with the axes' own. ``feed`` in GRBL units/min (default: the
    smallest ``$11x`` max rate of the moved axes). Timeouts in seconds: ``timeout_s`` for each answer (a
    status request is re-sent up to ``status_retries`` times within it), ``boot_timeout_s`` for the
    banner, ``move_timeout_s`` added to twice the computed duration of a move. ``home_mode``:
    ``"switches"`` (``$H``), ``"zero"`` (move every axis to 0; refused when 0 is outside an axis'
    limits), ``"auto"`` ($H when ``$22=1``). ``tolerance``: GRBL units between commanded and reported
    machine position.

    After ``open()``, ``axes`` carry the effective soft limits and ``limit_sources()`` maps each
    axis to where its limits came from, in words (plan, default, spec, controller ``$20``/``$13x``).
    ``reference()`` gives the controller's identity (``$I``), whether this driver homed it since the
    last power-up or reset that lost the position, the machine position and the work offset.
    """

    _stopped_error = GrblStoppedError

    def __init__(
        self,
        where: str,
        *,
        device: str | None = None,
        axes: Mapping[str, Any] | None = None,
        spec_limits: Mapping[str, tuple[float, float]] | None = None,
        axes_source: str = "plan",
        feed: float | None = None,
        baudrate: int = 115200,
        timeout_s: float = 2.0,
        boot_timeout_s: float = 2.5,
        poll_interval_s: float = 0.05,
        move_timeout_s: float = 5.0,
        home_timeout_s: float = 120.0,
        open_retries: int = 3,
        retry_interval_s: float = 0.5,
        reconnect_timeout_s: float = 5.0,
        allow_unlock: bool = False,
        home_mode: str = "auto",
        tolerance: float = 0.002,
        status_retries: int = 2,
        max_garbage: int = 3,
        force_set_origin: bool = False,
    ) -> None:
        dev = device or f"grbl:{where}"
        self._map = _axis_map(axes)
        self._sources: dict[str, list[str]] = {
            n: [f"{axes_source if axes else 'default'} {_span(a.min, a.max, a.unit)}"] for n, a in self._map.items()
        }
        for name, (lo, hi) in (spec_limits or {}).items():
            if name not in self._map:
                raise DeviceSpecError(f"{dev}: the spec limits axis {name!r}, but the axes are {', '.join(self._map)}")
            a = self._map[name]
            new_lo, new_hi = max(a.min, float(lo)), min(a.max, float(hi))
            if not new_lo <= new_hi:
                raise DeviceSpecError(f"{dev}: spec limits {_span(lo, hi, a.unit)} of {name} do not overlap the "
                                      f"plan's {_span(a.min, a.max, a.unit)}; widen one of them")
            self._map[name] = replace(a, min=new_lo, max=new_hi)
            self._sources[name].append(f"spec {_span(float(lo), float(hi), a.unit)}")
        self._base = dict(self._map)  # plan ∩ spec, before the controller's limits
        super().__init__(
            where, dev, {n: a.axis() for n, a in self._map.items()},
            baudrate=baudrate, timeout_s=timeout_s, poll_interval_s=poll_interval_s,
            move_timeout_s=move_timeout_s, home_timeout_s=home_timeout_s, open_retries=open_retries,
            retry_interval_s=retry_interval_s, reconnect_timeout_s=reconnect_timeout_s,
        )
        if feed is not None and not (math.isfinite(feed) and feed >= 0.001):
            raise GrblSettingError(self.device, f"feed={feed!r} units/min: give a feed > 0 (e.g. feed=500)")
        self.feed = feed
        self.boot_timeout_s = boot_timeout_s
        self.allow_unlock = allow_unlock
        if home_mode not in ("auto", "switches", "zero"):
            raise StageError(self.device, f"home_mode {home_mode!r}: use auto, switches or zero")
        self.home_mode = home_mode
        self.tolerance = tolerance
        self.open_retries = open_retries
        self.status_retries = max(0, int(status_retries))
        self.max_garbage = max(0, int(max_garbage))
        self.force_set_origin = force_set_origin
        self.version = ""
        self.options_line = ""
        self.banner = ""
        self.settings: dict[int, float] = {}
        self.messages: list[str] = []  # [MSG:…] and other feedback, in order
        self.last_status: GrblStatus | None = None
        self.lost_status_replies = 0  # '?' requests that had to be re-sent
        self.garbage_lines = 0  # noise lines skipped
        self._garbage_run = 0
        self._alarm_code = 0
        self._expect_banner = False
        self._resync = False
        self._homed = False
        self._silent = False  # the last exchange timed out and nothing was heard since
        self._wco: dict[str, float] | None = None
        self._last_known: dict[str, float] | None = None

    # -- extras ----------------------------------------------------------------------------------
    def limit_sources(self) -> dict[str, list[str]]:
        """Axis -> where its soft limits came from, in words, in the order they were intersected:
        ``plan [-360, 360] deg`` (or ``default``), ``spec [-10, 10] deg``, ``controller $20=1
        $130=200: [-200, 0] deg`` or ``controller soft limits off ($20=0)`` (after ``open()``)."""
        return {n: list(v) for n, v in self._sources.items()}

    def unlock(self) -> None:
        """``$X``: leave the alarm lock without homing. Refused unless ``allow_unlock``."""
        with self._operation():
            if not self.allow_unlock:
                raise GrblAlarmError(
                    self.device, self._alarm_code,
                    f"Unlocking ($X) needs the operator's word: check the machine, then run {UNLOCK_ADVICE}"
                    + (f" (or home it: {HOME_ADVICE})." if self._homing_enabled() else "."),
                )
            self.command("$X")
            self._alarm_code = 0

    def resume(self) -> None:
        """``~``: cycle start after a feed hold."""
        self.link.write(b"~")

    def status(self) -> GrblStatus:
        with self._operation():
            return self._poll()

    def reference(self) -> StageReference:
        """Controller identity (``$I``), homed since the last position-losing reset, machine
        position and work offset (``WCO``), per plan axis in its unit. Moves nothing."""
        with self._operation():
            self._ready()
            st = self._poll()
            wco = self._wco if self._wco is not None else self._read_wco()
            assert st.mpos is not None  # _poll resolves it
            return StageReference(
                " ".join(x for x in (self.version, self.options_line) if x), self._homed,
                {n: st.mpos[a.letter] / a.per_unit for n, a in self._map.items()},
                {n: wco[a.letter] / a.per_unit for n, a in self._map.items()},
            )

    # -- SerialStage protocol --------------------------------------------------------------------
    def _homing_enabled(self) -> bool:
        return self.settings.get(22) == 1

    def _advice(self) -> str:
        """What the operator types to get out of an alarm lock."""
        if self._homing_enabled():
            return f"Home the stage: {HOME_ADVICE} (or, once the machine is checked, {UNLOCK_ADVICE})."
        return f"Homing is disabled ($22=0): check the machine, then unlock it: {UNLOCK_ADVICE}."

    def _home(self) -> None:
        switches = self.home_mode == "switches" or (self.home_mode == "auto" and self._homing_enabled())
        if switches:
            self.command("$H", timeout_s=self.home_timeout_s)
            self._alarm_code = 0
            self._homed = True
            self._last_known = self.position()
            return
        outside = [f"{n} {_span(a.min, a.max, a.unit)}" for n, a in self._map.items() if not a.min <= 0.0 <= a.max]
        if outside:
            raise SoftLimitError(
                self.device,
                f"home without switches moves every axis to 0, which is outside the soft limits of "
                f"{', '.join(outside)}; enable homing switches ($22=1) or move the stage within its limits",
            )
        self._move({n: 0.0 for n in self._map})

    def _read_position(self) -> dict[str, float]:
        st = self._poll()
        assert st.mpos is not None
        return {n: st.mpos[a.letter] / a.per_unit for n, a in self._map.items()}

    def _send_stop(self) -> None:
        """Feed hold (``!``); ``_finish_stop`` then flushes the planner with a soft reset once the
        hold is complete, so the position is kept (no ALARM:3)."""
        self.link.write(b"!")

    def _timed_out(self, what: str, timeout_s: float) -> GrblTimeoutError:
        last = self.last_status.raw if self.last_status else ""
        return GrblTimeoutError(
            self.device, f"{what} not complete after {timeout_s:.2f} s (last status {last!r}); motion held"
        )

    # -- connection ------------------------------------------------------------------------------
    def _connect(self) -> None:
        """Wait for the banner (soft resets when it was missed), then read ``$I``, ``$$``, the work
        offset and the state; apply the controller's soft limits."""
        self._expect_banner = True
        self._homed = False  # a new connection knows of no homing cycle
        self._silent = False
        self._wco = None
        try:
            banner = self._wait_banner(self.boot_timeout_s)
            tries = 0
            while banner is None and tries < max(1, self.open_retries):
                tries += 1
                self.link.write(b"\r\n\r\n")  # wake a board that does not reset on open
                self.link.write(b"\x18")
                banner = self._wait_banner(self.boot_timeout_s)
            if banner is None:
                raise GrblTimeoutError(
                    self.device,
                    f"no GRBL banner within {self.boot_timeout_s:g} s after opening and {tries} soft "
                    f"reset(s); check the baud rate ({self.link.settings.baudrate}) and that this is "
                    "a GRBL 1.1 board",
                )
            if not banner.startswith("Grbl 1.1"):
                raise GrblProtocolError(self.device, f"banner {banner!r} is not GRBL 1.1")
            self.banner = banner
            self.messages.extend(self.link.drain(quiet_s=0.05, max_s=0.3))
        finally:
            self._expect_banner = False
        self._resync = False
        info = self.command("$I")
        self.version = next((s for s in info if s.startswith("[VER:")), "")
        self.options_line = next((s for s in info if s.startswith("[OPT:")), "")
        self.settings = {}
        for s in self.command("$$"):
            m = re.fullmatch(r"\$(\d{1,4})=(-?(?:\d{1,30}(?:\.\d{0,30})?|\.\d{1,30}))", s)
            if m:
                self.settings[int(m.group(1))] = float(m.group(2))
        self._apply_controller_limits()
        self._wco = self._read_wco()
        st = self._poll()
        if st.state == "Alarm" and self.allow_unlock:
            self.command("$X")

    def _apply_controller_limits(self) -> None:
        """Intersect the plan ∩ spec limits with GRBL's machine space when ``$20=1``."""
        on = self.settings.get(20) == 1
        for name, base in self._base.items():
            sources = [s for s in self._sources[name] if not s.startswith("controller")]
            i = _LETTERS.index(base.letter)
            lo, hi = base.min, base.max
            if on:
                travel = self.settings.get(130 + i, math.nan)
                if not (math.isfinite(travel) and travel > 0):
                    raise GrblSettingError(self.device, f"soft limits are on ($20=1) but ${130 + i} "
                                           f"(max travel of {base.letter}) is {travel:g}; set ${130 + i} > 0")
                inverted = self.force_set_origin and int(self.settings.get(23, 0)) >> i & 1
                mlo, mhi = (0.0, travel) if inverted else (-travel, 0.0)
                clo, chi = mlo / base.per_unit, mhi / base.per_unit
                sources.append(f"controller $20=1 ${130 + i}={travel:g}: {_span(clo, chi, base.unit)}")
                lo, hi = max(lo, clo), min(hi, chi)
                if not lo <= hi:
                    raise GrblSettingError(
                        self.device, f"axis {name}: its limits {_span(base.min, base.max, base.unit)} and the "
                        f"controller's travel {_span(clo, chi, base.unit)} do not overlap; fix the plan's "
                        f"limits or ${130 + i}",
                    )
            else:
                sources.append("controller soft limits off ($20=0)")
            self._sources[name] = sources
            self._map[name] = replace(base, min=lo, max=hi)
            self._axes[name] = self._map[name].axis()

    def _read_wco(self) -> dict[str, float]:
        """The work offset from ``$G`` (active system) and ``$#`` (G54–G59, G92, TLO), GRBL units."""
        gc = " ".join(self._stream(["$G"], self.timeout_s))
        m = re.search(r"\bG5([4-9])\b", gc)
        active = f"G5{m.group(1) if m else '4'}"
        params: dict[str, str] = {}
        for s in self._stream(["$#"], self.timeout_s):
            pm = re.fullmatch(r"\[([A-Z0-9.]+):([^\]]*)\]", s)
            if pm:
                params[pm.group(1)] = pm.group(2)
        cs, g92 = _xyz(params.get(active, "")), _xyz(params.get("G92", ""))
        if cs is None or g92 is None:
            raise GrblProtocolError(self.device, f"'$#' did not give the {active} and G92 offsets: {params}")
        try:
            tlo = float(params.get("TLO", "0"))
        except ValueError:
            tlo = 0.0
        wco = {c: cs[c] + g92[c] for c in _LETTERS}
        wco["Z"] += tlo if math.isfinite(tlo) else 0.0
        return wco

    def _wait_banner(self, timeout_s: float) -> str | None:
        deadline = time.monotonic() + timeout_s
        while True:
            line = self._line(max(0.0, deadline - time.monotonic()))
            if line is None:
                return None
            i = line.find("Grbl ")
            if i >= 0:
                return line[i:]
            if line == "ALARM:3":  # the reset caught the machine moving: its position is lost
                self._alarm_code, self._homed, self._last_known = 3, False, None
            # anything else before the banner is boot noise

    def _line(self, timeout_s: float) -> str | None:
        """The next line from the port; any line means the controller is not silent."""
        line = self.link.readline(timeout_s)
        if line is not None:
            self._silent = False
        return line

    def _silence(self, message: str) -> GrblTimeoutError:
        self._silent = True
        return GrblTimeoutError(self.device, message)

    def _ready(self) -> None:
        """Reconnect when the port went away; after a silence, one short status request (a
        controller still silent is not waited for a full timeout again); soft-reset when a halt
        left the board unsynchronised."""
        super()._ready()
        if self._silent:
            self.link.write(b"?")
            if self._line(self.timeout_s / (self.status_retries + 1)) is None:
                raise GrblTimeoutError(self.device, "the controller has not answered since it fell silent; "
                                       "check its power and cable (a feed hold was sent)")
            self.link.drain(quiet_s=0.02, max_s=0.2)
        if self._resync:  # never true after a reconnect: the handshake in _connect resynchronised
            self._soft_reset()

    def _reconnect(self) -> None:
        """Reconnect; GrblResetError when the controller no longer reads the last known position."""
        before = self._last_known
        super()._reconnect()
        now = self.position()
        if before is not None and any(abs(now[n] - before[n]) * self._map[n].per_unit > self.tolerance
                                      for n in before):
            self._last_known = now
            raise GrblResetError(
                self.device,
                f"reconnected, but the controller reads {now} instead of {before}: it reset and lost "
                f"its position; home the stage ({HOME_ADVICE}) or check it before continuing",
            )

    def _require_unlocked(self) -> GrblStatus:
        st = self._poll()
        if st.state == "Alarm":
            raise GrblAlarmError(self.device, self._alarm_code, "The controller is locked. " + self._advice())
        return st

    # -- lines -----------------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> str | None:
        """Next protocol line; push messages handled here (alarms raise, unexpected banners raise),
        up to ``max_garbage`` noise lines in a row skipped (more raise GrblProtocolError)."""
        deadline = time.monotonic() + timeout_s
        while True:
            line = self._line(max(0.0, deadline - time.monotonic()))
            if line is None:
                return None
            if line.startswith("ALARM:"):
                self._on_alarm(line)
            if "Grbl " in line and not self._expect_banner:
                self._resync = False
                self._last_known = None
                self._homed = False
                self._wco = None
                raise GrblResetError(
                    self.device,
                    f"the controller reset unexpectedly ({line!r}): motion stopped and its position may be "
                    f"lost; home the stage ({HOME_ADVICE}) before continuing",
                )
            if "\ufffd" in line or not line.isprintable() or not line.startswith(_PROTOCOL_STARTS):
                self._noise(line)
                continue
            self._garbage_run = 0
            if line.startswith("[MSG:"):
                self.messages.append(line)
            return line

    def _noise(self, line: str) -> None:
        """Count a line that is not GRBL protocol; more than ``max_garbage`` in a row raise."""
        self.garbage_lines += 1
        self._garbage_run += 1
        if self._garbage_run > self.max_garbage:
            self._garbage_run = 0
            raise self._unexpected(line, f"reading the controller ({self.max_garbage + 1} noise lines in a row)")

    def _on_alarm(self, line: str) -> None:
        try:
            code = int(line.split(":", 1)[1])
        except ValueError as e:
            raise GrblProtocolError(self.device, f"malformed alarm {line!r}") from e
        self._alarm_code = code
        said: list[str] = []
        if code in (1, 2):  # critical: GRBL ignores a reset until it says [MSG:Reset to continue]
            seen = self._collect_messages(said, until="[MSG:Reset to continue]", timeout_s=self.timeout_s)
            try:
                self._soft_reset(said)
            except GrblTimeoutError:
                if seen:
                    raise
        if code in (1, 3):  # the position is lost in a sudden halt
            self._homed = False
            self._last_known = None
        self._wco = None
        raise GrblAlarmError(self.device, code, "Motion stopped; the controller is locked. " + self._advice(),
                             tuple(dict.fromkeys(said)))

    def _collect_messages(self, said: list[str], until: str, timeout_s: float) -> bool:
        """Read lines until ``until`` (True) or ``timeout_s`` (False), keeping every ``[MSG:…]`` text."""
        deadline = time.monotonic() + timeout_s
        while True:
            line = self._line(max(0.0, deadline - time.monotonic()))
            if line is None:
                return False
            if line.startswith("[MSG:"):
                self.messages.append(line)
                said.append(line[5:].rstrip("]"))
            if line == until:
                return True

    def _soft_reset(self, said: list[str] | None = None) -> None:
        """``0x18`` and wait for the banner (planner and buffers flushed); the ``[MSG:…]`` texts
        that follow it go to ``said``. GRBL clears its G92 offset on reset: the WCO is read again."""
        self._expect_banner = True
        self._wco = None
        try:
            self.link.write(b"\x18")
            if self._wait_banner(self.timeout_s) is None:
                self._resync = True
                raise self._silence(f"no banner within {self.timeout_s:g} s after a soft reset")
            after = self.link.drain(quiet_s=0.03, max_s=0.2)
            self.messages.extend(after)
            if said is not None:
                said.extend(s[5:].rstrip("]") for s in after if s.startswith("[MSG:"))
            self._resync = False
        finally:
            self._expect_banner = False

    def _unexpected(self, line: str, during: str) -> GrblProtocolError:
        return GrblProtocolError(self.device, f"unexpected {line!r} while {during}; is this a GRBL 1.1 board?")

    def _stream(self, lines: list[str], timeout_s: float) -> list[str]:
        """Send ``lines`` with character counting; returns the feedback lines ([…], $n=v) they caused.
        ``error:N`` raises GrblCommandError after the lines already sent are answered."""
        inflight: deque[tuple[str, int]] = deque()
        used = 0
        feedback: list[str] = []
        errors: list[GrblCommandError] = []

        def await_ack() -> None:
            nonlocal used
            deadline = time.monotonic() + timeout_s
            while True:
                line = self._read(max(0.0, deadline - time.monotonic()))
                if line is None:
                    raise self._silence(f"no answer to {inflight[0][0]!r} within {timeout_s:g} s")
                if line == "ok" or line.startswith("error:"):
                    sent, n = inflight.popleft()
                    used -= n
                    if line.startswith("error:"):
                        try:
                            errors.append(GrblCommandError(self.device, int(line[6:]), sent))
                        except ValueError as e:
                            raise self._unexpected(line, f"waiting for the answer to {sent!r}") from e
                    return
                if line.startswith("<"):
                    st = parse_status(line, self._wco)
                    if st is not None:
                        self._note_status(st)
                    continue
                if line.startswith("[") or line.startswith("$") or line.startswith(">"):
                    feedback.append(line)
                    continue
                raise self._unexpected(line, f"waiting for the answer to {inflight[0][0]!r}")

        for text in lines:
            data = (text + "\n").encode("ascii")
            if len(data) > RX_BUFFER - 1:
                raise GrblProtocolError(self.device, f"line {text!r} is longer than GRBL's RX buffer")
            while used + len(data) > RX_BUFFER - 1:
                await_ack()
            self.link.write(data)
            inflight.append((text, len(data)))
            used += len(data)
        while inflight:
            await_ack()
        if errors:
            raise errors[0]
        return feedback

    def command(self, line: str, timeout_s: float | None = None) -> list[str]:
        """Send one line (G-code or ``$`` command); its feedback lines; ``error:N`` raises."""
        with self._operation():
            return self._stream([line], self.timeout_s if timeout_s is None else timeout_s)

    def _note_status(self, st: GrblStatus) -> None:
        if st.wco is not None:
            self._wco = dict(st.wco)
        self.last_status = st

    def _poll(self) -> GrblStatus:
        """One status report with the machine position resolved. A lost reply is asked for again:
        ``status_retries + 1`` requests share ``timeout_s``, so a silent controller costs one timeout."""
        tries = self.status_retries + 1
        with self._timed_poll():
            for attempt in range(tries):
                if attempt:
                    self.lost_status_replies += 1
                self.link.write(b"?")
                deadline = time.monotonic() + self.timeout_s / tries
                while True:
                    line = self._read(max(0.0, deadline - time.monotonic()))
                    if line is None:
                        break
                    if line.startswith("<"):
                        st = parse_status(line, self._wco)
                        if st is None:
                            self._noise(line)
                            continue
                        self._note_status(st)
                        if st.mpos is None:  # WPos and no WCO known yet: ask for it
                            self._wco = self._read_wco()
                            st = parse_status(line, self._wco)
                            assert st is not None and st.mpos is not None
                            self.last_status = st
                        return st
                    if line.startswith("["):
                        continue
                    raise self._unexpected(line, "waiting for a status report")
        raise self._silence(f"no status report within {self.timeout_s:g} s ({tries} requests '?'); motion held")

    # -- motion ----------------------------------------------------------------------------------
    def _rate(self, number: int, what: str, letters: list[str]) -> float:
        """The smallest of settings ``$number+i`` over ``letters``, refused when not > 0."""
        values = []
        for c in letters:
            k = number + _LETTERS.index(c)
            v = self.settings.get(k, 500.0 if number == 110 else 10.0)
            if not (math.isfinite(v) and v > 0):
                raise GrblSettingError(self.device, f"${k} ({what} of {c}) is {v:g}: a move needs it > 0; "
                                       f"set it on the controller (${k}=…)")
            values.append(v)
        return min(values) if values else (500.0 if number == 110 else 10.0)

    def _move(self, targets: Mapping[str, float]) -> None:
        words, goal_of = [], {}
        for name, value in targets.items():
            ax = self._map[name]
            v = float(value)
            if not (math.isfinite(v) and ax.min <= v <= ax.max):
                raise SoftLimitError(self.device, f"move {name}={v:g} {ax.unit} is beyond the soft limits "
                                     f"{_span(ax.min, ax.max, ax.unit)} ({'; '.join(self._sources[name])})")
            try:
                text = format_within(v * ax.per_unit, ax.min * ax.per_unit, ax.max * ax.per_unit)
            except ValueError as e:
                raise SoftLimitError(self.device, f"axis {name}: {e}; widen its soft limits") from e
            words.append(f"{ax.letter}{text}")
            goal_of[ax.letter] = float(text)
        letters = list(goal_of)
        max_rate = self._rate(110, "max rate", letters)
        accel = self._rate(120, "acceleration", letters)
        feed = self.feed if self.feed is not None else max_rate
        if not (math.isfinite(feed) and feed >= 0.001):
            raise GrblSettingError(self.device, f"feed={feed:g} units/min: give a feed > 0 (e.g. feed=500)")
        start = self._require_unlocked()
        assert start.mpos is not None
        goal = {**start.mpos, **goal_of}
        dist = math.sqrt(sum((goal[c] - start.mpos[c]) ** 2 for c in _LETTERS))
        v = min(feed, max_rate) / 60.0
        expected = dist / v + v / accel if dist > 0 else 0.0
        timeout = 2.0 * expected + self.move_timeout_s
        line = f"G21 G90 G53 G1 {' '.join(words)} F{feed:.3f}"
        try:
            self._stream([line], self.timeout_s)
            self._wait_motion(goal, timeout, line)
        except GrblTimeoutError:
            self._halt(confirm=False)  # it did not answer for timeout_s: do not wait another
            raise
        except (GrblProtocolError, GrblPositionError):
            self._halt()
            raise
        self._last_known = {n: goal[a.letter] / a.per_unit for n, a in self._map.items()}

    def _wait_motion(self, goal: dict[str, float], timeout_s: float, line: str) -> None:
        """Poll until Idle at ``goal``; Idle elsewhere (twice after motion was seen, or five times)
        is a GrblPositionError: the controller ended the move where it was not sent."""
        seen = {"moving": False, "idle_away": 0}

        def done() -> bool:
            st = self._poll()
            assert st.mpos is not None
            if st.state == "Alarm":
                raise GrblAlarmError(self.device, self._alarm_code, "The move did not complete. " + self._advice())
            if st.state != "Idle":
                seen["moving"], seen["idle_away"] = True, 0
                return False
            if all(abs(st.mpos[c] - goal[c]) <= self.tolerance for c in goal):
                return True
            seen["idle_away"] += 1
            if seen["idle_away"] >= (2 if seen["moving"] else 5):
                mpos = ", ".join(f"{c}{st.mpos[c]:.3f}" for c in _LETTERS)
                want = ", ".join(f"{c}{goal[c]:.3f}" for c in _LETTERS)
                raise GrblPositionError(
                    self.device, f"{line!r} ended Idle at machine position {mpos}, not the commanded "
                    f"{want}; motion held. Check the machine, then home it ({HOME_ADVICE})",
                )
            return False

        self._wait_until(done, timeout_s, repr(line))

    def _halt(self, confirm: bool = True) -> None:
        """Stop motion after a fault: feed hold; once the hold is confirmed, flush with a soft reset.
        Bounded by about ``timeout_s``; without ``confirm`` (the controller was silent) only the
        hold is sent, and the next call resynchronises."""
        self._resync = True
        try:
            self._send_stop()
            if confirm:
                self._finish_stop(quiet=True)
            else:
                self._stop_flag.clear()
        except DeviceError:
            pass

    def _finish_stop(self, quiet: bool = False) -> None:
        deadline = time.monotonic() + self.timeout_s
        try:
            if self._silent:  # the hold is written; a controller that did not answer is not waited for
                raise GrblTimeoutError(self.device, "feed hold sent, but the controller has not answered "
                                       "since it fell silent")
            while True:
                try:
                    st = self._poll()
                except GrblProtocolError:
                    if time.monotonic() > deadline:
                        raise
                    self.link.drain(quiet_s=0.02, max_s=0.2)
                    continue
                if st.state in ("Idle", "Alarm") or (st.state == "Hold" and st.sub == "0"):
                    break
                if time.monotonic() > deadline:
                    raise GrblTimeoutError(self.device, f"feed hold not complete within {self.timeout_s:g} s")
                time.sleep(self.poll_interval_s)
            if st.state != "Alarm":
                self._soft_reset()
        except (GrblTimeoutError, DeviceDisconnectedError):
            self._resync = True
            if not quiet:
                raise
        finally:
            self._stop_flag.clear()


_SPEC_OPTIONS: dict[str, type] = {
    "axis": str, "letter": str, "unit": str, "min": float, "max": float, "scale": float, "feed": float,
    "baudrate": int, "timeout_s": float, "boot_timeout_s": float, "poll_interval_s": float,
    "move_timeout_s": float, "open_retries": int, "retry_interval_s": float, "reconnect_timeout_s": float,
    "allow_unlock": bool, "home_mode": str, "tolerance": float, "status_retries": int, "max_garbage": int,
    "force_set_origin": bool,
}
_AXIS_KEYS = ("axis", "letter", "unit", "min", "max", "scale")


def _same_setting(key: str, plan: Any, spec: Any) -> bool:
    """A plan's and a spec's value of ``key`` agree: scale as numbers, letter and unit in any case."""
    if key == "scale":
        return float(plan) == float(spec)
    return str(plan).upper() == str(spec).upper()


def open_grbl_stage(where: str, **options: Any) -> GrblStage:
    """Factory for ``grbl:WHERE[?key=value&…]`` specs (see ``drivers/specs.py``).

    One axis can be described in the spec: ``grbl:/dev/ttyUSB0?axis=A&letter=X&unit=deg&min=-360&max=360``
    (the default, a turntable ``A`` in degrees on X); ``axes=`` as an option for several. When the
    plan gives ``axes=`` too, the spec's ``min``/``max`` are kept and intersected with the plan's
    (for the axis named by ``axis=``, or the plan's only axis); its ``letter``, ``unit`` and
    ``scale`` must agree with the plan's where both give one."""
    spec = f"grbl:{where}"
    port, opts = split_query(spec, where, _SPEC_OPTIONS)
    axis = {k: opts.pop(k) for k in _AXIS_KEYS if k in opts}
    opts.update(options)
    plan_axes = opts.get("axes")
    if axis and not plan_axes:
        name = str(axis.pop("axis", "A"))
        defaults = {"unit": "deg", "min": -360.0, "max": 360.0} if name == "A" else {"unit": "mm"}
        limits = {k: float(axis.pop(k)) for k in ("min", "max") if k in axis}
        opts["axes"], opts["axes_source"] = {name: {**defaults, **axis}}, "default"
        if limits:
            opts["spec_limits"] = {name: (limits.get("min", -math.inf), limits.get("max", math.inf))}
    elif axis:
        name = axis.pop("axis", None)
        opts["axes"], opts["spec_limits"] = merge_spec_axis(spec, plan_axes, name, axis, _same_setting)
    return GrblStage(port, device=spec, **opts)
