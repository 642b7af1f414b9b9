"""The board methods' solvers: Zhang's start and the bundle adjustment (``bundle``), and the point
methods (``tsai``, ``affine``, ``nonlinear``) on detected board points; and the command line's
model names turned into the solver's options. ``--model auto`` (the default) chooses the model
from the data (``calib/model_selection.py``) for every board method."""

from __future__ import annotations

from typing import Any

from rigcal.app.methods.options import MODEL_ALIASES, BoardOptions
from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration
from rigcal.calib.detect import Detection
from rigcal.calib.model_selection import AUTO, select_model
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.targets import Target
from rigcal.calib.trace import NULL_TRACE, Trace


def model_options(model: str, distortion: list[str] | tuple[str, ...] | None = None) -> tuple[str, dict[str, Any]]:
    """A ``--model`` (short alias, registered name or ``auto``) -> (model name, options).

    ``auto`` with ``distortion`` given is pinhole-opencv with those terms: terms named by hand
    are a choice made, as an explicit model is."""
    if model == AUTO:
        return (AUTO, {}) if distortion is None else ("pinhole-opencv", {"distortion": list(distortion)})
    if model in MODEL_ALIASES:
        name, opts = MODEL_ALIASES[model]
        opts = dict(opts)
    else:
        name, opts = model, {}
    if distortion is not None:
        opts["distortion"] = list(distortion)
    return name, opts


def calibration_options(options: BoardOptions) -> CalibrationOptions:
    """The solver's options of a board method's options."""
    name, opts = model_options(options.model, options.distortion)
    return CalibrationOptions(model=name, model_options=opts, fix=list(options.fix),
                              fix_aspect_ratio=options.fix_aspect_ratio, outliers=options.outliers)


def solve_boards(
    detections: dict[str, dict[str, Detection]],
    sizes: dict[str, tuple[int, int]],
    options: CalibrationOptions,
    *,
    trace: Trace = NULL_TRACE,
) -> Calibration:
    """The bundle adjustment of :func:`~rigcal.calib.rig_from_boards.calibrate_rig` with
    ``options``' model, or, for ``auto``, with the model the data support
    (:func:`~rigcal.calib.model_selection.select_model`; the record of the choice in
    ``extra["model_selection"]``)."""
    if options.model == AUTO:
        return select_model(detections, sizes, options, trace=trace)
    return calibrate_rig(detections, sizes, options, trace=trace)


def chosen_options(
    detections: dict[str, dict[str, Detection]],
    sizes: dict[str, tuple[int, int]],
    options: CalibrationOptions,
    *,
    trace: Trace = NULL_TRACE,
) -> tuple[CalibrationOptions, dict[str, Any] | None]:
    """For a solver that runs the bundle itself (``calib/stereo.py``): ``options`` with ``auto``
    replaced by the model the data support, and the record of that choice (None for a given model)."""
    if options.model != AUTO:
        return options, None
    cal = select_model(detections, sizes, options, trace=trace)
    s = cal.solve
    chosen = CalibrationOptions(model=s["model"], model_options=dict(s["model_options"]), fix=list(s["fix"]),
                                fix_aspect_ratio=options.fix_aspect_ratio, aspect_ratio=options.aspect_ratio,
                                outliers=options.outliers, outlier_k=options.outlier_k,
                                max_iterations=options.max_iterations)
    return chosen, cal.extra["model_selection"]


def calibrate_detections(
    detections: dict[str, dict[str, Detection]],
    sizes: dict[str, tuple[int, int]],
    options: CalibrationOptions,
    target: Target,
    *,
    trace: Trace = NULL_TRACE,
    source: str = "",
) -> Calibration:
    """Solve (:func:`solve_boards`), and record in the result what is needed to solve again."""
    cal = solve_boards(detections, sizes, options, trace=trace)
    cal.solve.update(target=None if target is None else target.to_dict(), input=source)
    return cal


def board_bundle(inp: MethodInput) -> Calibration:
    """Zhang's start, then the bundle adjustment of ``calib/bundle.py`` over every camera."""
    return calibrate_detections(inp.detections, inp.sizes, calibration_options(inp.options), inp.target,
                                trace=inp.trace, source=inp.source)


def point_method(inp: MethodInput) -> Calibration:
    """Tsai / affine / nonlinear on the first camera's detected views (board points as world points)."""
    from rigcal.calib.errors import DegenerateInputError
    from rigcal.calib.point_methods import calibrate_points

    method = inp.method
    cam = next(iter(inp.detections))
    views = [(d.p_board, d.q) for d in inp.detections[cam].values() if len(d) >= 6]
    if not views:
        raise DegenerateInputError(f"no view of {cam} has the 6 corners the {method} method needs")
    cal = calibrate_points(method, views, inp.sizes[cam], None, fix_center=inp.options.fix_center,
                           start=inp.options.start, focal_length=inp.options.focal_length, trace=inp.trace)
    cal.solve.update(target=inp.target.to_dict(), input=inp.source)
    return cal
