"""The ``Camera`` and ``Stage`` protocols every driver implements (bluesky's protocols are the model).

Units: seconds for time; stage axes in their own unit (``deg`` for rotary, ``mm`` for linear),
as a person types them in plans. Images are numpy arrays: (H, W) uint8/uint16 or (H, W, 3) uint8 BGR.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class StreamInfo:
    """One image stream of a camera (a stereo head has two: ``left`` and ``right``)."""

    name: str
    width: int
    height: int
    pixel_format: str


@dataclass(frozen=True)
class CameraInfo:
    """What a camera says about itself."""

    name: str
    bus: str
    serial: str
    streams: tuple[StreamInfo, ...]
    driver: str = ""


@dataclass
class Frame:
    """One image with its kernel (or simulated) timestamp in seconds and sequence number."""

    image: np.ndarray
    timestamp_s: float
    sequence: int


@dataclass
class FrameSet:
    """The frames of one grab, one per stream, plus the skew between them (seconds)."""

    frames: dict[str, Frame]
    skew_s: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Camera(Protocol):
    def open(self) -> None: ...

    def close(self) -> None: ...

    def info(self) -> CameraInfo: ...

    def set_controls(self, **controls: Any) -> dict[str, Any]:
        """Set controls (exposure, gain, focus, white balance; automatic modes off);
        returns the values read back from the device."""
        ...

    def grab(self, timeout_s: float = 2.0) -> FrameSet: ...


@dataclass(frozen=True)
class Axis:
    """A stage axis: name as in plans (``A``, ``X``), unit, and soft limits in that unit."""

    name: str
    unit: str
    min: float
    max: float

    def allows(self, value: float) -> bool:
        return self.min <= value <= self.max


@dataclass(frozen=True)
class StageReference:
    """What a stage's positions are measured from, as the controller tells it.

    A session stores this after every move; a resume compares the stage's new reference with
    the stored one (``differences``) and refuses when they disagree, since poses before and
    after would refer to different origins and the soft limits would shift with them.

    ``controller``: identity (firmware version, device id, serial number), "" when unknown.
    ``homed``: the axes were referenced (homing switches, or a home command) since power-up.
    ``machine_position``: axis -> position in machine coordinates, in the axis unit.
    ``work_offset``: axis -> the controller's work-coordinate offset (machine = work + offset), in
    the axis unit; 0 where the controller has none.
    """

    controller: str
    homed: bool
    machine_position: dict[str, float]
    work_offset: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "homed": bool(self.homed),
                "machine_position": {k: float(v) for k, v in self.machine_position.items()},
                "work_offset": {k: float(v) for k, v in self.work_offset.items()}}

    @classmethod
    def from_dict(cls, d: Any) -> StageReference:
        """The reference stored by ``to_dict``; ValueError when ``d`` does not have its shape."""
        if not isinstance(d, dict):
            raise ValueError("a stage reference must be a mapping")
        try:
            mp = {str(k): float(v) for k, v in dict(d.get("machine_position") or {}).items()}
            wo = {str(k): float(v) for k, v in dict(d.get("work_offset") or {}).items()}
        except (TypeError, ValueError, OverflowError) as e:  # OverflowError: an integer beyond a float
            raise ValueError(f"a stage reference has a non-numeric position or offset ({e})") from None
        return cls(str(d.get("controller", "")), bool(d.get("homed", False)), mp, wo)

    def differences(self, now: StageReference, tolerance: float = 1e-3) -> list[str]:
        """What changed from this (stored) reference to ``now``, in words; empty when nothing did.
        Positions and offsets are compared within ``tolerance`` (axis units)."""
        out = []
        if self.controller and now.controller and self.controller != now.controller:
            out.append(f"controller {self.controller!r} is now {now.controller!r}")
        if self.homed and not now.homed:
            out.append("the stage was homed and is not any more (power cycle or reset)")
        for label, a, b in (("machine position", self.machine_position, now.machine_position),
                            ("work offset", self.work_offset, now.work_offset)):
            for axis in sorted(set(a) | set(b)):
                va, vb = a.get(axis, 0.0), b.get(axis, 0.0)
                if not abs(va - vb) <= tolerance:
                    out.append(f"{label} of {axis} was {va:g}, is now {vb:g}")
        return out


@runtime_checkable
class Stage(Protocol):
    @property
    def axes(self) -> dict[str, Axis]: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def home(self) -> None: ...

    def move_to(self, **targets: float) -> None:
        """Move to absolute positions; return when the motion is complete, or raise.
        A target beyond a soft limit raises SoftLimitError before anything is sent."""
        ...

    def position(self) -> dict[str, float]: ...

    def stop(self) -> None:
        """Stop motion at once (callable from any thread)."""
        ...

    def reference(self) -> StageReference:
        """What positions are measured from now (homing state, machine position, work offset,
        controller identity); reads the controller, moves nothing."""
        ...


def check_soft_limits(device: str, axes: dict[str, Axis], targets: dict[str, float]) -> None:
    """Raise SoftLimitError (sending nothing) when a target is unknown, not a number (a string,
    None, an integer too large for a float) or beyond its axis' limits."""
    from .errors import SoftLimitError

    for name, value in targets.items():
        if name not in axes:
            raise SoftLimitError(device, f"no axis {name!r}; axes are {', '.join(axes)}")
        ax = axes[name]
        try:
            value = float(value)
        except (TypeError, ValueError, OverflowError):
            try:
                shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
            except ValueError:  # an integer with more digits than Python will print
                shown = f"a {type(value).__name__} too large to print"
            raise SoftLimitError(device, f"move {name}={shown} is not a number of {ax.unit}") from None
        if not (np.isfinite(value) and ax.allows(value)):
            raise SoftLimitError(
                device,
                f"move {name}={value:g} {ax.unit} is beyond the soft limits [{ax.min:g}, {ax.max:g}]",
            )
