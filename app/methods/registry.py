"""The methods of ``rigcal calibrate --method NAME``: each a registered :class:`MethodSpec`.

A spec names its options dataclass, how the command line adds and reads its arguments, and its
solver as ``"module:function"`` taking a :class:`MethodInput` and returning a
:class:`~rigcal.calib.calibration.Calibration`. The solver is imported only when the method runs,
so that building the parser imports no solver. Every solver issue adds its entry here (and a demo
scenario in ``app/demos/scenarios.py``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigcal.app.methods import options as o

if TYPE_CHECKING:
    import argparse

    from rigcal.app.capture.detections import ImageViews
    from rigcal.calib.calibration import Calibration
    from rigcal.calib.detect import Detection
    from rigcal.calib.targets import Target
    from rigcal.calib.trace import Trace


@dataclass
class MethodInput:
    """What a method gets: its options (the spec's ``options`` type), the target (None for a
    self-matching method without one), the detections per camera and view
    (``detections[camera][view]``), image sizes (width, height) per camera, the trace to report
    its stages to, the session folder when the input is one, a description of the input, and the
    image files per camera and view (``images``) for methods that read images themselves; ``method``
    is set by :func:`run_method` (one solver serves several names). For a session with a stage,
    ``stage_si`` holds each counted view's commanded position in SI (view -> axis -> radians or
    metres) and ``axis_kinds`` each axis' kind (``rotary`` or ``linear``)."""

    options: Any
    target: Target | None
    detections: dict[str, dict[str, Detection]]
    sizes: dict[str, tuple[int, int]]
    trace: Trace
    session: Path | None = None
    source: str = ""
    images: ImageViews | None = None
    method: str = ""
    stage_si: dict[str, dict[str, float]] = field(default_factory=dict)
    axis_kinds: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class MethodSpec:
    """One ``--method``: its ``name``, one-line ``help``, ``solver`` (``"module:function"``), its
    ``options`` dataclass, ``add_arguments(parser)`` (shared by methods of one options type: the
    command line adds each once) and ``options_from_args(namespace) -> options``.
    ``point_files``: also runs on ``--points FILE``; ``self_matching``: finds its own matches in
    the images (no target detection beforehand)."""

    name: str
    help: str
    solver: str
    options: type
    add_arguments: Callable[[argparse.ArgumentParser], None]
    options_from_args: Callable[[argparse.Namespace], Any]
    point_files: bool = False
    self_matching: bool = False

    def default_options(self) -> Any:
        return self.options()


def _board(name: str, solver: str, help_text: str) -> MethodSpec:
    return MethodSpec(name, help_text, solver, o.BoardOptions, o.add_board_arguments, o.board_options_from_args)


def _points(name: str, help_text: str) -> MethodSpec:
    return MethodSpec(name, help_text, "rigcal.app.methods.board:point_method", o.PointOptions,
                      o.add_point_method_arguments, o.point_options_from_args, point_files=True)


def _generic(name: str, func: str, help_text: str) -> MethodSpec:
    return MethodSpec(name, help_text, f"rigcal.app.methods.generic:{func}", o.GenericOptions,
                      o.add_generic_arguments, o.generic_options_from_args)


#: the papers the methods implement, as their help names them
_JKS = "Jain, Kasturi & Schunck, Machine Vision 1995"
_RSL = "Ramalingam, Sturm & Lodha 2005"

METHODS: dict[str, MethodSpec] = {s.name: s for s in (
    _board("bundle", "rigcal.app.methods.board:board_bundle",
           "bundle adjustment of every camera and board pose (one camera or a rig; the default)"),
    _points("tsai", f"Tsai's method (Tsai 1987; {_JKS}, §10.2) (first camera)"),
    _points("affine", f"the affine method ({_JKS}, §10.3) (one view, no distortion)"),
    _points("nonlinear", f"the nonlinear method ({_JKS}, §10.4) (first camera)"),
    _generic("generic-central", "generic_central",
             f"generic central calibration, a ray per pixel ({_RSL}, §2) (several cameras: one virtual image)"),
    _generic("generic-noncentral", "generic_noncentral",
             f"generic non-central calibration, a line per pixel ({_RSL}, §3.1) (a rig: one camera, §5)"),
    _generic("generic-auto", "generic_auto",
             f"generic calibration, central or non-central by model selection ({_RSL}, §3.3)"),
    MethodSpec("selfcal", "stereo self-calibration from rigid motions (Horaud, Csurka & Demirdjian 2000) "
               "(no target geometry; a scene of several planes)", "rigcal.app.methods.selfcal:selfcal",
               o.SelfcalMethodOptions, o.add_selfcal_arguments, o.selfcal_options_from_args, self_matching=True),
    _board("stereo", "rigcal.app.methods.stereo:stereo",
           f"stereo pair ({_JKS}, §10.5): joint rig refinement, rectification, epipolar and length "
           "figures, the three approaches compared"),
    _board("handeye", "rigcal.app.methods.stereo:handeye",
           "stage to rig from a session's commanded positions: turntable axis or linear stage axes, with σ"),
)}


def method_spec(name: str) -> MethodSpec:
    """The spec of method ``name``; InputError listing the methods otherwise."""
    from rigcal.calib.errors import InputError

    if name not in METHODS:
        raise InputError(f"method {name!r} is unknown; use one of {', '.join(METHODS)}")
    return METHODS[name]


def add_method_arguments(p: argparse.ArgumentParser) -> None:
    """Every method's arguments, each options type's once, in registry order."""
    added: set[Callable[..., Any]] = set()
    for spec in METHODS.values():
        if spec.add_arguments not in added:
            added.add(spec.add_arguments)
            spec.add_arguments(p)


def run_method(name: str, inp: MethodInput) -> Calibration:
    """Import method ``name``'s solver and run it on ``inp``."""
    spec = method_spec(name)
    if inp.options is None:
        inp.options = spec.default_options()
    inp.method = name
    module, _, func = spec.solver.partition(":")
    return getattr(importlib.import_module(module), func)(inp)
