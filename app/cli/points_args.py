"""``rigcal calibrate --method tsai|affine|nonlinear --points FILE``: calibration from point files.

The options are those of the point methods' spec (``app/methods/options.py``); ``run_points(args)``
reads the points and the sensor, runs :func:`rigcal.calib.point_methods.calibrate_points`, writes calibration.yaml
(``--out``, default ./calibration.yaml) and, with ``--recording``, a rerun recording of every stage.
Heavy imports happen inside ``run_points`` so that ``--help`` stays instant.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _image_size(text: str | None) -> tuple[int, int] | None:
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


def run_points(args: argparse.Namespace) -> int:
    """Run the method of ``args.method`` on ``args.points``; returns the exit status (0)."""
    import dataclasses

    import numpy as np

    from rigcal.app.cli import emit
    from rigcal.calib.errors import InputError
    from rigcal.calib.io.calibration_yaml import write_calibration
    from rigcal.calib.io.points import read_points, read_sensor
    from rigcal.calib.point_methods import calibrate_points
    from rigcal.calib.trace import NULL_TRACE
    from rigcal.calib.tsai import Sensor

    if not getattr(args, "points", None):
        raise InputError(f"--method {args.method} needs --points FILE")
    pts = read_points(args.points, getattr(args, "points_format", None), unit=getattr(args, "points_unit", None))
    sensor = read_sensor(args.sensor) if getattr(args, "sensor", None) else Sensor()
    overrides = {k: getattr(args, a) for k, a in (("dx", "sensor_dx"), ("dy", "sensor_dy"), ("ncx", "ncx"),
                                                    ("nfx", "nfx")) if getattr(args, a, None) is not None}
    if overrides:
        sensor = dataclasses.replace(sensor, **overrides)
    size = _image_size(getattr(args, "image_size", None)) or sensor.image_size or pts.image_size
    rec_path = getattr(args, "recording", None)
    recording = None
    if rec_path:
        from rigcal.app.output.recording import Recording

        recording = Recording(rec_path)
    try:
        cal = calibrate_points(args.method, pts.views, size, sensor, fix_center=bool(args.fix_center),
                               trace=recording or NULL_TRACE)
        if recording is not None:
            recording.calibration(cal)
    finally:
        if recording is not None:
            recording.close()
    cal.solve.update(points=str(pts.source), points_format=pts.format)
    out = Path(getattr(args, "out", None) or "calibration.yaml")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_calibration(cal, out)
    cam = cal.cameras["cam0"]
    summary = {
        "ok": True, "method": cal.method, "calibration": str(out), "recording": rec_path,
        "model": cam.model.name, "intrinsics": cam.model.params_dict(), "sigma": cam.sigma,
        "rms_px": cal.residuals.rms_px, "views": cal.residuals.views, "points": cal.residuals.points,
    }
    for key in ("pinhole_equivalent", "limitation", "origin_moved", "conversion_max_px"):
        if key in cal.extra:
            summary[key] = cal.extra[key]
    if "opencv_conversion" in cal.extra:
        summary["conversion_max_px"] = cal.extra["opencv_conversion"]["max_diff_px"]
    vals = ", ".join(f"{k} {v:.6g}" for k, v in cam.model.params_dict().items())
    human = (f"{cal.method}: {cam.model.name} {vals}; RMS {cal.residuals.rms_px:.4f} px over "
             f"{cal.residuals.points} points in {cal.residuals.views} view(s)")
    if "limitation" in cal.extra:
        human += f"\nnote: {cal.extra['limitation']}"
    if any(cal.extra.get("origin_moved", [])):
        human += "\nnote: the world origin was moved out of view for Tsai's linear step (§10.2 conditions)"
    emit(args, {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in summary.items()},
         human + f"\nwrote {out}")
    return 0
