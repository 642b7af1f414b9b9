"""``rigcal calibrate --method tsai|affine|nonlinear --points FILE``: calibration from point files.

The options are those of the point methods' spec (``app/methods/options.py``); ``run_points(args)``
turns the arguments into the calibrate service's options (``PointsInput``), which reads the points
and the sensor, runs the method, writes calibration.yaml (``--out``, default ./calibration.yaml)
and, with ``--recording``, a rerun recording of every stage.
Heavy imports happen inside ``run_points`` so that ``--help`` stays instant.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rigcal.app.services.calibrate import PointsInput


def parse_image_size(text: str | None) -> tuple[int, int] | None:
    from rigcal.calib.errors import InputError

    if not text:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--image-size must be WIDTHxHEIGHT, e.g. 640x480; got {text!r}") from None
    if w <= 0 or h <= 0:
        raise InputError(f"--image-size must be positive, got {text!r}")
    return w, h


def points_input(args: argparse.Namespace) -> PointsInput:
    """The calibrate service's point-file input of the command line's arguments."""
    from rigcal.app.services.calibrate import PointsInput

    overrides = {k: getattr(args, a) for k, a in (("dx", "sensor_dx"), ("dy", "sensor_dy"), ("ncx", "ncx"),
                                                    ("nfx", "nfx")) if getattr(args, a, None) is not None}
    return PointsInput(path=args.points, format=getattr(args, "points_format", None),
                       unit=getattr(args, "points_unit", None), sensor=getattr(args, "sensor", None),
                       sensor_overrides=overrides, image_size=parse_image_size(getattr(args, "image_size", None)))


def run_points(args: argparse.Namespace) -> int:
    """Run the method of ``args.method`` on ``args.points`` through the calibrate service; returns
    the exit status (0)."""
    import numpy as np

    from rigcal.app.cli import emit
    from rigcal.app.cli.calibrate import verdict_options
    from rigcal.app.methods.registry import method_spec
    from rigcal.app.services.calibrate import CalibrateOptions, calibrate_session
    from rigcal.calib.errors import InputError

    if not getattr(args, "points", None):
        raise InputError(f"--method {args.method} needs --points FILE")
    spec = method_spec(args.method)
    result = calibrate_session(CalibrateOptions(
        input="", method=spec.name, method_options=spec.options_from_args(args), points=points_input(args),
        out=Path(args.out) if getattr(args, "out", None) else None,
        recording=Path(args.recording) if getattr(args, "recording", None) else None,
        verdict=verdict_options(args)))
    out = result.files["calibration"]
    rec = result.files.get("recording")
    summary = {**result.summary, "calibration": str(out), "recording": None if rec is None else str(rec)}
    passed = bool(summary.get("ok"))
    emit(args, {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in summary.items()},
         result.text + f"\nwrote {out}" + ("" if passed else " (marked verdict: fail)"))
    return 0 if passed else 1
