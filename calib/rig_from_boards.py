"""Calibrate one camera or a rigid rig from board detections: start, bundle adjust, report.

Per camera: Zhang's closed form (``calib/init.py``) for the linear intrinsics and, from the same
homographies, a pose per planar view (all views in one batched computation; other views and
other starts through the model's back-projection), then a bundle adjustment of that camera
alone. For a rig: camera-to-rig transforms from the views both cameras saw, then one joint
bundle adjustment of every camera, every rig transform and every board pose (not calibrations
glued together).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .bundle import BoardObservation, BundleResult, bundle_adjust
from .calibration import Calibration, CameraResult, Outlier, Residuals, ViewResult
from .errors import DegenerateInputError, InputError
from .geometry import invert_T
from .init import (
    homographies,
    intrinsics_from_homographies,
    mean_transform,
    pose_from_rays,
    poses_from_homographies,
    scan_focal_length,
)
from .models.base import CameraModel, model_class
from .models.pinhole import PinholeOpenCV
from .trace import NULL_TRACE, Trace
from .verdict import VerdictCheck
from .wide_init import WIDE_MODELS, WideStart, wide_start

MIN_VIEWS = 3
MIN_CORNERS = 6
#: a rig's per-camera bundles are only the joint bundle's start: they stop once an iteration
#: lowers the cost by less than this fraction, without σ (the joint bundle then iterates to
#: rounding from there and reaches the same optimum; the last digits of each start cost as many
#: iterations as the first ones)
RIG_START_FTOL = 1e-10


class DetectionLike(Protocol):
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray


@dataclass
class CalibrationOptions:
    """What to solve for.

    ``model``: a registered model name; ``model_options``: its structural options (for
    pinhole-opencv ``{"distortion": ["k1", "k2", "p1", "p2", "k3"]}``); ``fix``: parameters held
    at their start value; ``fix_aspect_ratio``: fx/fy held at ``aspect_ratio`` (OpenCV's
    CALIB_FIX_ASPECT_RATIO, whose ratio is 1 unless a camera matrix is given);
    ``outliers``: ``reject`` (default) or ``keep`` (plain least squares as OpenCV);
    ``outlier_k``: rejection threshold in robust standard deviations of the residual norm.
    """

    model: str = "pinhole-opencv"
    model_options: dict[str, Any] = field(default_factory=dict)
    fix: Sequence[str] = ()
    fix_aspect_ratio: bool = False
    aspect_ratio: float = 1.0
    outliers: str = "reject"
    outlier_k: float = 4.0
    max_iterations: int = 200

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "model_options": dict(self.model_options),
            "fix": list(self.fix),
            "fix_aspect_ratio": self.fix_aspect_ratio,
            "aspect_ratio": self.aspect_ratio,
            "outliers": self.outliers,
            "outlier_k": self.outlier_k,
        }


def _usable(dets: Mapping[Any, DetectionLike]) -> dict[Any, DetectionLike]:
    return {v: d for v, d in dets.items() if d is not None and len(d.ids) >= MIN_CORNERS}


@dataclass
class PlanarHomographies:
    """Zhang's homographies of the planar views among a camera's detections.

    ``index`` (V,) the positions of the planar views in the detection list (views whose board
    points share one z); ``H`` (V, 3, 3) their homographies, board (x, y) -> pixels
    (:func:`~rigcal.calib.init.homographies`); ``z`` (V,) that common z (metres).
    """

    index: np.ndarray
    H: np.ndarray
    z: np.ndarray


def planar_homographies(dets: Sequence[DetectionLike]) -> PlanarHomographies:
    """The homographies of every planar view of ``dets``, all at once (3-D targets are skipped)."""
    idx = [i for i, d in enumerate(dets) if d.p_board[:, 2].max() == d.p_board[:, 2].min()]
    H = homographies([dets[i].p_board[:, :2] for i in idx], [dets[i].q for i in idx])
    z = np.array([float(dets[i].p_board[0, 2]) for i in idx])
    return PlanarHomographies(np.array(idx, dtype=int), H, z)


def initial_model(
    name: str,
    options: Mapping[str, Any],
    image_size: tuple[int, int],
    dets: Sequence[DetectionLike],
    planar: PlanarHomographies | None = None,
) -> CameraModel:
    """A model of kind ``name`` started from Zhang's closed form, distortion zero.

    ``planar``: the views' homographies when already computed (:func:`planar_homographies`).
    Fisheye models (``kannala-brandt``) start from a scan of the focal length instead
    (:func:`~rigcal.calib.init.scan_focal_length`): the homographies of strongly distorted corners
    are not a pinhole's, so Zhang's form is biased there or fails.
    """
    cls = model_class(name)
    if name == "kannala-brandt":
        values = {n: 0.0 for n in cls.example().param_names}
        values.update(fx=1.0, fy=1.0, cx=(image_size[0] - 1) / 2.0, cy=(image_size[1] - 1) / 2.0)
        return scan_focal_length(cls.from_values(image_size, values, **dict(options)), list(dets))
    # Zhang's start needs planar views; 3-D targets start from the planar ones
    planar = planar if planar is not None else planar_homographies(dets)
    if planar.index.size < 2:
        raise DegenerateInputError(
            f"{planar.index.size} planar views usable to start the intrinsics; capture at least {MIN_VIEWS}"
        )
    K = intrinsics_from_homographies(planar.H, image_size)
    names = cls.example().param_names
    if "distortion" in options:  # the model's structural options name its terms
        names = ("fx", "fy", "cx", "cy", *options["distortion"])
    values = {n: 0.0 for n in names}
    values.update(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])
    return cls.from_values(image_size, values, **dict(options))


def initial_poses(
    model: CameraModel, dets: Sequence[DetectionLike], planar: PlanarHomographies | None = None
) -> list[np.ndarray]:
    """T_cam_board (4, 4) of every view of ``dets`` at ``model``, the start of the bundle.

    When ``model`` is a pinhole without distortion (Zhang's start), the planar views are posed
    from their homographies and K in closed form, all at once
    (:func:`~rigcal.calib.init.poses_from_homographies`, Zhang 2000 §3.1), reusing ``planar``
    when given; every other view, and every view of any other model, is posed through the
    model's back-projection (:func:`~rigcal.calib.init.pose_from_rays`).
    """
    poses: list[np.ndarray | None] = [None] * len(dets)
    if isinstance(model, PinholeOpenCV) and not np.any(model.params[4:]):
        planar = planar if planar is not None else planar_homographies(dets)
        if planar.index.size:
            T = poses_from_homographies(planar.H, model.K(), planar.z)
            for k, i in enumerate(planar.index):
                poses[i] = T[k]
    return [T if T is not None else pose_from_rays(model, d.q, d.p_board) for T, d in zip(poses, dets)]


def _free_and_ties(model: CameraModel, options: CalibrationOptions) -> tuple[list[str], dict]:
    names = list(model.param_names)
    for n in options.fix:
        if n not in names:
            raise InputError(f"cannot fix {n!r}: {model.name} has {', '.join(names)}")
    free = [n for n in names if n not in options.fix]
    ties = {}
    if options.fix_aspect_ratio:
        ties["fy"] = ("fx", 1.0 / options.aspect_ratio)
    return free, ties


def calibrate_rig(
    detections: Mapping[str, Mapping[Any, DetectionLike]],
    image_sizes: Mapping[str, tuple[int, int]],
    options: CalibrationOptions | None = None,
    *,
    trace: Trace = NULL_TRACE,
) -> Calibration:
    """Calibrate the cameras of ``detections[camera][view]`` (first camera = rig frame).

    Views are keys shared between cameras (a name or index); a missing or too small detection
    is skipped. Raises DegenerateInputError with what to capture when there is too little.
    """
    options = options or CalibrationOptions()
    cams = list(detections)
    if not cams:
        raise InputError("no cameras to calibrate")
    usable = {c: _usable(detections[c]) for c in cams}
    for c in cams:
        if len(usable[c]) < MIN_VIEWS:
            raise DegenerateInputError(
                f"camera {c}: {len(usable[c])} usable views (board found with ≥ {MIN_CORNERS} corners); "
                f"at least {MIN_VIEWS} are needed — capture more views with the board at different tilts"
            )
    # wide-angle models start without homographies; a view that cannot be started is left out
    # and named (cal.extra["skipped_views"]), never fatal to the run
    wide: dict[str, WideStart] = {}
    skipped: list[dict[str, str]] = []
    if options.model in WIDE_MODELS:
        for c in cams:
            skipped += [{"camera": c, "view": str(v), "reason": f"{len(d.ids)} corners, fewer than {MIN_CORNERS}"}
                        for v, d in detections[c].items() if d is not None and 0 < len(d.ids) < MIN_CORNERS]
            wide[c] = wide_start(options.model, options.model_options, image_sizes[c], usable[c], options.fix)
            skipped += [{"camera": c, "view": str(v), "reason": why} for v, why in wide[c].skipped.items()]
            usable[c] = {v: d for v, d in usable[c].items() if v in wide[c].poses}
            if len(usable[c]) < MIN_VIEWS:
                raise DegenerateInputError(
                    f"camera {c}: {len(usable[c])} views could be started, at least {MIN_VIEWS} are needed "
                    f"(left out: {'; '.join(f'view {k}: {why}' for k, why in wide[c].skipped.items())}) — "
                    "capture more views with most of the board's corners found"
                )
    view_keys = sorted({v for c in cams for v in usable[c]}, key=lambda k: (str(type(k)), k))
    index = {v: i for i, v in enumerate(view_keys)}

    # 1. each camera alone
    mono: dict[str, BundleResult] = {}
    for ci, c in enumerate(cams):
        trace.progress(ci, len(cams) + 1, f"calibrating {c}")
        dets = usable[c]
        det_list = list(dets.values())
        planar = None if c in wide else planar_homographies(det_list)
        m0 = wide[c].model if c in wide else initial_model(
            options.model, options.model_options, image_sizes[c], det_list, planar)
        if options.fix_aspect_ratio:
            names = list(m0.param_names)
            p = m0.params.copy()
            p[names.index("fy")] = p[names.index("fx")] / options.aspect_ratio
            m0 = m0.with_params(p)
        poses = ({index[v]: wide[c].poses[v] for v in dets} if c in wide
                 else dict(zip((index[v] for v in dets), initial_poses(m0, det_list, planar))))
        obs = [BoardObservation(c, index[v], d.ids, d.q, d.p_board) for v, d in dets.items()]
        trace.stage(f"init/{c}", camera=c, params=m0.params_dict())
        free, ties = _free_and_ties(m0, options)
        start_only = len(cams) > 1
        mono[c] = bundle_adjust(
            {c: m0}, {c: np.eye(4)}, poses, obs, free={c: free}, ties={c: ties},
            outliers=options.outliers, outlier_k=options.outlier_k,
            max_iterations=options.max_iterations, trace=trace,
            **({"ftol": RIG_START_FTOL, "covariance": False} if start_only else {}),
        )
        trace.stage(f"mono/{c}", camera=c, params=mono[c].models[c].params_dict(), rms_px=mono[c].rms_px[c])
        # a view the outlier rejection left with too few corners is left out of the rig too
        usable[c] = {v: d for v, d in dets.items() if index[v] not in mono[c].skipped_views}

    if len(cams) == 1:
        result = mono[cams[0]]
    else:
        # 2. rig transforms from the views the reference camera shares with each other camera
        ref = cams[0]
        T_rig_cam = {ref: np.eye(4)}
        for c in cams[1:]:
            common = [index[v] for v in usable[c] if v in usable[ref]]
            if len(common) < 1:
                raise DegenerateInputError(
                    f"no view is seen by both {ref} and {c}; capture views where both see the board"
                )
            T_rig_cam[c] = mean_transform(
                [mono[ref].T_rig_board[i] @ invert_T(mono[c].T_rig_board[i]) for i in common]
            )
        T_rig_board = {}
        for v in view_keys:
            i = index[v]
            if i in mono[ref].T_rig_board:
                T_rig_board[i] = mono[ref].T_rig_board[i]
            elif any(i in mono[c].T_rig_board for c in cams[1:]):
                c = next(c for c in cams[1:] if i in mono[c].T_rig_board)
                T_rig_board[i] = T_rig_cam[c] @ mono[c].T_rig_board[i]
        models = {c: mono[c].models[c] for c in cams}
        obs = [
            BoardObservation(c, index[v], d.ids, d.q, d.p_board)
            for c in cams for v, d in usable[c].items()
        ]
        free, ties = {}, {}
        for c in cams:
            free[c], ties[c] = _free_and_ties(models[c], options)
        trace.progress(len(cams), len(cams) + 1, "joint refinement of the rig")
        result = bundle_adjust(
            models, T_rig_cam, T_rig_board, obs, free=free, ties=ties,
            outliers=options.outliers, outlier_k=options.outlier_k,
            max_iterations=options.max_iterations, trace=trace,
        )
    trace.progress(1, 1, "done")
    cal = _to_calibration(result, cams, view_keys, options)
    for c in cams:
        skipped += [{"camera": c, "view": str(view_keys[i]), "reason": why} for i, why in mono[c].skipped_views.items()]
    skipped += [{"camera": ", ".join(cams), "view": str(view_keys[i]), "reason": why}
                for i, why in result.skipped_views.items() if len(cams) > 1]
    if skipped:
        cal.extra["skipped_views"] = skipped
    if options.model in WIDE_MODELS:
        cal.checks.extend(convergence_checks(result, cams))
    return cal


#: a wide-angle bundle that ends above this RMS (px) has not found the lens: detectors leave
#: 0.05–0.5 px on corners they find, so a fit this far above that is a wrong start or a wrong
#: model's range, not noise
CONVERGENCE_RMS_LIMIT_PX = 1.0


def convergence_checks(result: BundleResult, cams: list[str]) -> list[VerdictCheck]:
    """One ``convergence`` check per camera: failed when the bundle stopped without converging
    (iteration limit) or ended above :data:`CONVERGENCE_RMS_LIMIT_PX`."""
    checks = []
    for c in cams:
        rms = float(result.rms_px[c])
        if not result.lsq.converged:
            detail = (f"the bundle did not converge: {result.lsq.message} after {result.lsq.iterations} "
                      f"iterations (RMS {rms:.3g} px)")
        elif not rms <= CONVERGENCE_RMS_LIMIT_PX:
            detail = (f"the bundle did not converge to the lens: it ended at RMS {rms:.3g} px, far above a "
                      f"detector's noise (limit {CONVERGENCE_RMS_LIMIT_PX:g} px)")
        else:
            detail = f"the bundle converged ({result.lsq.message}) at RMS {rms:.3g} px"
        passed = bool(result.lsq.converged and rms <= CONVERGENCE_RMS_LIMIT_PX)
        checks.append(VerdictCheck(
            name="convergence", value=rms, limit=CONVERGENCE_RMS_LIMIT_PX, unit="px", passed=passed,
            detail=detail, camera=c,
            action="" if passed else (
                "capture views whose corners all lie inside the lens's image circle with most of the board "
                "found, check the target description, or try another wide model (--model omnidir, "
                "double-sphere, eucm)"),
        ))
    return checks


def _to_calibration(
    result: BundleResult, cams: list[str], view_keys: list[Any], options: CalibrationOptions
) -> Calibration:
    cameras = {
        c: CameraResult(
            model=result.models[c], T_rig_cam=result.T_rig_cam[c], sigma=result.sigma[c], rms_px=result.rms_px[c]
        )
        for c in cams
    }
    rms_of: dict[int, dict[str, float]] = {}
    pts_of: dict[int, dict[str, int]] = {}
    for (c, vi), r in result.view_rms_px.items():
        rms_of.setdefault(vi, {})[c] = r
    for (c, vi), n in result.view_points.items():
        pts_of.setdefault(vi, {})[c] = n
    views = []
    for i, v in enumerate(view_keys):
        if i not in result.T_rig_board:
            continue
        rms, pts = rms_of.get(i, {}), pts_of.get(i, {})
        views.append(ViewResult(name=str(v), T_rig_board=result.T_rig_board[i], rms_px=rms, points=pts))
    npts = int(sum(m.sum() for m in result.inlier_masks))
    outliers = [Outlier(view=str(view_keys[v]), camera=c, corner_id=i, residual_px=e) for c, v, i, e in result.outliers]
    return Calibration(
        method="bundle" if len(cams) == 1 else "stereo" if len(cams) == 2 else "rig",
        cameras=cameras,
        residuals=Residuals(rms_px=result.rms_total_px, views=len(views), points=npts, outliers=len(outliers)),
        views=views,
        outliers=outliers,
        solve=options.to_dict(),
        extra={
            "iterations": result.lsq.iterations,
            "rounds": result.rounds,
            # σ of each camera's T_cam_rig as (rx, ry, rz [rad], tx, ty, tz [m])
            "sigma_rig": {c: [float(v) for v in s] for c, s in result.sigma_rig.items()},
            "covariance": _covariance_block(result, cams, options),
        },
    )


def _covariance_block(result: BundleResult, cams: list[str], options: CalibrationOptions) -> dict[str, Any]:
    """The bundle's covariance of the free intrinsics and rig transforms, with a name per row:
    ``cam/param`` (the bundle's column order: each camera's free parameters, tied ones left
    out) then ``cam/rig/rx`` … ``cam/rig/tz`` of each estimated ``T_cam_rig`` (rad, m)."""
    names = [f"{c}/{n}" for c in cams for n in result.sigma[c]
             if not (options.fix_aspect_ratio and n == "fy")]
    names += [f"{c}/rig/{n}" for c in result.sigma_rig for n in ("rx", "ry", "rz", "tx", "ty", "tz")]
    cov = result.lsq.covariance
    if cov is None or cov.shape != (len(names), len(names)):
        return {}
    return {"names": names, "matrix": np.array(cov, dtype=float)}
