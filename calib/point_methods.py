"""Calibration from point correspondences by the methods of seed 000 §10.2–10.4, as a Calibration.

``calibrate_points("tsai" | "affine" | "nonlinear", views, image_size, sensor)`` runs Tsai's
method (per view, then a joint refinement with shared intrinsics), the affine method (one view of
non-coplanar points) or the nonlinear method (started from Tsai's result, or from the text's
initial conditions with ``start="initial-conditions"``) and returns the
:class:`rigcal.calib.calibration.Calibration` that calibration.yaml stores. Each method stores its
own model: Tsai results ``model: tsai`` with ``intrinsics: {f, kappa1, sx, cx, cy}``, nonlinear
results ``model: jks-nonlinear`` with ``{f, xp, yp, sx}``, ``distortion: {kappa1, kappa2, kappa3}``
and their σ; ``extra`` holds the sensor constants, the equivalent pinhole ``fx, fy``, Tsai's
OpenCV conversion with its largest projection difference, and what each method needs to report
(the affine method's limitation, the origin moves of §10.2, the nonlinear method's start).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .affine import calibrate_affine
from .calibration import Calibration, CameraResult, Residuals, ViewResult
from .errors import InputError
from .models.jks_nonlinear import JKSNonlinear
from .models.tsai import TsaiModel
from .nonlinear import NonlinearResult, calibrate_nonlinear, initial_from_tsai
from .trace import NULL_TRACE, Trace
from .tsai import Sensor, calibrate_views, check_correspondences, single_view_check

METHODS = ("tsai", "affine", "nonlinear")
#: where the nonlinear method starts: Tsai's result, or the text's initial conditions (§10.4)
NONLINEAR_STARTS = ("tsai", "initial-conditions")


def _image_size(image_size: tuple[int, int] | None, sensor: Sensor) -> tuple[int, int]:
    size = image_size if image_size is not None else sensor.image_size
    if size is None:
        raise InputError(
            "the image size is unknown: give it in SENSOR.yaml (image_size: [width, height]) or with "
            "the point file (calib1 states it)"
        )
    w, h = (int(v) for v in size)
    if w <= 0 or h <= 0:
        raise InputError(f"image size must be positive (width, height), got {size}")
    return w, h


def _views_out(Ts: list[np.ndarray], residuals: list[np.ndarray]) -> list[ViewResult]:
    out = []
    for i, (T, r) in enumerate(zip(Ts, residuals)):
        rms = float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) if len(r) else float("nan")
        out.append(ViewResult(f"{i:03d}", np.asarray(T, dtype=float), {"cam0": rms}, {"cam0": int(len(r))}))
    return out


def _floats(d: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in d.items()}


def tsai_extra(model: TsaiModel) -> dict[str, Any]:
    """The sensor constants, the equivalent pinhole fx, fy and the OpenCV conversion of a Tsai model."""
    conv = model.to_pinhole()
    K = model.K()
    pin = conv.model.params_dict()
    return {
        "sensor": _floats(model.options()),
        "pinhole_equivalent": {"fx": float(K[0, 0]), "fy": float(K[1, 1])},
        "opencv_conversion": {**_floats(pin), "max_diff_px": conv.max_diff_px, "rms_diff_px": conv.rms_diff_px},
    }


def calibrate_points(
    method: str,
    views: list[tuple[np.ndarray, np.ndarray]],
    image_size: tuple[int, int] | None,
    sensor: Sensor | None = None,
    *,
    fix_center: bool = False,
    start: str = "tsai",
    focal_length: float | None = None,
    trace: Trace = NULL_TRACE,
) -> Calibration:
    """Calibrate one camera from ``views`` [(p_world (N, 3) metres, q (N, 2) pixels)].

    ``method``: ``tsai`` (§10.2, coplanar or non-coplanar per view, joint refinement over views),
    ``affine`` (§10.3; exactly one view of non-coplanar points), ``nonlinear`` (§10.4 started from
    Tsai's result). ``image_size`` (w, h) or None to take it from ``sensor``; ``sensor`` the Tsai
    sensor constants (pixel units when None); ``fix_center`` holds the image centre at the
    sensor's nominal one. ``start`` (nonlinear only): ``tsai`` or ``initial-conditions`` (the text's:
    ω = φ = κ = 0, x_p = y_p = 0, κ1..κ3 = 0 and ``focal_length``, sensor unit, as f). Raises
    InputError / DegenerateInputError on unusable input.
    """
    if method not in METHODS:
        raise InputError(f"unknown point method {method!r}; use one of {', '.join(METHODS)}")
    if start not in NONLINEAR_STARTS:
        raise InputError(f"--start {start}: use one of {', '.join(NONLINEAR_STARTS)}")
    if method != "nonlinear" and start != "tsai":
        raise InputError(f"--start {start} goes with --method nonlinear; {method} has one start")
    sensor = sensor or Sensor()
    size = _image_size(image_size, sensor)
    if not views:
        raise InputError("no point correspondences given")
    checked = [check_correspondences(p, q, f"view {i}") for i, (p, q) in enumerate(views)]
    npts = sum(len(p) for p, _ in checked)
    solve: dict[str, Any] = {"points_method": method, "fix_center": bool(fix_center), "image_size": list(size)}
    trace.stage(f"{method}/begin", views=len(checked), points=npts)

    if method == "affine":
        if len(checked) != 1:
            raise InputError(
                f"the affine method calibrates one camera pose; got {len(checked)} views. Give one view, or "
                "use --method tsai or nonlinear for several"
            )
        r = calibrate_affine(*checked[0], size, sensor, trace=trace)
        cam = CameraResult(r.model, np.eye(4), {}, r.rms_px)
        extra = {
            "limitation": r.limitation,
            "skew_px": r.skew,
            "skew_effect_px": r.skew_effect_px,
            "S": r.S,
            "t": r.t,
            "f_nominal": r.f,
            "P": r.P,
        }
        return Calibration("affine", {"cam0": cam}, Residuals(r.rms_px, 1, npts, 0),
                           _views_out([r.T_cam_world], [r.residuals]), solve=solve, extra=extra)

    if method == "nonlinear" and start == "initial-conditions":
        nl = calibrate_nonlinear(checked, size, sensor, focal_length=focal_length, fix_center=fix_center, trace=trace)
        return _nonlinear_calibration(nl, checked, npts, solve, {"start": start, "focal_length": focal_length})

    tr = calibrate_views(checked, size, sensor, fix_center=fix_center, trace=trace)
    moved = [bool(v.origin_moved) for v in tr.per_view]
    if tr.bundle is not None:
        res = tr.bundle.residuals
    else:
        res = [tr.per_view[0].residuals]
    if method == "tsai":
        sigma = {k: v for k, v in tr.sigma.items() if k in tr.model.param_names}
        cam = CameraResult(tr.model, np.eye(4), sigma, tr.rms_px)
        extra = tsai_extra(tr.model)
        extra["origin_moved"] = moved
        extra["coplanar_views"] = [bool(v.coplanar) for v in tr.per_view]
        return Calibration("tsai", {"cam0": cam}, Residuals(tr.rms_px, len(checked), npts, 0),
                           _views_out(tr.T_cam_world, res), solve=solve, extra=extra,
                           checks=[single_view_check(tr, fix_center)])

    nl = calibrate_nonlinear(checked, size, sensor, start=initial_from_tsai(tr.model, tr.T_cam_world, sensor),
                             fix_center=fix_center, trace=trace)
    return _nonlinear_calibration(nl, checked, npts, solve, {
        "start": "tsai", "tsai_start": tsai_extra(tr.model) | {"model": tr.model.params_dict()}})


def _nonlinear_calibration(nl: NonlinearResult, checked: list[tuple[np.ndarray, np.ndarray]], npts: int,
                           solve: dict[str, Any], start: dict[str, Any]) -> Calibration:
    """The Calibration of a §10.4 result: its own model with σ, residuals through that model (px)."""
    cam = CameraResult(nl.model, np.eye(4), dict(nl.sigma), nl.reprojection_rms_px)
    rep = [nl.model.project(p @ T[:3, :3].T + T[:3, 3]) - q for (p, q), T in zip(checked, nl.T_cam_world)]
    extra = {
        **start,
        "corrected_plane_rms_px": nl.rms_px,
        "iterations": int(nl.iterations),
        "free": list(nl.free),
        "pinhole_equivalent": {k: float(v) for k, v in nl.model.equivalents()["pinhole"].items()},
        "model_coverage": model_coverage(nl.model),
    }
    if nl.covariance is not None:  # the intrinsics' block, named as the verdict reads it (cam/param)
        extra["covariance"] = {"names": [f"cam0/{n}" for n in nl.free], "matrix": nl.covariance}
    return Calibration("nonlinear", {"cam0": cam}, Residuals(nl.reprojection_rms_px, len(checked), npts, 0),
                       _views_out(nl.T_cam_world, rep), solve=solve, extra=extra)


def model_coverage(model: JKSNonlinear, grid: int = 41) -> float:
    """The fraction of a ``grid`` x ``grid`` pixel lattice over the image inside the polynomial's first
    fold, where the §10.4 model is a camera (outside it κ2, κ3 extrapolate beyond the data)."""
    w, h = model.image_size
    uu, vv = np.meshgrid(np.linspace(0.0, w - 1.0, grid), np.linspace(0.0, h - 1.0, grid))
    _, d = model.unproject(np.stack([uu.ravel(), vv.ravel()], axis=1))
    return float(np.mean(np.all(np.isfinite(d), axis=1)))
