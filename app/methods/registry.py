"""The methods of ``rigcal calibrate --method NAME``: each turns detections into a Calibration.

A method is ``module:function`` taking a :class:`MethodInput` and returning a
:class:`~rigcal.calib.calibration.Calibration`; it is imported only when chosen. Every solver
issue adds its entry here (and a demo scenario in ``app/demos/scenarios.py``).
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rigcal.calib.calibration import Calibration
from rigcal.calib.trace import Trace


@dataclass
class MethodInput:
    """What a method gets: the parsed arguments, the target, the detections per camera and view
    (``detections[camera][view]``, each with ``ids``, ``q``, ``p_board``), image sizes per camera,
    the session folder when the input is one, and the trace to report its stages to."""

    args: argparse.Namespace
    target: Any
    detections: dict[str, dict[str, Any]]
    sizes: dict[str, tuple[int, int]]
    trace: Trace
    session: Path | None = None
    source: str = ""


#: name -> ("module:function", one-line help)
METHODS: dict[str, tuple[str, str]] = {
    "bundle": ("rigcal.app.methods.registry:board_bundle",
               "bundle adjustment of every camera and board pose (one camera or a rig; the default)"),
    "tsai": ("rigcal.app.methods.registry:point_method", "Tsai's method, seed 000 §10.2 (first camera)"),
    "affine": ("rigcal.app.methods.registry:point_method",
               "the affine method, seed 000 §10.3 (one view, no distortion)"),
    "nonlinear": ("rigcal.app.methods.registry:point_method", "the nonlinear method, seed 000 §10.4 (first camera)"),
    "generic-central": ("rigcal.app.methods.generic:generic_central",
                        "generic central calibration, a ray per pixel, seed 002 §2 (first camera)"),
    "generic-noncentral": ("rigcal.app.methods.generic:generic_noncentral",
                           "generic non-central calibration, a line per pixel, seed 002 §3.1 (first camera)"),
    "generic-auto": ("rigcal.app.methods.generic:generic_auto",
                     "generic calibration, central or non-central by model selection, seed 002 §3.3"),
    "selfcal": ("rigcal.app.methods.selfcal:selfcal",
                "stereo self-calibration from rigid motions, seed 001 (no target geometry; a scene of several planes)"),
    "stereo": ("rigcal.app.methods.stereo:stereo",
               "stereo pair, seed 000 §10.5: joint rig refinement, rectification, epipolar and length figures, "
               "the three approaches compared"),
    "handeye": ("rigcal.app.methods.stereo:handeye",
                "stage to rig from a session's commanded positions: turntable axis or linear stage axes, with σ"),
}

#: methods that also run on point-correspondence files (``--points FILE``)
POINT_FILE_METHODS = ("tsai", "affine", "nonlinear")

#: methods that find their own matches in the images (no target detection beforehand)
SELF_MATCHING_METHODS = ("selfcal",)


def run_method(name: str, inp: MethodInput) -> Calibration:
    module, _, func = METHODS[name][0].partition(":")
    return getattr(importlib.import_module(module), func)(inp)


def board_bundle(inp: MethodInput) -> Calibration:
    """Zhang's start, then the bundle adjustment of ``calib/bundle.py`` over every camera."""
    from rigcal.app.services.inputs import calibrate_detections, model_options
    from rigcal.calib.calibrate import CalibrationOptions

    a = inp.args
    name, opts = model_options(a.model, a.distortion.split(",") if a.distortion else None)
    options = CalibrationOptions(model=name, model_options=opts, fix=[f for f in a.fix.split(",") if f],
                                 fix_aspect_ratio=a.fix_aspect_ratio, outliers=a.outliers)
    return calibrate_detections(inp.detections, inp.sizes, options, inp.target, trace=inp.trace, source=inp.source)


def point_method(inp: MethodInput) -> Calibration:
    """Tsai / affine / nonlinear on the first camera's detected views (board points as world points)."""
    from rigcal.calib.errors import DegenerateInputError
    from rigcal.calib.point_methods import calibrate_points

    a = inp.args
    cam = next(iter(inp.detections))
    views = [(d.p_board, d.q) for d in inp.detections[cam].values() if len(d) >= 6]
    if not views:
        raise DegenerateInputError(f"no view of {cam} has the 6 corners the {a.method} method needs")
    cal = calibrate_points(a.method, views, inp.sizes[cam], None, fix_center=a.fix_center, trace=inp.trace)
    cal.solve.update(target=inp.target.to_dict(), input=inp.source)
    return cal
