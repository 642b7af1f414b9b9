"""What a device spec says of one of a plan's axes, merged into the plan's axes.

A spec such as ``grbl:/dev/ttyUSB0?axis=A&min=0&max=90`` or ``zaber:/dev/ttyUSB1?unit=mm&max=10``
may describe one axis while the plan gives ``axes=``: the spec's ``min``/``max`` become limits
that the driver intersects with the plan's, and its other keys fill in what the plan leaves out
and must agree with what the plan says.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from .errors import DeviceSpecError


def merge_spec_axis(
    spec: str,
    axes: Mapping[str, Any],
    name: str | None,
    given: Mapping[str, Any],
    same: Callable[[str, Any, Any], bool],
) -> tuple[dict[str, Any], dict[str, tuple[float, float]]]:
    """(axes, spec_limits): the plan's ``axes`` with the spec's keys ``given`` for axis ``name``.

    ``name`` is the spec's ``axis=`` (None: the plan's only axis); ``given`` its other axis keys.
    The axis becomes a mapping; a key the plan gives too must agree with it, as
    ``same(key, plan value, spec value)`` tells, or DeviceSpecError names both. ``spec_limits``
    is ``{name: (min, max)}`` when the spec gives either, else empty.
    """
    if name is None:
        if len(axes) != 1:
            raise DeviceSpecError(f"{spec}: the plan has axes {', '.join(axes)}; name the one the spec's "
                                  "options are for with axis=NAME")
        name = next(iter(axes))
    if name not in axes:
        raise DeviceSpecError(f"{spec}: axis={name} is not one of the plan's axes ({', '.join(axes)})")
    rest = dict(given)
    limits = {k: float(rest.pop(k)) for k in ("min", "max") if k in rest}
    out = dict(axes)
    plan = out[name]
    d = dict(plan) if isinstance(plan, Mapping) else {k: v for k, v in vars(plan).items() if k != "name"}
    for k, v in rest.items():
        if k in d and not same(k, d[k], v):
            raise DeviceSpecError(f"{spec}: {k}={v} disagrees with the plan's axis {name} ({k}: {d[k]}); "
                                  "give it in one place")
        d[k] = v
    out[name] = d
    return out, ({name: (limits.get("min", -math.inf), limits.get("max", math.inf))} if limits else {})
