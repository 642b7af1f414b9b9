"""Units of stage axes: a closed set per kind of axis, converted, never only labelled.

Rotary axes take ``deg`` or ``rad``; linear axes ``mm``, ``m`` or ``um`` (``µm`` is the same
unit). Every conversion goes through SI (radians, metres). A unit outside the set is refused
with ``UnitError``: ``furlong`` is a typo, not a scale.
"""

from __future__ import annotations

import math
from typing import Literal

from .errors import InputError

AxisKind = Literal["rotary", "linear"]

#: unit -> (kind, SI units per one of this unit)
UNITS: dict[str, tuple[AxisKind, float]] = {
    "deg": ("rotary", math.pi / 180.0),
    "rad": ("rotary", 1.0),
    "mm": ("linear", 1e-3),
    "m": ("linear", 1.0),
    "um": ("linear", 1e-6),
    "µm": ("linear", 1e-6),
}

#: the unit controllers and people use for each kind (GRBL machine units, Zaber native scales)
NATIVE: dict[AxisKind, str] = {"rotary": "deg", "linear": "mm"}


class UnitError(InputError):
    """A unit outside the closed set, or a conversion between kinds (degrees to millimetres)."""


def _entry(unit: str) -> tuple[AxisKind, float]:
    try:
        return UNITS[unit]
    except (KeyError, TypeError):
        raise UnitError(
            f"unit {unit!r} is not known; use deg or rad for a rotary axis, mm, m or um for a linear one"
        ) from None


def check_unit(unit: str) -> str:
    """``unit`` when it is in the closed set; UnitError otherwise."""
    _entry(unit)
    return unit


def axis_kind(unit: str) -> AxisKind:
    """``"rotary"`` for deg/rad, ``"linear"`` for mm/m/um."""
    return _entry(unit)[0]


def si_unit(unit: str) -> str:
    """``"rad"`` for a rotary unit, ``"m"`` for a linear one."""
    return "rad" if axis_kind(unit) == "rotary" else "m"


def native_unit(unit: str) -> str:
    """``"deg"`` for a rotary unit, ``"mm"`` for a linear one."""
    return NATIVE[axis_kind(unit)]


def factor(from_unit: str, to_unit: str) -> float:
    """How many ``to_unit`` make one ``from_unit`` (``factor("deg", "rad") == pi / 180``)."""
    k1, s1 = _entry(from_unit)
    k2, s2 = _entry(to_unit)
    if k1 != k2:
        raise UnitError(f"cannot convert {from_unit} ({k1}) to {to_unit} ({k2})")
    return 1.0 if from_unit == to_unit else s1 / s2


def convert(value: float, from_unit: str, to_unit: str) -> float:
    """``value`` in ``from_unit`` expressed in ``to_unit``."""
    return float(value) * factor(from_unit, to_unit)


def to_si(value: float, unit: str) -> float:
    """``value`` in ``unit`` in radians or metres."""
    return float(value) * _entry(unit)[1]


def from_si(value: float, unit: str) -> float:
    """``value`` in radians or metres expressed in ``unit``."""
    return float(value) / _entry(unit)[1]
