"""Open devices from spec strings, the same in plans and on the command line.

``v4l2:/dev/video0``, ``v4l2-sbs:…``, ``v4l2-pair:/dev/video0,/dev/video2``, ``replay:DIR``,
``sim:stereo``; ``grbl:/dev/ttyUSB0``, ``zaber:/dev/ttyUSB1``, ``grbl:socket://127.0.0.1:PORT``,
``sim:turntable``. Each kind maps to ``module:function`` and is imported only when used.

Soft limits in a stage spec (``zaber:/dev/ttyUSB1?min=0&max=10``, in the axis unit) narrow the
plan's when both are given; they never widen them. The Zaber driver also intersects the devices'
own ``limit.min``/``limit.max`` on ``open()`` and tells where each came from (``limit_sources()``).
"""

from __future__ import annotations

import importlib
from typing import Any

from .errors import DeviceSpecError
from .protocols import Camera, Stage

#: camera kind -> "module:factory"; factory(spec_rest: str, **options) -> Camera
CAMERA_KINDS: dict[str, str] = {
    "sim": "rigcal.drivers.sim.devices:open_sim_camera",
    "replay": "rigcal.drivers.bag:open_replay",  # a bag (.bag, .db3, .mcap), else drivers/replay
    "v4l2": "rigcal.drivers.v4l2.camera:open_v4l2_camera",
    "v4l2-sbs": "rigcal.drivers.v4l2.camera:open_v4l2_sbs_camera",
    "v4l2-tb": "rigcal.drivers.v4l2.camera:open_v4l2_tb_camera",
    "v4l2-y8i": "rigcal.drivers.v4l2.camera:open_v4l2_y8i_camera",
    "v4l2-pair": "rigcal.drivers.v4l2.camera:open_v4l2_pair_camera",
}

#: stage kind -> "module:factory"; factory(spec_rest: str, **options) -> Stage
STAGE_KINDS: dict[str, str] = {
    "sim": "rigcal.drivers.sim.devices:open_sim_stage",
    "grbl": "rigcal.drivers.grbl:open_grbl_stage",
    "zaber": "rigcal.drivers.zaber:open_zaber_stage",
}


def split_spec(spec: str) -> tuple[str, str]:
    """``"grbl:/dev/ttyUSB0"`` -> ``("grbl", "/dev/ttyUSB0")``."""
    kind, sep, rest = spec.partition(":")
    if not sep or not kind:
        raise DeviceSpecError(f"device spec {spec!r} must look like KIND:WHERE, e.g. sim:stereo")
    return kind, rest


def _factory(table: dict[str, str], spec: str, what: str):
    kind, rest = split_spec(spec)
    if kind not in table:
        raise DeviceSpecError(f"unknown {what} kind {kind!r} in {spec!r}; known: {', '.join(sorted(table))}")
    module, _, func = table[kind].partition(":")
    return getattr(importlib.import_module(module), func), rest


def open_camera(spec: str, **options: Any) -> Camera:
    """A Camera (not yet opened) for ``spec``."""
    factory, rest = _factory(CAMERA_KINDS, spec, "camera")
    return factory(rest, **options)


def open_stage(spec: str, **options: Any) -> Stage:
    """A Stage (not yet opened) for ``spec``."""
    factory, rest = _factory(STAGE_KINDS, spec, "stage")
    return factory(rest, **options)
