"""A GRBL 1.1 controller in software: the serial protocol, its state machine and its motion timing.

What it models (GRBL 1.1 "Interface", "Commands" and "Alarms" pages of its documentation):

- boot: the board resets whenever the port is opened (DTR), stays deaf for ``boot_s``, then sends
  ``Grbl 1.1h ['$' for help]``; with homing enabled (``$22=1``) it boots locked in Alarm and says
  ``[MSG:'$H'|'$X' to unlock]``. A hardware reset zeroes the machine position.
- a 128-byte serial RX buffer (bytes beyond 127 are lost and counted in ``rx_overflows``) and a
  15-block planner: a motion line is answered ``ok`` when it enters the planner, so a sender that
  does not count characters overflows the buffer.
- real-time bytes picked out of the stream at once: ``?`` status report, ``!`` feed hold (decelerate
  to ``Hold:0``), ``~`` resume, ``0x18`` soft reset (in motion: ``ALARM:3``, position kept).
- ``$I``, ``$$``, ``$G``, ``$#``, ``$N=V``, ``$X`` unlock, ``$H`` homing (``ok`` when finished),
  G0/G1/G4/G80, G20/G21, G90/G91, G94, F, X/Y/Z, with ``error:N`` codes 1, 2, 3, 5, 8, 9, 10, 11,
  20, 21, 22, 26, 28, 30, 31.
- work coordinates as GRBL 1.1 keeps them (``gcode.c``): six systems G54–G59 (kept over a power
  cycle, as in EEPROM), set with ``G10 L2 Pn`` (offset) or ``G10 L20 Pn`` (so that the current
  position reads the given value), a ``G92`` offset (cleared by any reset, ``G92.1`` clears it),
  ``G53`` non-modal machine-coordinate moves (only with G0/G1: ``error:30``), ``$#`` printing them.
  The work offset is ``WCO = G5x + G92``; a plain move's words are work coordinates.
- status reports as ``report.c`` builds them: ``MPos`` when ``$10`` bit 0 is set, else ``WPos``
  (machine minus WCO); the ``WCO:`` field only in some reports: when its counter runs out (every
  10 reports when idle, 30 when busy) and in the first report after the offset changed.
- soft limits (``$20=1``, which needs ``$22=1``: ``error:10``): a target outside GRBL's machine
  space ``[-$130, 0]`` (per axis, ``system_check_travel_limits``) raises ``ALARM:2``; a hard-limit
  or soft-limit alarm is critical: GRBL prints ``ALARM:N``, then once motion has stopped (after
  ``critical_delay_s``) ``[MSG:Reset to continue]``; a soft reset received before that message is
  discarded (``system_clear_exec_state_flag(EXEC_RESET)`` in ``protocol.c``). After the reset:
  the offending line's ``ok`` (``mc_line`` returns on abort), the banner, ``[MSG:'$H'|'$X' to
  unlock]`` and, with hard limits on (``$21=1``) and a switch still pressed, ``[MSG:Check Limits]``.
  Homing leaves each axis at ``-$27`` (pull-off), or at ``-$130 + $27`` when its ``$23`` bit
  inverts the homing direction (``limits.c``).
- motion along a straight line with a trapezoidal speed profile (feed capped by ``$110``, one
  acceleration ``$120`` in mm/s²), stopping at every block end.

``reset_on_open=False`` models a board whose DTR reset is cut: its banner went out long before
the port was opened. Timing is emulated: every duration is divided by ``speedup`` so tests of long moves stay short.
Faults: ``inject_alarm`` (ALARM:N in the middle of the next move), ``inject_reset`` (the board
reboots on its own: an unexpected banner), ``inject_short_move`` (the next move ends short of
its target, as a controller that lost its place would), plus the transport faults of ``pty_server``.
``execute(line)`` runs a line as if an operator had typed it (a work offset set before a run).
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

BANNER = "Grbl 1.1h ['$' for help]"
VERSION = "[VER:1.1h.20190825:]"
_AXES = "XYZ"

#: GRBL 1.1 defaults (config.h / defaults.h, generic), machine units mm, mm/min, mm/s²
DEFAULT_SETTINGS: dict[int, float] = {
    0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0,
    20: 0, 21: 0, 22: 0, 23: 0, 24: 25.0, 25: 500.0, 26: 250, 27: 1.0, 30: 1000, 31: 0, 32: 0,
    100: 250.0, 101: 250.0, 102: 250.0, 110: 500.0, 111: 500.0, 112: 500.0,
    120: 10.0, 121: 10.0, 122: 10.0, 130: 200.0, 131: 200.0, 132: 200.0,
}  # fmt: skip


@dataclass
class _Segment:
    """Straight motion from ``p0`` along unit ``u`` over ``d`` mm, starting at speed ``v0`` (mm/s),
    cruising at most at ``vmax``, decelerating ``a`` mm/s² to rest at its end; ``t0`` emulated s."""

    p0: np.ndarray
    u: np.ndarray
    d: float
    v0: float
    vmax: float
    a: float
    t0: float

    def __post_init__(self) -> None:
        v0, a, d = self.v0, self.a, self.d
        if d <= v0 * v0 / (2 * a) + 1e-12:  # pure deceleration (a feed hold)
            self.vp, self.t1, self.d1, self.t2 = v0, 0.0, 0.0, 0.0
            self.t3 = v0 / a
            return
        self.vp = min(self.vmax, math.sqrt((2 * a * d + v0 * v0) / 2))
        self.t1 = (self.vp - v0) / a
        self.d1 = (self.vp**2 - v0 * v0) / (2 * a)
        d3 = self.vp**2 / (2 * a)
        self.t2 = max(0.0, (d - self.d1 - d3) / self.vp)
        self.t3 = self.vp / a

    @property
    def duration(self) -> float:
        return self.t1 + self.t2 + self.t3

    def s_v(self, t: float) -> tuple[float, float]:
        """Distance travelled (mm) and speed (mm/s) at emulated time ``t``."""
        tau = min(max(t - self.t0, 0.0), self.duration)
        a = self.a
        if tau <= self.t1:
            return self.v0 * tau + 0.5 * a * tau * tau, self.v0 + a * tau
        tau2 = tau - self.t1
        if tau2 <= self.t2:
            return self.d1 + self.vp * tau2, self.vp
        tau3 = tau2 - self.t2
        s = self.d1 + self.vp * self.t2 + self.vp * tau3 - 0.5 * a * tau3 * tau3
        return min(s, self.d), max(0.0, self.vp - a * tau3)

    def pos(self, t: float) -> np.ndarray:
        return self.p0 + self.u * self.s_v(t)[0]


class GrblEmulator:
    """One GRBL 1.1 board. Attach it to a ``PtyServer``; every method runs under ``lock``."""

    def __init__(
        self,
        *,
        speedup: float = 1.0,
        homing: bool = False,
        boot_s: float = 0.5,
        homing_s: float = 2.0,
        rx_size: int = 128,
        planner_size: int = 15,
        settings: dict[int, float] | None = None,
        reset_on_open: bool = True,
        critical_delay_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.lock = threading.RLock()
        self.speedup = float(speedup)
        self.boot_s = boot_s
        self.homing_s = homing_s
        self.rx_size = rx_size
        self.planner_size = planner_size
        self.settings = dict(DEFAULT_SETTINGS)
        self.settings[22] = 1 if homing else 0
        if settings:
            self.settings.update(settings)
        self.reset_on_open = reset_on_open
        self.critical_delay_s = critical_delay_s  # emulated s from ALARM:1/2 to [MSG:Reset to continue]
        self.coord = np.zeros((6, 3))  # G54..G59 offsets, machine mm (EEPROM: kept over power cycles)
        self.limit_switch = False  # a hard-limit switch is pressed (cleared by $X, as pulling off would)
        self.homed = False  # a homing cycle completed since power-up
        self.discarded_resets = 0  # soft resets received before [MSG:Reset to continue]
        self.status_reports = 0
        self._short_next: float | None = None
        self._ok_on_reset = False
        self._clock = clock
        self._t0 = clock()
        self.mpos = np.zeros(3)
        self.hardware_resets = 0
        self.soft_resets = 0
        self.rx_overflows = 0
        self.max_rx_fill = 0
        self.lines: list[str] = []  # every line executed, in order
        self.realtime: list[int] = []  # every real-time byte received
        self._alarm_at: tuple[int, float] | None = None
        self._reset_at: float | None = None
        self._boot(hard=True)

    # -- time ------------------------------------------------------------------------------------
    def now(self) -> float:
        """Emulated seconds since creation."""
        return (self._clock() - self._t0) * self.speedup

    # -- server interface ------------------------------------------------------------------------
    def on_open(self) -> None:
        if self.reset_on_open:  # DTR pulses the reset line of the microcontroller
            self._boot(hard=True)

    def power_cycle(self) -> None:
        self._boot(hard=True)

    def take_output(self) -> bytes:
        out, self._out = bytes(self._out), bytearray()
        return out

    def receive(self, data: bytes) -> None:
        for b in data:
            if self.state == "Boot":
                continue  # the bootloader is listening, not GRBL: bytes are lost
            if b in (0x3F, 0x21, 0x7E, 0x18) or b >= 0x80:
                self.realtime.append(b)
                self._realtime(b)
                continue
            if len(self._rx) >= self.rx_size - 1:
                self.rx_overflows += 1
                continue
            self._rx.append(b)
            self.max_rx_fill = max(self.max_rx_fill, len(self._rx))
        self._process_rx()

    def tick(self) -> None:
        t = self.now()
        if self.state == "Boot":
            if t >= self._boot_done:
                self._finish_boot()
            return
        if self._critical is not None:
            if t >= self._critical:
                self._critical = None
                self._send("[MSG:Reset to continue]")
            return
        if self._reset_at is not None and t >= self._reset_at:
            self._reset_at = None
            self._boot(hard=True)
            return
        if self.state == "Home":
            if t >= self._home_done:
                pull, inv = self.settings[27], int(self.settings[23])
                self.mpos = np.array([-(self.settings[130 + i] - pull) if inv >> i & 1 else -pull
                                      for i in range(3)])
                self.homed = True
                self.state = "Idle"
                self._send("ok")
            return
        self._advance(t)
        self._process_rx()

    # -- faults ----------------------------------------------------------------------------------
    def inject_alarm(self, code: int = 1, at_fraction: float = 0.5) -> None:
        """Raise ``ALARM:code`` (1 = hard limit) when the next move is ``at_fraction`` done."""
        with self.lock:
            self._alarm_at = (code, at_fraction)

    def inject_short_move(self, fraction: float = 0.5) -> None:
        """The next move ends, Idle, ``fraction`` of the way to its target."""
        with self.lock:
            self._short_next = fraction

    def execute(self, line: str) -> str | None:
        """Run one line as if it had arrived over the port; its reply (``ok``, ``error:N``)."""
        with self.lock:
            self.lines.append(line)
            return self._execute(line.strip())

    @property
    def wco(self) -> np.ndarray:
        """The work coordinate offset (machine = work + WCO), mm."""
        return self.coord[self.cs] + self.g92

    def inject_reset(self, after_s: float = 0.0) -> None:
        """Reboot on its own (brown-out, noise on the reset line) after ``after_s`` emulated s."""
        with self.lock:
            self._reset_at = self.now() + after_s

    # -- internals -------------------------------------------------------------------------------
    def _send(self, line: str) -> None:
        self._out.extend(line.encode("ascii") + b"\r\n")

    def _boot(self, hard: bool) -> None:
        if hard or not hasattr(self, "_out"):
            self._out = bytearray()  # a hardware reset loses what was not yet sent
        self._rx = bytearray()
        self._planner: list[tuple[str, np.ndarray | float, float]] = []
        self._seg: _Segment | None = None
        self._seg_target: np.ndarray | None = None
        self._seg_feed = 0.0
        self._alarm_lock = self.settings[22] == 1
        self._alarm_code = 0
        self._dwell_done = 0.0
        self._critical: float | None = None  # when [MSG:Reset to continue] is due
        self._wco_counter = 0  # the first report after a reset carries WCO
        self.feed = 0.0
        self.absolute = True
        self.inches = False
        self.motion_mode = 0
        self.cs = 0  # G54
        self.g92 = np.zeros(3)  # gc_init clears the G92 offset on every reset
        if hard:
            self.hardware_resets += 1
            self.homed = False
            self.mpos = np.zeros(3)
            self.state = "Boot"
            self._boot_done = self.now() + self.boot_s
        else:
            self.state = "Boot"
            self._boot_done = self.now()

    def _finish_boot(self) -> None:
        self._send("")
        self._send(BANNER)
        if self._alarm_lock:
            self.state = "Alarm"
            self._send("[MSG:'$H'|'$X' to unlock]")
        else:
            self.state = "Idle"
        if self.limit_switch and int(self.settings[21]) == 1:  # CHECK_LIMITS_AT_INIT
            self.state = "Alarm"
            self._alarm_lock = True
            self._send("[MSG:Check Limits]")

    def _moving(self) -> bool:
        return self.state in ("Run", "Hold:1", "Home")

    def _realtime(self, b: int) -> None:
        t = self.now()
        if b == 0x3F:  # '?'
            self._advance(t)
            self._send(self._status())
        elif b == 0x21:  # '!' feed hold
            self._advance(t)
            if self.state == "Run" and self._seg is not None:
                s, v = self._seg.s_v(t)
                p = self._seg.pos(t)
                a = self._seg.a
                d = min(v * v / (2 * a), self._seg.d - s)
                self._seg = _Segment(p, self._seg.u, d, v, v, a, t)
                self.state = "Hold:1"
        elif b == 0x7E:  # '~' cycle start / resume
            if self.state == "Hold:0" and self._seg_target is not None:
                self._start_segment(self._seg_target, self._seg_feed, t)
                self.state = "Run"
        elif b == 0x18:  # soft reset
            if self._critical is not None:  # the critical-event loop has not started: flag cleared
                self.discarded_resets += 1
                return
            self.soft_resets += 1
            if self._ok_on_reset:
                self._ok_on_reset = False
                self._send("ok")
            in_motion = self._moving()
            if in_motion:
                self._advance(t)
                if self._seg is not None:
                    self.mpos = self._seg.pos(t)
                self._alarm_lock = True
                self._send("ALARM:3")
            was_locked = self.state == "Alarm" or in_motion
            self._boot(hard=False)
            self._alarm_lock = was_locked  # only power-up locks for homing
            self._finish_boot()

    def _status(self) -> str:
        state = "Idle" if self.state == "Boot" else self.state
        p = self.mpos if self._seg is None else self._seg.pos(self.now())
        v = 0.0 if self._seg is None else self._seg.s_v(self.now())[1] * 60.0
        self.status_reports += 1
        mask = int(self.settings[10])
        if mask & 1:
            fields = [state, "MPos:" + _xyz(p)]
        else:
            fields = [state, "WPos:" + _xyz(p - self.wco)]
        if mask & 2:
            fields.append(f"Bf:{self.planner_size - len(self._planner)},{self.rx_size - 1 - len(self._rx)}")
        fields.append(f"FS:{v:.0f},0")
        if self._wco_counter > 0:
            self._wco_counter -= 1
        else:  # REPORT_WCO_REFRESH_BUSY_COUNT 30, REPORT_WCO_REFRESH_IDLE_COUNT 10
            self._wco_counter = (30 if self._moving() or state.startswith("Hold") else 10) - 1
            fields.append("WCO:" + _xyz(self.wco))
        return "<" + "|".join(fields) + ">"

    def _start_segment(self, target: np.ndarray, feed: float, t: float) -> None:
        delta = target - self.mpos
        d = float(np.linalg.norm(delta))
        self._seg_target, self._seg_feed = target, feed
        if d < 1e-9:
            self._seg = None
            self.mpos = target.copy()
            return
        a = min(self.settings[120 + i] for i in range(3) if abs(delta[i]) > 1e-12)
        self._seg = _Segment(self.mpos.copy(), delta / d, d, 0.0, feed / 60.0, a, t)

    def _advance(self, t: float) -> None:
        """Move the machine to emulated time ``t``: finish segments, start queued blocks."""
        while True:
            if self.state == "Alarm":
                return
            if self._seg is not None:
                seg = self._seg
                end = seg.t0 + seg.duration
                if self._alarm_at is not None and self.state == "Run":
                    code, frac = self._alarm_at
                    t_alarm = seg.t0 + frac * seg.duration
                    if t >= t_alarm:
                        self._alarm_at = None
                        self.mpos = seg.pos(t_alarm)
                        self._seg = None
                        self._planner.clear()
                        self.state = "Alarm"
                        self._alarm_code = code
                        self._alarm_lock = True
                        self._send(f"ALARM:{code}")
                        if code == 1:
                            self.limit_switch = True
                        if code in (1, 2):
                            self._critical = t + self.critical_delay_s
                        return
                if t < end:
                    return
                self.mpos = seg.pos(end)
                self._seg = None
                if self.state == "Hold:1":
                    self.state = "Hold:0"
                    return
                if self._seg_target is not None:
                    self.mpos = self._seg_target.copy()
                self._seg_target = None
                t_free = end
            else:
                t_free = t
            if self.state in ("Hold:0", "Hold:1"):
                return
            if self._dwell_done > t:
                return
            if not self._planner:
                if self.state == "Run":
                    self.state = "Idle"
                return
            kind, arg, feed = self._planner.pop(0)
            if kind == "dwell":
                self._dwell_done = t_free + float(arg) / 1.0
                self.state = "Run"
                continue
            self.state = "Run"
            target = np.asarray(arg, float)
            if self._short_next is not None:
                target = self.mpos + (target - self.mpos) * self._short_next
                self._short_next = None
            self._start_segment(target, feed, t_free)
            if self._seg is None:
                continue

    def _process_rx(self) -> None:
        while True:
            nl = -1
            for i, b in enumerate(self._rx):
                if b in (0x0A, 0x0D):
                    nl = i
                    break
            if nl < 0:
                return
            raw = bytes(self._rx[:nl]).decode("ascii", errors="replace")
            is_motion = bool(re.search(r"(^|[^A-Z])G0*[0-4]?(?![0-9.])", raw.upper())) or bool(
                re.search(r"[XYZ]", raw.upper())
            )
            if is_motion and not raw.strip().startswith("$") and len(self._planner) >= self.planner_size:
                return  # planner full: the line waits in the RX buffer, unanswered
            if self.state == "Home" or self._critical is not None:
                return
            del self._rx[: nl + 1]
            line = raw.strip()
            if not line:
                continue
            self.lines.append(line)
            reply = self._execute(line)
            if reply is not None:
                self._send(reply)

    def _execute(self, line: str) -> str | None:
        if len(line) > 80:
            return "error:11"
        up = line.upper().replace(" ", "")
        if up.startswith("$"):
            return self._system(up)
        if self.state == "Alarm":
            return "error:9"
        return self._gcode(up)

    def _system(self, cmd: str) -> str | None:
        if self.state in ("Run", "Hold:0", "Hold:1") and cmd not in ("$G", "$I"):
            return "error:8"
        if cmd == "$I":
            self._send(VERSION)
            self._send(f"[OPT:V,{self.planner_size},{self.rx_size}]")
            return "ok"
        if cmd == "$$":
            for k in sorted(self.settings):
                v = self.settings[k]
                self._send(f"${k}={v:.3f}" if k >= 100 or k in (11, 12, 24, 25, 27) else f"${k}={int(v)}")
            return "ok"
        if cmd == "$#":
            if self.state not in ("Idle", "Alarm"):
                return "error:8"
            for i in range(6):
                self._send(f"[G{54 + i}:{_xyz(self.coord[i])}]")
            self._send("[G28:0.000,0.000,0.000]")
            self._send("[G30:0.000,0.000,0.000]")
            self._send(f"[G92:{_xyz(self.g92)}]")
            self._send("[TLO:0.000]")
            self._send("[PRB:0.000,0.000,0.000:0]")
            return "ok"
        if cmd == "$G":
            units, dist = "G20" if self.inches else "G21", "G90" if self.absolute else "G91"
            self._send(f"[GC:G{self.motion_mode} G{54 + self.cs} G17 {units} {dist}"
                       f" G94 M5 M9 T0 F{self.feed:g} S0]")
            return "ok"
        if cmd == "$X":
            if self.state == "Alarm":
                self.state = "Idle"
                self._alarm_lock = False
                self.limit_switch = False
                self._send("[MSG:Caution: Unlocked]")
            return "ok"
        if cmd == "$H":
            if self.settings[22] != 1:
                return "error:5"
            self.state = "Home"
            self._alarm_lock = False
            self._home_done = self.now() + self.homing_s
            return None  # ok comes when the cycle ends
        m = re.fullmatch(r"\$(\d+)=(-?[0-9.]+)", cmd)
        if m:
            k = int(m.group(1))
            if k not in self.settings:
                return "error:3"
            if k == 20 and float(m.group(2)) == 1 and self.settings[22] != 1:
                return "error:10"
            self.settings[k] = float(m.group(2))
            return "ok"
        return "error:3"

    def _gcode(self, line: str) -> str:
        words = re.findall(r"([A-Z])([-+]?[0-9]*\.?[0-9]*)", line)
        if "".join(a + b for a, b in words) != line:
            return "error:1" if not line[:1].isalpha() else "error:2"
        motion = None
        target = dict[str, float]()
        dwell = None
        feed = None
        non_modal = None  # 10, 53, 92, 92.1
        l_word = None
        for letter, num in words:
            if num in ("", "+", "-", "."):
                return "error:2"
            value = float(num)
            if letter == "G":
                g = value
                if g in (0, 1):
                    motion = int(g)
                elif g == 4:
                    motion = 4
                elif g == 20:
                    self.inches = True
                elif g == 21:
                    self.inches = False
                elif g == 90:
                    self.absolute = True
                elif g == 91:
                    self.absolute = False
                elif g in (10, 53, 92, 92.1):
                    if non_modal is not None:
                        return "error:21"
                    non_modal = g
                elif g in (54, 55, 56, 57, 58, 59):
                    self.cs = int(g) - 54
                    self._wco_counter = 0
                elif g == 80:
                    motion = 80  # motion mode cancel
                elif g in (94, 17):
                    pass
                else:
                    return "error:20"
            elif letter in _AXES:
                target[letter] = value * (25.4 if self.inches else 1.0)
            elif letter == "F":
                feed = value * (25.4 if self.inches else 1.0)
            elif letter == "P":
                dwell = value
            elif letter == "L":
                l_word = value
            elif letter == "N":
                pass
            else:
                return "error:20"
        if feed is not None:
            self.feed = feed
        if motion == 4 and non_modal is not None:
            return "error:21"  # G4 is in G53's modal group (non-modal commands)
        if motion in (0, 1, 80):
            self.motion_mode = motion
        if non_modal in (10, 92, 92.1):
            return self._offsets(non_modal, l_word, dwell, target)
        if motion == 4:
            if dwell is None:
                return "error:28"
            self._planner.append(("dwell", dwell, 0.0))
            return "ok"
        if non_modal == 53 and self.motion_mode not in (0, 1):
            return "error:30"
        if target:
            if motion is None:
                motion = self.motion_mode
            if motion == 80:
                return "error:31"  # axis words and no motion mode to use them
            base = self._planned_end()
            p = base.copy()
            wco = self.wco
            for letter, v in target.items():
                i = _AXES.index(letter)
                if non_modal == 53:
                    p[i] = v  # machine coordinates, absolute whatever G90/G91 say
                elif self.absolute:
                    p[i] = v + wco[i]
                else:
                    p[i] = base[i] + v
            rates = [self.settings[110 + i] for i in range(3) if abs(p[i] - base[i]) > 1e-12] or [1.0]
            if motion == 1:
                if self.feed <= 0:
                    return "error:22"
                f = min(self.feed, *rates)
            else:
                f = min(rates)
            if int(self.settings[20]) == 1 and self._beyond_travel(p):
                return self._soft_limit_alarm()
            self._planner.append(("move", p, f))
            self._advance(self.now())
        return "ok"

    def _offsets(self, g: float, l_word: float | None, p_word: float | None, target: dict[str, float]) -> str:
        """G10 L2/L20 Pn, G92 and G92.1 (``gcode.c``), all in machine mm."""
        pos = self._planned_end()
        if g == 92.1:
            self.g92 = np.zeros(3)
        elif g == 92:
            if not target:
                return "error:26"
            for letter, v in target.items():
                i = _AXES.index(letter)
                self.g92[i] = pos[i] - self.coord[self.cs][i] - v
        else:
            if l_word not in (2, 20) or p_word is None or not 0 <= p_word <= 6 or p_word != int(p_word):
                return "error:28"
            n = self.cs if p_word == 0 else int(p_word) - 1
            for letter, v in target.items():
                i = _AXES.index(letter)
                self.coord[n][i] = v if l_word == 2 else pos[i] - self.g92[i] - v
        self._wco_counter = 0  # system_flag_wco_change: the next report carries WCO
        return "ok"

    def _beyond_travel(self, p: np.ndarray) -> bool:
        """``system_check_travel_limits``: machine space is [-max_travel, 0] on every axis."""
        return any(p[i] > 0.0 or p[i] < -self.settings[130 + i] for i in range(3))

    def _soft_limit_alarm(self) -> str | None:
        """``limits_soft_check``: hold a running cycle, then the critical ALARM:2. The line is
        never answered; the planner is flushed, the machine position kept."""
        t = self.now()
        self._advance(t)
        delay = self.critical_delay_s
        if self.state == "Run" and self._seg is not None:
            s, v = self._seg.s_v(t)
            a = self._seg.a
            d = min(v * v / (2 * a), self._seg.d - s)
            self.mpos = self._seg.pos(t) + self._seg.u * d  # where the feed hold brings it to rest
            delay += v / a
        elif self._seg is not None:
            self.mpos = self._seg.pos(t)
        self._seg, self._seg_target = None, None
        self._planner.clear()
        self.state = "Alarm"
        self._alarm_lock = True
        self._alarm_code = 2
        self._send("ALARM:2")
        self._critical = t + delay
        self._ok_on_reset = True  # mc_line returns on sys.abort: the line's ok precedes the banner
        return None

    def _planned_end(self) -> np.ndarray:
        for kind, arg, _ in reversed(self._planner):
            if kind == "move":
                return np.asarray(arg, float)
        if self._seg_target is not None:
            return self._seg_target.copy()
        return self.mpos.copy()


def _xyz(p: np.ndarray) -> str:
    return ",".join(f"{x:.3f}" for x in p)
