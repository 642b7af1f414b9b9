"""Open simulated devices from spec strings; cameras and stages opened apart share one world.

Specs (options after ``?``, ``&``-separated ``key=value``, parsed strictly)::

    sim:stereo[?model=pinhole|fisheye&seed=N&tilt=0|1&fail_after=N&noise=σ&blur=σ&vignetting=v&supersample=S]
    sim:mono[?camera=cam0&…same camera keys…]
    sim:turntable[?model=…&seed=…&time_scale=s&step_error_deg=e&speed_deg_s=v&accel_deg_s2=a]
    sim:linear[?time_scale=s&speed_mm_s=v&accel_mm_s2=a]      (X Y Z in mm, not part of the world)

``model``, ``seed`` and ``tilt`` (1: the two-axis rig, the turntable on a tilt cradle with axis B)
choose the world: when they differ from the current world's, a new
world is built and becomes current (so ``sim:stereo?model=fisheye`` and a later plain
``sim:turntable`` share it). Keyword options of ``open_camera(spec, **options)`` count as
spec options.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any
from urllib.parse import unquote

from ..errors import DeviceSpecError
from .stereo_head import SimCamera, SimCameraBase, SimStereoHead
from .turntable import SimLinearStage, SimStage
from .world import SimWorld, turntable_stereo_world

_lock = threading.Lock()
_world: SimWorld | None = None

def _flag(value: str) -> bool:
    """``1``/``true``/``yes`` or ``0``/``false``/``no``."""
    v = value.strip().lower()
    if v in ("1", "true", "yes"):
        return True
    if v in ("0", "false", "no"):
        return False
    raise ValueError(value)


_flag.__name__ = "flag (0 or 1)"

_WORLD_KEYS: dict[str, Callable[[str], Any]] = {"model": str, "seed": int, "tilt": _flag}
#: a world parameter's value when the world's params do not name it
_WORLD_DEFAULTS: dict[str, Any] = {"tilt": False}
_CAMERA_KEYS: dict[str, Callable[[str], Any]] = {
    "fail_after": int,
    "noise": float,
    "blur": float,
    "vignetting": float,
    "supersample": int,
    "time_scale": float,
}
_MONO_KEYS: dict[str, Callable[[str], Any]] = {"camera": str}
_LINEAR_KEYS: dict[str, Callable[[str], Any]] = {
    "time_scale": float,
    "speed_mm_s": float,
    "accel_mm_s2": float,
}
_STAGE_KEYS: dict[str, Callable[[str], Any]] = {
    "time_scale": float,
    "step_error_deg": float,
    "speed_deg_s": float,
    "accel_deg_s2": float,
}


def set_world(world: SimWorld | None) -> None:
    """Make ``world`` the process-wide simulated world (None: build the default on next use)."""
    global _world
    with _lock:
        _world = world


def current_world() -> SimWorld:
    """The process-wide world, built as ``turntable_stereo_world()`` on first use."""
    global _world
    with _lock:
        if _world is None:
            _world = turntable_stereo_world()
        return _world


def _world_for(opts: dict[str, Any]) -> SimWorld:
    """The current world if it matches the spec's ``model``/``seed``, else a new current one."""
    global _world
    wanted = {k: opts[k] for k in _WORLD_KEYS if k in opts}
    with _lock:
        if _world is not None and all(_world.params.get(k, _WORLD_DEFAULTS.get(k)) == v for k, v in wanted.items()):
            return _world
        base = {k: _world.params[k] for k in _WORLD_KEYS if _world is not None and k in _world.params}
        _world = turntable_stereo_world(**(base | wanted))
        return _world


def parse_options(spec: str, rest: str, allowed: dict[str, Callable[[str], Any]], extra: dict[str, Any]):
    """``"stereo?seed=3"`` -> (``"stereo"``, {"seed": 3}); unknown keys and bad values raise."""
    kind, _, query = rest.partition("?")
    raw: dict[str, Any] = {}
    if query:
        for pair in query.split("&"):
            key, sep, value = pair.partition("=")
            if not sep or not key:
                raise DeviceSpecError(f"{spec!r}: option {pair!r} must look like key=value")
            if key in raw:
                raise DeviceSpecError(f"{spec!r}: option {key!r} given twice")
            raw[key] = unquote(value)
    raw.update(extra)
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in allowed:
            raise DeviceSpecError(
                f"{spec!r}: unknown option {key!r}; {kind or 'this device'} takes {', '.join(sorted(allowed))}"
            )
        try:
            out[key] = value if not isinstance(value, str) else allowed[key](value)
        except ValueError:
            raise DeviceSpecError(
                f"{spec!r}: option {key}={value!r} is not a valid {allowed[key].__name__}"
            ) from None
    return kind, out


def open_sim_camera(rest: str, **options: Any) -> SimCameraBase:
    """``sim:stereo`` (a :class:`SimStereoHead`) or ``sim:mono`` (a :class:`SimCamera`)."""
    spec = f"sim:{rest}"
    kind = rest.partition("?")[0]
    if kind == "stereo":
        allowed = _WORLD_KEYS | _CAMERA_KEYS
    elif kind == "mono":
        allowed = _WORLD_KEYS | _CAMERA_KEYS | _MONO_KEYS
    else:
        raise DeviceSpecError(f"unknown simulated camera {spec!r}; use sim:stereo or sim:mono")
    _, opts = parse_options(spec, rest, allowed, options)
    world = _world_for(opts)
    overrides = {
        field: opts[key]
        for key, field in (
            ("noise", "noise_sigma"),
            ("blur", "blur_sigma_px"),
            ("vignetting", "vignetting"),
            ("supersample", "supersample"),
        )
        if key in opts
    }
    common = {
        "fail_after": opts.get("fail_after"),
        "time_scale": opts.get("time_scale", 0.0),
        "render_overrides": overrides,
    }
    if kind == "stereo":
        return SimStereoHead(world, name=spec, **common)
    return SimCamera(world, name=spec, camera=opts.get("camera", "cam0"), **common)


def open_sim_stage(rest: str, **options: Any) -> SimStage:
    """``sim:turntable``: the current world's turntable, with the spec's options applied;
    ``sim:linear``: a new three-axis linear stage (X Y Z, mm) on the world's clock."""
    spec = f"sim:{rest}"
    kind = rest.partition("?")[0]
    if kind == "linear":
        _, opts = parse_options(spec, rest, _LINEAR_KEYS, options)
        return SimLinearStage(spec, clock=current_world().clock, **opts)
    if kind != "turntable":
        raise DeviceSpecError(f"unknown simulated stage {spec!r}; use sim:turntable or sim:linear")
    _, opts = parse_options(spec, rest, _WORLD_KEYS | _STAGE_KEYS, options)
    world = _world_for(opts)
    stage = world.stage
    if "time_scale" in opts:
        if not opts["time_scale"] >= 0:
            raise DeviceSpecError(f"{spec!r}: time_scale must be >= 0 (0 = instantaneous)")
        stage.time_scale = float(opts["time_scale"])
    if "step_error_deg" in opts:
        stage.step_error["A"] = float(opts["step_error_deg"])
    if "speed_deg_s" in opts or "accel_deg_s2" in opts:
        stage.set_dynamics("A", speed=opts.get("speed_deg_s"), accel=opts.get("accel_deg_s2"))
    return stage
