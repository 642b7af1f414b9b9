"""A chain of Zaber devices speaking the Zaber ASCII protocol, for the ``zaber:`` driver's tests.

Messages (Zaber ASCII protocol manual): commands ``/d a [id] command [data][:cc]``, replies
``@dd a [id] OK|RJ IDLE|BUSY FL data[:cc]`` where FL is the highest-priority warning flag (``--``
for none), and ``cc`` the optional LRC checksum. Modelled commands: empty (status), ``get pos``,
``move abs N``, ``move rel N``, ``home``, ``stop``, ``estop``, ``warnings``, ``warnings clear``,
``get``/``set`` of ``maxspeed``, ``accel``, ``limit.min``, ``limit.max``; ``get`` of the device
settings ``deviceid``, ``system.serial`` and ``version`` (axis 0 only). Rejections: BADCOMMAND,
BADDATA, BADAXIS, DEVICEONLY. Warning flags: ``WR`` (no reference position: set at power-up until
homed), ``NI`` (a move was interrupted by stop or by another move), ``FS`` (a stall, ``stall``: the
axis stops where it is and refuses to move until ``warnings clear``), ``FZ`` (peripheral inactive)
and any other flag injected with ``set_flag``. ``shortfall`` on an axis makes its moves end that
many microsteps short of the target with no flag (a slipping drive).

Positions are in microsteps; speeds as in the devices' ``maxspeed`` (microsteps/s × 1.6384) and
``accel`` (microsteps/s² × 1.6384 / 10). Timing is emulated with ``speedup``.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .grbl_emulator import _Segment

_FLAG_PRIORITY = ["FF", "FZ", "FD", "FQ", "FS", "FT", "FB", "FP", "FE", "WH", "WL", "WS", "WV", "WT",
                  "WM", "WR", "NC", "NI", "ND", "NU", "NJ"]  # fmt: skip
_SPEED_UNIT = 1.6384  # maxspeed data per microstep/s


def lrc(payload: str) -> str:
    """Zaber's checksum of the text between the start character and ``:``: two hex digits."""
    return f"{(256 - sum(payload.encode('ascii')) % 256) % 256:02X}"


@dataclass
class ZaberAxisState:
    """One emulated axis: position in microsteps, settings, active warning flags, motion segment."""

    pos: float = 0.0
    maxspeed: float = 153600.0  # data units (microsteps/s × 1.6384): about 94 kmicrosteps/s
    accel: float = 2000.0  # data units (microsteps/s² × 0.16384)
    limit_min: int = 0
    limit_max: int = 1_000_000
    flags: set[str] = field(default_factory=set)
    seg: _Segment | None = None
    target: float = 0.0
    homing: bool = False
    shortfall: int = 0  # microsteps every move ends short of its target (0: exact)


class ZaberEmulator:
    """Devices ``1..len(axes_per_device)`` on one port; ``axes_per_device[i]`` axes on device i+1."""

    def __init__(
        self,
        axes_per_device: tuple[int, ...] = (1,),
        *,
        speedup: float = 1.0,
        limit_max: int = 1_000_000,
        limit_min: int = 0,
        homed: bool = False,
        home_s: float = 1.0,
        device_id: int = 30222,
        serials: tuple[int, ...] | None = None,
        version: str = "7.38",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.lock = threading.RLock()
        self.speedup = float(speedup)
        self.home_s = home_s
        self._clock = clock
        self._t0 = clock()
        self.limit_max = limit_max
        self.limit_min = limit_min
        self._homed_at_start = homed
        self.commands: list[str] = []  # every command line received
        self.checksum_errors = 0
        self._axes_per_device = axes_per_device
        #: device settings that survive a power cycle: number -> (deviceid, system.serial, version)
        self.identity: dict[int, tuple[int, int, str]] = {
            d: (device_id, (serials or tuple(range(51001, 51001 + len(axes_per_device))))[d - 1], version)
            for d in range(1, len(axes_per_device) + 1)}
        self._power_on()

    def _power_on(self) -> None:
        self.axes: dict[tuple[int, int], ZaberAxisState] = {}
        for d, n in enumerate(self._axes_per_device, start=1):
            for a in range(1, n + 1):
                st = ZaberAxisState(limit_min=self.limit_min, limit_max=self.limit_max)
                if not self._homed_at_start:
                    st.flags.add("WR")
                self.axes[(d, a)] = st
        self._rx = bytearray()
        self._out = bytearray()

    def now(self) -> float:
        return (self._clock() - self._t0) * self.speedup

    # -- server interface ------------------------------------------------------------------------
    def on_open(self) -> None:
        """Zaber controllers do not reset when the port opens."""

    def power_cycle(self, homed: bool = False) -> None:
        """Power off and on: every position becomes 0 and, unless ``homed`` (a device with an
        absolute encoder), ``WR`` is raised; settings (speeds, limits, identity) are kept, as the
        devices keep them in non-volatile memory."""
        with self.lock:
            for st in self.axes.values():
                st.pos, st.target, st.seg, st.homing = 0.0, 0.0, None, False
                st.flags = set() if homed else {"WR"}
            self._rx = bytearray()
            self._out = bytearray()

    def take_output(self) -> bytes:
        out, self._out = bytes(self._out), bytearray()
        return out

    def receive(self, data: bytes) -> None:
        self._rx.extend(data)
        while b"\n" in self._rx:
            i = self._rx.index(b"\n")
            line = bytes(self._rx[:i]).decode("ascii", errors="replace").strip()
            del self._rx[: i + 1]
            if line:
                self._handle(line)

    def tick(self) -> None:
        t = self.now()
        for st in self.axes.values():
            self._advance(st, t)

    # -- faults ----------------------------------------------------------------------------------
    def set_flag(self, device: int, axis: int, flag: str) -> None:
        """Raise warning ``flag`` (e.g. ``FZ``, ``FS``) on an axis until ``warnings clear``."""
        with self.lock:
            self.axes[(device, axis)].flags.add(flag)

    def stall(self, device: int, axis: int) -> None:
        """The axis stalls: it stops where it is (a whole microstep) and raises ``FS``, which holds
        until ``warnings clear``; moves are refused meanwhile."""
        with self.lock:
            st = self.axes[(device, axis)]
            self._advance(st, self.now())
            if st.seg is not None:
                st.pos = float(round(st.seg.pos(self.now())[0]))
                st.target, st.seg, st.homing = st.pos, None, False
            st.flags.add("FS")

    # -- internals -------------------------------------------------------------------------------
    def _advance(self, st: ZaberAxisState, t: float) -> None:
        if st.seg is None:
            return
        if t >= st.seg.t0 + st.seg.duration:
            st.pos = st.target if not st.homing else 0.0
            st.seg = None
            if st.homing:
                st.target = 0.0
                st.homing = False
                st.flags.discard("WR")
                st.flags.discard("WH")
        else:
            st.pos = float(st.seg.pos(t)[0])

    def _start(self, st: ZaberAxisState, target: float, t: float) -> None:
        self._advance(st, t)
        if st.seg is not None:
            st.flags.add("NI")  # a new move interrupts the current one
        v0 = 0.0
        if st.shortfall and abs(target - st.pos) > st.shortfall:
            target -= st.shortfall if target > st.pos else -st.shortfall
        d = abs(target - st.pos)
        st.target = target
        if d < 0.5:
            st.seg = None
            st.pos = target
            return
        u = np.array([1.0 if target > st.pos else -1.0])
        st.seg = _Segment(np.array([st.pos]), u, d, v0, st.maxspeed / _SPEED_UNIT,
                          st.accel * 10 / _SPEED_UNIT, t)

    def _device_of(self, sts: list[ZaberAxisState]) -> int:
        return next(d for (d, _), st in self.axes.items() if st is sts[0])

    def _flag(self, sts: list[ZaberAxisState]) -> str:
        active = set().union(*(s.flags for s in sts)) if sts else set()
        for f in _FLAG_PRIORITY:
            if f in active:
                return f
        return sorted(active)[0] if active else "--"

    def _reply(self, d: int, a: int, mid: str | None, ok: bool, sts: list[ZaberAxisState], data: str,
               checksum: bool) -> None:
        busy = any(s.seg is not None for s in sts)
        parts = [f"{d:02d}", str(a)] + ([mid] if mid is not None else []) + [
            "OK" if ok else "RJ", "BUSY" if busy else "IDLE", self._flag(sts), data]
        body = " ".join(parts)
        line = "@" + body + (":" + lrc(body) if checksum else "")
        self._out.extend(line.encode("ascii") + b"\r\n")

    def _handle(self, line: str) -> None:
        self.commands.append(line)
        checksum = False
        m = re.fullmatch(r"/(.*?)(?::([0-9A-Fa-f]{2}))?", line)
        if not m:
            return  # not a command: devices ignore it
        body = m.group(1)
        if m.group(2) is not None:
            checksum = True
            if lrc(body).upper() != m.group(2).upper():
                self.checksum_errors += 1
                return  # a corrupted command is dropped, as the devices do
        words = body.split()
        nums: list[int] = []
        while words and re.fullmatch(r"\d+", words[0]) and len(nums) < 3:
            nums.append(int(words.pop(0)))
        device = nums[0] if nums else 0
        axis = nums[1] if len(nums) > 1 else 0
        mid = f"{nums[2]:02d}" if len(nums) > 2 else None
        cmd = " ".join(words)
        t = self.now()
        devices = sorted({d for d, _ in self.axes}) if device == 0 else [device]
        for d in devices:
            if all(k[0] != d for k in self.axes):
                continue  # nobody with that number on the chain: silence
            if axis == 0:
                sts = [s for k, s in self.axes.items() if k[0] == d]
            elif (d, axis) in self.axes:
                sts = [self.axes[(d, axis)]]
            else:
                self._reply(d, axis, mid, False, [], "BADAXIS", checksum)
                continue
            for s in sts:
                self._advance(s, t)
            ok, data = self._execute(cmd, sts, axis, t)
            self._reply(d, axis, mid, ok, sts, data, checksum)

    def _execute(self, cmd: str, sts: list[ZaberAxisState], axis: int, t: float) -> tuple[bool, str]:
        if cmd == "":
            return True, "0"
        if cmd in ("stop", "estop"):
            for s in sts:
                if s.seg is not None:
                    s.flags.add("NI")
                    s.pos = float(round(s.seg.pos(t)[0]))  # the motor halts on a whole microstep
                    s.target = s.pos
                    s.seg = None
                    s.homing = False
            return True, "0"
        if cmd == "warnings" or cmd == "warnings clear":
            flags = sorted(set().union(*(s.flags for s in sts)))
            if cmd == "warnings clear":
                for s in sts:
                    s.flags = {f for f in s.flags if f == "WR"}  # WR holds until homed
            return True, " ".join([f"{len(flags):02d}", *flags])
        if cmd == "home":
            for s in sts:
                if any(f.startswith("F") for f in s.flags):
                    return False, "BADCOMMAND"
            for s in sts:
                self._start(s, -1.0, t)  # travel to the switch at the bottom of the range
                if s.seg is None:
                    s.seg = _Segment(np.array([s.pos]), np.array([-1.0]), 1.0, 0.0, 1.0, 1.0, t)
                s.homing = True
            return True, "0"
        m = re.fullmatch(r"move (abs|rel) (-?\d+)", cmd)
        if m:
            if axis == 0 and len(sts) > 1:
                return False, "BADAXIS"
            s = sts[0]
            if "FZ" in s.flags or any(f in s.flags for f in ("FD", "FQ", "FS")):
                return False, "BADCOMMAND"
            value = int(m.group(2))
            target = value if m.group(1) == "abs" else s.target + value
            if not s.limit_min <= target <= s.limit_max:
                return False, "BADDATA"
            self._start(s, float(target), t)
            return True, "0"
        if re.fullmatch(r"move (abs|rel).*", cmd):
            return False, "BADDATA"
        m = re.fullmatch(r"get (deviceid|system\.serial|version)", cmd)
        if m:
            if axis != 0:
                return False, "DEVICEONLY"
            device_id, serial, version = self.identity[self._device_of(sts)]
            return True, {"deviceid": str(device_id), "system.serial": str(serial), "version": version}[m.group(1)]
        m = re.fullmatch(r"(get|set) (pos|maxspeed|accel|limit\.min|limit\.max)(?: (-?\d+))?", cmd)
        if m:
            attr = {"pos": "pos", "maxspeed": "maxspeed", "accel": "accel", "limit.min": "limit_min",
                    "limit.max": "limit_max"}[m.group(2)]
            if m.group(1) == "get":
                return True, " ".join(f"{round(getattr(s, attr)):d}" for s in sts)
            if m.group(3) is None or attr == "pos" and any(s.seg is not None for s in sts):
                return False, "BADDATA"
            for s in sts:
                setattr(s, attr, float(m.group(3)) if attr in ("maxspeed", "accel") else int(m.group(3)))
            return True, "0"
        return False, "BADCOMMAND"
