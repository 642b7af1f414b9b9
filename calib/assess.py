"""The verdict of a calibration: the checks every result gets, joined with its method's own.

:func:`assess_calibration` computes, from the solution and the observations it was solved from:

- ``fit`` (per camera): the reprojection RMS against what the detector's own noise allows. The
  noise σ per pixel coordinate is estimated from the detections alone (``calib/noise.py``); a
  model that fits leaves an RMS of the residual norm near ``√2 σ``. The limit
  (:attr:`AssessOptions.fit_ratio_limit` × ``√2 σ``) leaves room for what real boards add that
  the noise estimate cannot see (print and flatness errors correlated over neighbouring
  corners: 1.4–1.5 × on the real stereo chessboard set), and is far below a model that cannot
  fit the lens (a pinhole on a fisheye: 20 × and more).
- ``view_fit`` (per camera): the worst view's RMS against the same yardstick ×
  :attr:`AssessOptions.view_ratio_limit`; names the views to drop or recapture.
- ``coverage`` (per camera): every one of the nine image regions (3 × 3) holds corners; where
  none was seen the projection is an extrapolation that no σ vouches for (a lean model supported
  by the centre alone can be pixels off at the edges with a small σ).
- ``uncertainty`` (per camera): the projection σ over the whole image of a point at the
  working distance (the median board distance), propagated from the bundle's covariance of the
  intrinsics with the board poses marginalised, after the rotation that any use of the camera
  absorbs (``calib/uncertainty.py``, mode ``camera``, as mrcal); for the other cameras of a rig
  also mode ``rig`` (intrinsics and camera-to-rig transform). A lean model's σ is over-optimistic
  where no corner constrains it (it cannot contain its own bias there), so, as mrcal argues, the
  σ is also taken from a model rich enough to hold the lens: the family's richest
  (:func:`richest_model`: OpenCV's five terms for a pinhole, every Kannala–Brandt or unified-model
  term free) refitted on the same corners (:func:`uncertainty_reference`), at the rays the
  calibrated model assigns to the pixels; the check takes the larger of the two σ at each pixel
  and states both. The worst value and the value at the image corners against
  :attr:`AssessOptions.uncertainty_limit_px`; the action names the image regions where no corner
  was seen. :func:`verdict_sigma` gives the map it judged again (its grid and distance are kept
  in ``extra["uncertainty_map"]``), for the report and the recording to show that σ.
- ``identifiability`` (per camera): a term whose σ exceeds its value or that is correlated
  beyond 0.99 with another (``calib/identifiability.py``).
- ``cross_validation`` (per camera): the two halves of the views the full fit kept (a view it
  left out stays out of both) calibrated apart
  (:attr:`refit`) and their projection difference over the whole image, against the difference
  their own covariances predict: the worst ``|Δq| / σ_Δ`` must stay below
  ``sqrt(χ²_P(1 − α))`` — the bound for every pixel at once, since ``Δq = J (δ_A − δ_B)`` with
  P parameters — so a fail at false-alarm rate α says the halves disagree more than their noise
  explains: what the model leaves out depends on where the board was.

A check that cannot be computed is failed with its reason (never silently passed), except
cross-validation for a method without a refit, which is advisory.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import chdtri

from .calibration import Calibration
from .compare import PixelGrid, focus_mask, projection_difference, scene_points
from .errors import RigcalError
from .identifiability import CORRELATION_LIMIT, SIGMA_RATIO_LIMIT, unsupported_terms
from .image_circle import inside_image_circle
from .models.base import CameraModel, model_class
from .models.pinhole import OPENCV_TERMS, PinholeOpenCV
from .noise import detector_noise
from .uncertainty import (
    ParameterCovariance,
    ProjectionUncertainty,
    camera_covariance,
    covariance_block,
    intrinsics_jacobian,
    projection_uncertainty,
)
from .validate import split_views
from .verdict import Verdict, VerdictCheck

#: a camera's detections: view -> an object with ``ids`` (N,), ``q`` (N, 2) px, ``p_board`` (N, 3) m
Detections = Mapping[str, Mapping[Any, Any]]
#: calibrate a subset of the views with the same method and options (the cross-validation's halves)
Refit = Callable[[Detections], Calibration]


@dataclass(frozen=True)
class AssessOptions:
    """The limits of the checks.

    ``uncertainty_limit_px``: the largest projection σ allowed anywhere in the image (px);
    ``fit_ratio_limit``: the largest RMS over what the detector noise gives (``√2 σ``);
    ``view_ratio_limit``: the same for the worst single view; ``cross_validation_alpha``: the
    false-alarm rate of the split-halves test; ``grid_step_px``: the pixel grid the maps are
    sampled on; ``distance_m``: the working distance (None: the median board distance).
    """

    uncertainty_limit_px: float = 0.5
    fit_ratio_limit: float = 2.0
    view_ratio_limit: float = 3.0
    cross_validation: bool = True
    cross_validation_alpha: float = 1e-3
    grid_step_px: float = 24.0
    distance_m: float | None = None


#: the names of the nine image regions, row by row
REGION_NAMES = (("top-left", "top", "top-right"), ("left", "centre", "right"),
                ("bottom-left", "bottom", "bottom-right"))


#: what fixes every check a result without board corners or covariance cannot pass (one action, said once)
BOARD_METHOD_ACTION = "calibrate from a board's corners with a board method (--method bundle)"


def assess_calibration(
    cal: Calibration,
    detections: Detections | None,
    options: AssessOptions | None = None,
    *,
    refit: Refit | None = None,
) -> Verdict:
    """The verdict of ``cal`` (its method's ``cal.checks`` included) from the ``detections`` it
    was solved from (None: the checks that need them fail, saying so)."""
    options = options or AssessOptions()
    if detections is not None and not (isinstance(cal.extra.get("covariance"), dict) and cal.extra["covariance"]):
        cov = covariance_at_solution(cal, detections)
        if cov is not None:
            cal.extra["covariance"] = cov
    if detections is not None and REFERENCE_KEY not in cal.extra:
        ref = uncertainty_reference(cal, detections)
        if ref is not None:
            cal.extra[REFERENCE_KEY] = ref
    checks: list[VerdictCheck] = []
    distance = options.distance_m if options.distance_m is not None else working_distance_m(cal)
    # where the uncertainty checks took their σ, for whoever shows the map they judged
    cal.extra[SIGMA_MAP_KEY] = {"distance_m": float(distance), "grid_step_px": float(options.grid_step_px)}
    for cam in cal.cameras:
        dets = None if detections is None else detections.get(cam)
        checks.extend(fit_checks(cal, cam, dets, options))
        checks.append(coverage_check(cal, cam, dets))
        checks.extend(uncertainty_checks(cal, cam, dets, distance, options))
        checks.append(identifiability_check(cal, cam, options.grid_step_px, options.uncertainty_limit_px))
    checks.extend(cross_validation_checks(cal, detections, distance, options, refit))
    checks.extend(cal.checks)
    return Verdict(checks)


def covariance_at_solution(cal: Calibration, detections: Detections) -> dict[str, Any] | None:
    """The Gauss–Newton covariance ``s² (JᵀJ)⁻¹`` of the intrinsics at a method's own solution,
    the view poses marginalised (as the bundle's), for a method that estimates none (Tsai, the
    affine method): the reprojection residuals of ``detections`` linearised about the solution,
    nothing moved. In ``extra["covariance"]``'s shape (``cam/param`` names, the matrix) with
    ``source`` saying so; None when the views' poses or detections are not at hand."""
    from .bundle import BoardObservation, bundle_adjust  # noqa: PLC0415 (only methods without one)

    views = {v.name: v for v in cal.views if v.T_rig_board is not None}
    cams = list(cal.cameras)
    index = {name: i for i, name in enumerate(views)}
    obs = []
    for c in cams:
        dets = _by_view_name(detections.get(c) or {}, list(views))
        for key, d in dets.items():
            if key not in views or d is None:
                continue
            q = np.asarray(d.q, dtype=float).reshape(-1, 2)
            ids = np.asarray(getattr(d, "ids", np.arange(q.shape[0])), dtype=np.int64)
            obs.append(BoardObservation(c, index[str(key)], ids, q, np.asarray(d.p_board, dtype=float)))
    if not obs:
        return None
    T_rig_board = {index[n]: np.asarray(v.T_rig_board, dtype=float) for n, v in views.items()}
    try:
        r = bundle_adjust({c: cal.cameras[c].model for c in cams}, {c: cal.cameras[c].T_rig_cam for c in cams},
                          T_rig_board, obs, optimize_rig=False, max_iterations=0)
    except RigcalError:
        return None
    cov = r.lsq.covariance
    names = [f"{c}/{n}" for c in cams for n in r.sigma[c]]
    if cov is None or cov.shape[0] < len(names):
        return None
    return {"names": names, "matrix": np.array(cov[:len(names), :len(names)], dtype=float),
            "source": f"Gauss–Newton at the {cal.method} solution (the method estimates none)"}


def _by_view_name(dets: Mapping[Any, Any], names: list[str]) -> dict[str, Any]:
    """A camera's detections keyed by the calibration's view names: as they are when the keys are
    the names; else in order, when a method renamed the views it kept every one of (``0`` →
    ``000``)."""
    out = {str(k): d for k, d in dets.items()}
    if set(out) & set(names) or len(out) != len(names):
        return out
    ordered = sorted(dets, key=lambda k: (str(type(k)), k))
    return {n: dets[k] for n, k in zip(names, ordered)}


def working_distance_m(cal: Calibration) -> float:
    """The median distance (m) of the board centres from the first camera over the views; 1 m
    when the calibration has no board views."""
    d = [float(np.linalg.norm(v.T_rig_board[:3, 3])) for v in cal.views if v.T_rig_board is not None]
    d = [x for x in d if np.isfinite(x) and x > 0]
    return float(np.median(d)) if d else 1.0


# --- fit --------------------------------------------------------------------------------------
def fit_checks(cal: Calibration, cam: str, dets: Mapping[Any, Any] | None,
               options: AssessOptions) -> list[VerdictCheck]:
    """``fit`` and ``view_fit`` of one camera (see the module text)."""
    rms = float(cal.cameras[cam].rms_px)
    if dets is None:
        return [VerdictCheck("fit", rms, float("nan"), "px", False,
                             f"no board corners of {cam} to measure the detector's noise on (the method "
                             f"{cal.method} does not solve from a board's corners, or composes its camera from "
                             "several)", BOARD_METHOD_ACTION,
                             camera=cam)]
    noise = detector_noise(dets)
    if not noise.known:
        return [VerdictCheck("fit", rms, float("nan"), "px", False,
                             f"the detector's noise could not be estimated ({noise.samples} runs of four "
                             "neighbouring corners)", "use a board with at least four corners in a row", camera=cam)]
    expected = np.sqrt(2.0) * noise.sigma_px
    limit = options.fit_ratio_limit * expected
    ok = bool(np.isfinite(rms) and rms <= limit)
    detail = (f"rms {rms:.3g} px against {expected:.3g} px from the detector's noise "
              f"({noise.sigma_px:.3g} px per coordinate, {noise.samples} samples)")
    action = "" if ok else (
        f"the model does not fit the lens ({cal.cameras[cam].model.name}, rms {rms / expected:.1f}× the noise): "
        "choose a model that can (--model auto, or for a wide lens a wide model: --model fisheye, omnidir, "
        "double-sphere, eucm), or look for a moved board or wrong target size")
    out = [VerdictCheck("fit", rms, limit, "px", ok, detail, action, camera=cam)]
    views = [(v.rms_px[cam], v.name) for v in cal.views if cam in v.rms_px and np.isfinite(v.rms_px[cam])]
    if views:
        vlimit = options.view_ratio_limit * expected
        bad = sorted([(r, n) for r, n in views if r > vlimit], reverse=True)
        worst = max(views)
        vok = not bad
        names = ", ".join(f"{n} ({r:.2g} px)" for r, n in bad[:6]) + (" …" if len(bad) > 6 else "")
        out.append(VerdictCheck(
            "view_fit", worst[0], vlimit, "px", vok,
            f"worst view {worst[1]} at {worst[0]:.3g} px" if vok else f"{len(bad)} view(s) far off the fit: {names}",
            "" if vok else "drop or recapture those views (blur, a moved board, a wrong detection)", camera=cam))
    return out


# --- whole-image uncertainty ------------------------------------------------------------------
def uncovered_regions(cal: Calibration, cam: str, dets: Mapping[Any, Any] | None) -> list[str]:
    """The names of the nine image regions (3 × 3) where no corner of ``dets`` was seen."""
    if not dets:
        return []
    w, h = cal.cameras[cam].model.image_size
    seen = np.zeros((3, 3), dtype=bool)
    for d in dets.values():
        if d is None:
            continue
        q = np.asarray(d.q, dtype=float).reshape(-1, 2)
        q = q[np.all(np.isfinite(q), axis=1)]
        col = np.clip((q[:, 0] / w * 3).astype(int), 0, 2)
        row = np.clip((q[:, 1] / h * 3).astype(int), 0, 2)
        seen[row, col] = True
    return [REGION_NAMES[r][c] for r in range(3) for c in range(3) if not seen[r, c]]


def coverage_check(cal: Calibration, cam: str, dets: Mapping[Any, Any] | None) -> VerdictCheck:
    """``coverage``: the image regions (3 × 3) where no corner was seen. The projection σ there is
    an extrapolation of the model, blind to what the model leaves out (a lean model that the
    centre alone supports can be wrong by pixels at the edges while its σ stays small), so every
    region must hold corners."""
    if not dets:
        return VerdictCheck("coverage", float("nan"), 0.0, "regions", False,
                            f"no board corners of {cam}: where the calibration holds is unknown",
                            BOARD_METHOD_ACTION, camera=cam)
    missing = uncovered_regions(cal, cam, dets)
    ok = not missing
    return VerdictCheck(
        "coverage", float(len(missing)), 0.0, "regions", ok,
        "corners in each of the nine image regions" if ok else f"no corner in the {', '.join(missing)} of the image",
        "" if ok else f"capture views with the board in the {', '.join(missing)} of {cam}'s image", camera=cam)


def uncertainty_checks(cal: Calibration, cam: str, dets: Mapping[Any, Any] | None, distance_m: float,
                       options: AssessOptions) -> list[VerdictCheck]:
    """``uncertainty`` of one camera (mode ``camera``; and mode ``rig`` for a camera whose
    transform into the rig was estimated): the larger of the calibrated model's σ and the σ of
    its family's richest model refitted on the same corners (:func:`whole_image_uncertainty`),
    both stated."""
    limit = options.uncertainty_limit_px
    try:
        cov = camera_covariance(cal, cam)
    except RigcalError:
        return [VerdictCheck("uncertainty", float("nan"), limit, "px", False,
                             f"method {cal.method} gives no covariance, so the projection uncertainty over the "
                             "image is unknown", BOARD_METHOD_ACTION, camera=cam)]
    model = cal.cameras[cam].model
    out = []
    modes = ["camera"] + (["rig"] if any(n.startswith("rig/") for n in cov.names) else [])
    missing = uncovered_regions(cal, cam, dets)
    for mode in modes:
        name = "uncertainty" if mode == "camera" else "rig_uncertainty"
        try:
            maps = whole_image_uncertainty(cal, cam, mode=mode, distance_m=distance_m,
                                           grid_step_px=options.grid_step_px)
        except RigcalError as e:
            out.append(VerdictCheck(name, float("nan"), limit, "px", False,
                                    f"the projection uncertainty could not be computed: {e}",
                                    "calibrate again", camera=cam))
            continue
        judged = judged_sigma(cal, cam, maps)
        grid, inside, s = judged.grid, judged.inside, judged.sigma_px
        if not np.isfinite(s).any():
            out.append(VerdictCheck(name, float("nan"), limit, "px", False,
                                    "the model maps no pixel of the image to a ray", "calibrate again", camera=cam))
            continue
        worst = float(np.nanmax(s))
        iy, ix = np.unravel_index(int(np.nanargmax(s)), s.shape)
        where = _region_of(grid, ix, iy, model.image_size)
        corners = [float(c) for c in corner_values(s) if np.isfinite(c)]
        corner_text = f", image corners up to {max(corners):.3g} px" if corners else ""
        centre = float(np.nanmedian(s[focus_mask(grid, model.image_size)]))
        ok = worst <= limit
        what = "of the camera" if mode == "camera" else "of rig points in this camera"
        if len(maps) > 1:  # which model's σ the worst value is
            where += ", from " + maps[int(judged.source[iy, ix])][0]
        detail = (f"projection σ {what} at {distance_m:.2g} m: worst {worst:.3g} px ({where}){corner_text}, "
                  f"centre {centre:.3g} px")
        if np.isinf(worst):
            detail += ("; the reference model projects no ray at some pixels the calibration maps, so its σ is "
                       "unbounded there")
        if len(maps) > 1:
            detail += "; " + ", ".join(f"{label} {_nanmax(np.where(inside, u.sigma_px, np.nan)):.3g} px"
                                       for label, u in maps)
        if ok:
            action = ""
        elif missing:
            action = f"capture views with the board in the {', '.join(missing)} of {cam}'s image"
        else:
            action = (f"capture more views with the board near the {where} of {cam}'s image, tilted, at "
                      "several distances")
        out.append(VerdictCheck(name, worst, limit, "px", ok, detail, action, camera=cam))
    return out


def _nanmax(a: np.ndarray) -> float:
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def corner_values(a: np.ndarray) -> np.ndarray:
    """The values of a grid map (H', W') at the four image corners: top-left, top-right,
    bottom-left, bottom-right."""
    return np.array([a[0, 0], a[0, -1], a[-1, 0], a[-1, -1]], dtype=float)


def combined_sigma(maps: list[tuple[str, ProjectionUncertainty]]) -> np.ndarray:
    """The larger σ of ``maps`` at each grid node (H', W'), NaN where the calibrated model (the
    first map) gives none. Where it gives one and a reference gives none (that model cannot
    project the ray), the σ is unbounded (inf): a node no reference vouches for never passes on
    the calibrated model's own σ alone."""
    stack = np.stack([u.sigma_px for _, u in maps])
    own = np.isfinite(stack[0])
    out = np.full(stack.shape[1:], np.nan)
    out[own] = np.max(np.where(np.isfinite(stack[:, own]), stack[:, own], np.inf), axis=0)
    return out


# --- the reference model of the whole-image σ ------------------------------------------------
#: where :func:`assess_calibration` keeps the refit of :func:`uncertainty_reference`
REFERENCE_KEY = "uncertainty_reference"
#: the pinhole family's richest model the σ is also taken from: OpenCV's five terms (the
#: rational k4 k5 k6 fold the image of a board that stays in the centre)
RICH_PINHOLE_TERMS: tuple[str, ...] = ("k1", "k2", "p1", "p2", "k3")
#: the terms of each family the reference frees even where the calibration held them at zero
FAMILY_TERMS: dict[str, tuple[str, ...]] = {
    "pinhole-opencv": OPENCV_TERMS, "kannala-brandt": ("k1", "k2", "k3", "k4"), "omnidir": ("k1", "k2", "p1", "p2"),
}


def richest_model(model: CameraModel) -> CameraModel:
    """The richest model of ``model``'s family, started at ``model`` (terms it adds at zero):
    pinhole-opencv with :data:`RICH_PINHOLE_TERMS` (and any further term ``model`` has); every
    other model is its own family's richest (its held terms are freed by the refit)."""
    if not isinstance(model, PinholeOpenCV):
        return model
    have = set(model.options()["distortion"])
    if set(RICH_PINHOLE_TERMS) <= have:
        return model
    terms = [t for t in OPENCV_TERMS if t in have | set(RICH_PINHOLE_TERMS)]
    values = model.params_dict()
    return PinholeOpenCV.from_values(model.image_size, {n: values.get(n, 0.0) for n in ("fx", "fy", "cx", "cy",
                                                                                       *terms)}, distortion=terms)


def _label(model: CameraModel, free: list[str]) -> str:
    terms = [n for n in free if n in FAMILY_TERMS.get(model.name, ())]
    return " ".join((model.name, *terms)) if terms else model.name


def uncertainty_reference(cal: Calibration, detections: Detections) -> dict[str, Any] | None:
    """The calibration's cameras refitted with their family's richest model (:func:`richest_model`,
    the family's terms all free, the caller's other fixes kept) on the same corners — the inliers
    of the views the full fit kept, from its solution — for the whole-image σ (mrcal's argument:
    a lean model's σ is over-optimistic where no corner constrains it; an honest σ comes from a
    model rich enough to hold the lens). As stored under ``extra["uncertainty_reference"]``:
    ``label``, per camera ``cameras[cam]`` (``model``, ``image_size``, ``values``, ``options``,
    ``rms_px``) and ``covariance`` (``cam/param`` names, matrix). None when every camera's model
    already is its family's richest with every term free, when the family is not one of
    :data:`FAMILY_TERMS`, or when the refit cannot be made (then the calibrated model's σ stands
    alone)."""
    from .bundle import BoardObservation, bundle_adjust  # noqa: PLC0415 (a second bundle, only here)

    cams = list(cal.cameras)
    views = [v for v in cal.views if v.T_rig_board is not None]
    if not views or any(cal.cameras[c].model.name not in FAMILY_TERMS for c in cams):
        return None
    fix = [str(n) for n in (cal.solve.get("fix") or [])]
    models, free, ties = {}, {}, {}
    for c in cams:
        m = cal.cameras[c].model
        rich = richest_model(m)
        family = FAMILY_TERMS[m.name]
        free[c] = [n for n in rich.param_names if n in family or n not in fix]
        if cal.solve.get("fix_aspect_ratio"):
            ties[c] = {"fy": ("fx", 1.0 / float(cal.solve.get("aspect_ratio", 1.0)))}
        models[c] = rich
    if all(models[c] is cal.cameras[c].model and set(free[c]) >= set(cal.cameras[c].model.param_names)
           for c in cams):
        return None
    names = [v.name for v in views]
    outliers = {(o.camera, o.view, int(o.corner_id)) for o in cal.outliers}
    obs = []
    for c in cams:
        dets = _by_view_name(detections.get(c) or {}, names)
        for i, v in enumerate(names):
            d = dets.get(v)
            if d is None:
                continue
            ids = np.asarray(getattr(d, "ids", np.arange(len(d.q))), dtype=np.int64)
            keep = np.array([(c, v, int(k)) not in outliers for k in ids], dtype=bool)
            if keep.sum() >= 4:
                obs.append(BoardObservation(c, i, ids[keep], np.asarray(d.q, dtype=float).reshape(-1, 2)[keep],
                                            np.asarray(d.p_board, dtype=float)[keep]))
    if not obs:
        return None
    try:
        r = bundle_adjust(models, {c: cal.cameras[c].T_rig_cam for c in cams},
                          {i: np.asarray(v.T_rig_board, dtype=float) for i, v in enumerate(views)}, obs,
                          free=free, ties=ties, optimize_rig=len(cams) > 1, ftol=REFERENCE_FTOL)
    except RigcalError:
        return None
    cov = r.lsq.covariance
    cov_names = [f"{c}/{n}" for c in cams for n in r.sigma[c] if not (c in ties and n == "fy")]
    cov_names += [f"{c}/rig/{n}" for c in r.sigma_rig for n in ("rx", "ry", "rz", "tx", "ty", "tz")]
    if cov is None or cov.shape != (len(cov_names), len(cov_names)) or not np.all(np.isfinite(cov)):
        return None
    labels = sorted({_label(models[c], free[c]) for c in cams})
    return {
        "label": " / ".join(labels),
        "cameras": {c: {"model": r.models[c].name, "image_size": list(r.models[c].image_size),
                        "values": r.models[c].params_dict(), "options": r.models[c].options(),
                        "rms_px": float(r.rms_px[c])} for c in cams},
        "covariance": {"names": cov_names, "matrix": np.array(cov, dtype=float)},
    }


#: the reference refit starts at the calibration's optimum and needs its σ, not the last digits
REFERENCE_FTOL = 1e-10


def reference_model(cal: Calibration, cam: str) -> tuple[CameraModel, ParameterCovariance] | None:
    """The stored reference model of ``cam`` and its covariance block (None when there is none)."""
    ref = cal.extra.get(REFERENCE_KEY) if isinstance(cal.extra, dict) else None
    if not ref or cam not in (ref.get("cameras") or {}):
        return None
    e = ref["cameras"][cam]
    model = model_class(e["model"]).from_values(tuple(e["image_size"]), dict(e["values"]), **(e.get("options") or {}))
    ties = {"fy": ("fx", 1.0 / float(cal.solve.get("aspect_ratio", 1.0)))} if cal.solve.get("fix_aspect_ratio") else {}
    return model, covariance_block(ref["covariance"], cam, ties, f"extra.{REFERENCE_KEY}.covariance")


def whole_image_uncertainty(cal: Calibration, cam: str, *, mode: str = "camera", distance_m: float | None,
                            grid_step_px: float) -> list[tuple[str, ProjectionUncertainty]]:
    """The projection σ maps of ``cam`` over the image (``calib/uncertainty.py``): the calibrated
    model's own, labelled ``"the calibrated <model>"``, then — when the calibration carries its
    :func:`uncertainty_reference` — the reference model's, at the scene points the calibrated
    model assigns to the pixels (so that a reference that folds inside the image, or whose own
    rays there are far off, still gives a σ at every pixel the calibration maps)."""
    cr = cal.cameras[cam]
    maps = [(f"the calibrated {_label(cr.model, list(cr.model.param_names))}",
             projection_uncertainty(cr.model, camera_covariance(cal, cam), mode=mode, distance_m=distance_m,
                                    T_rig_cam=cr.T_rig_cam, grid_step_px=grid_step_px))]
    ref = reference_model(cal, cam)
    if ref is not None:
        model, cov = ref
        label = f"the {_label(model, cov.intrinsic_names)} refitted on the same corners"
        maps.append((label, projection_uncertainty(model, cov, mode=mode, distance_m=distance_m,
                                                   T_rig_cam=cr.T_rig_cam, grid_step_px=grid_step_px,
                                                   rays_from=cr.model)))
    return maps


#: where :func:`assess_calibration` records the distance and grid of the σ it judged
SIGMA_MAP_KEY = "uncertainty_map"


@dataclass(frozen=True)
class JudgedSigma:
    """The σ map the ``uncertainty`` check judges, as the report and the recording show it.

    ``grid`` the pixel grid (H', W'); ``sigma_px`` (H', W') px: at each node the larger σ of
    ``maps`` (the calibrated model's own, then its family's richest refitted beside it, when the
    calibration carries it), inf where the calibrated model maps a ray and a reference cannot
    project it, NaN outside the image circle and where the calibrated model maps no ray;
    ``source`` (H', W') int: the index into ``maps`` of the model that gives ``sigma_px`` there
    (-1 where NaN); ``inside`` (H', W') bool: the image circle's nodes; ``maps`` the labelled maps
    (:func:`whole_image_uncertainty`)."""

    grid: PixelGrid
    sigma_px: np.ndarray
    source: np.ndarray
    inside: np.ndarray
    maps: list[tuple[str, ProjectionUncertainty]]

    @property
    def labels(self) -> list[str]:
        return [label for label, _ in self.maps]

    def worst(self) -> tuple[float, str | None]:
        """The largest σ (px; NaN when none is known) and the label of the model that gives it."""
        if not np.isfinite(self.sigma_px).any():
            return float("nan"), None
        iy, ix = np.unravel_index(int(np.nanargmax(self.sigma_px)), self.sigma_px.shape)
        return float(self.sigma_px[iy, ix]), self.maps[int(self.source[iy, ix])][0]

    def largest_by_model(self) -> dict[str, float]:
        """Each model's largest σ inside the image circle (px; NaN when it has none)."""
        return {label: _nanmax(np.where(self.inside, u.sigma_px, np.nan)) for label, u in self.maps}


def judged_sigma(cal: Calibration, cam: str, maps: list[tuple[str, ProjectionUncertainty]]) -> JudgedSigma:
    """The σ the ``uncertainty`` check judges from ``maps`` (:func:`whole_image_uncertainty`)."""
    grid = maps[0][1].grid
    # a circular fisheye's dark surround holds no ray of the scene: judged inside its circle
    inside = inside_image_circle(cal, cam, grid)
    s = np.where(inside, combined_sigma(maps), np.nan)
    # which map gives the judged σ: a reference without one is the unbounded (inf) value's source
    stack = np.stack([np.where(np.isfinite(u.sigma_px), u.sigma_px, -np.inf if k == 0 else np.inf)
                      for k, (_, u) in enumerate(maps)])
    source = np.where(np.isfinite(s), np.argmax(stack, axis=0), -1)
    return JudgedSigma(grid, s, source, inside, maps)


def verdict_sigma(cal: Calibration, cam: str, *, mode: str = "camera",
                  distance_m: float | None = None) -> JudgedSigma:
    """The σ map the verdict judged for ``cam`` in ``mode``, on the grid and (by default) at the
    distance it used (``extra["uncertainty_map"]``; for a calibration assessed before it was
    recorded, the defaults of :class:`AssessOptions` and the median board distance)."""
    rec = cal.extra.get(SIGMA_MAP_KEY) if isinstance(cal.extra, dict) else None
    rec = rec if isinstance(rec, dict) else {}
    if distance_m is None:
        distance_m = float(rec.get("distance_m") or working_distance_m(cal))
    step = float(rec.get("grid_step_px") or AssessOptions().grid_step_px)
    return judged_sigma(cal, cam, whole_image_uncertainty(cal, cam, mode=mode, distance_m=distance_m,
                                                          grid_step_px=step))


def _region_of(grid: PixelGrid, ix: int, iy: int, image_size: tuple[int, int]) -> str:
    w, h = image_size
    col = min(2, int(grid.u[ix] / w * 3))
    row = min(2, int(grid.v[iy] / h * 3))
    return REGION_NAMES[row][col]


# --- identifiability --------------------------------------------------------------------------
def term_effects_px(model: Any, cov: Any, grid_step_px: float) -> dict[str, float]:
    """How far one σ of each free intrinsic alone moves the projection, at worst over the image
    (px): ``σ_k · max |∂q/∂k|`` over a pixel grid's rays."""
    grid = PixelGrid.over(model.image_size, grid_step_px)
    p = scene_points(model, grid.points(), 1.0)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not p.shape[0]:
        return {}
    J = intrinsics_jacobian(model, p, cov)  # (N, 2, F)
    reach = np.nanmax(np.linalg.norm(J, axis=1), axis=0)
    sig = np.sqrt(np.clip(np.diag(cov.matrix)[:J.shape[2]], 0.0, None))
    return {n: float(sig[i] * reach[i]) for i, n in enumerate(cov.intrinsic_names)}


def identifiability_check(cal: Calibration, cam: str, grid_step_px: float = 24.0,
                          effect_limit_px: float = 0.5) -> VerdictCheck:
    """``identifiability`` of one camera's intrinsics: the terms :func:`unsupported_terms` names,
    among those whose σ alone moves some pixel by more than ``effect_limit_px``."""
    try:
        cov = camera_covariance(cal, cam)
    except RigcalError:
        return VerdictCheck("identifiability", float("nan"), SIGMA_RATIO_LIMIT, "ratio", False,
                            f"method {cal.method} gives no covariance, so what the data support is unknown",
                            BOARD_METHOD_ACTION, camera=cam)
    n = len(cov.intrinsic_names)
    model = cal.cameras[cam].model
    effect = term_effects_px(model, cov, grid_step_px)
    bad = unsupported_terms(cov.intrinsic_names, model.params_dict(), cov.matrix[:n, :n],
                            effect_px=effect, effect_limit_px=effect_limit_px)
    if not bad:
        return VerdictCheck("identifiability", 0.0, 0.0, "terms", True,
                            f"every one of the {n} free parameters is supported by the data", camera=cam)
    text = "; ".join(f"{u.name} {u.reason}" for u in bad)
    names = ", ".join(u.name for u in bad)
    return VerdictCheck(
        "identifiability", float(len(bad)), 0.0, "terms", False,
        f"the data cannot support {names} (limits σ/|value| ≤ {SIGMA_RATIO_LIMIT:g}, |ρ| ≤ {CORRELATION_LIMIT}): "
        f"{text}",
        f"drop {names} from {cam}'s model (--model auto keeps only supported terms), or capture views with the "
        "board near the image edges and corners", camera=cam)


# --- cross-validation -------------------------------------------------------------------------
def cross_validation_checks(cal: Calibration, detections: Detections | None, distance_m: float,
                            options: AssessOptions, refit: Refit | None) -> list[VerdictCheck]:
    """``cross_validation`` of every camera (see the module text); advisory when not run."""
    if not options.cross_validation:
        return []
    if refit is None or detections is None:
        return [VerdictCheck("cross_validation", float("nan"), float("nan"), "σ", True,
                             f"not run: method {cal.method} is not refitted on halves of its views",
                             advisory=True)]
    kept = fitted_detections(cal, detections)
    keys = sorted({v for c in kept for v in kept[c]}, key=lambda k: (str(type(k)), k))
    a, b = split_views(keys, "alternate")
    if min(len(a), len(b)) < 4:
        return [VerdictCheck("cross_validation", float("nan"), float("nan"), "σ", False,
                             f"{len(keys)} views are too few to calibrate two halves of at least 4",
                             "capture at least 8 views", )]
    halves = []
    for part in (set(a), set(b)):
        sub = {c: {v: d for v, d in kept[c].items() if v in part} for c in kept}
        try:
            halves.append(refit(sub))
        except RigcalError as e:
            return [VerdictCheck("cross_validation", float("nan"), float("nan"), "σ", False,
                                 f"a half of the views could not be calibrated: {e}",
                                 "capture more views, spread over the image")]
    out = []
    for cam in cal.cameras:
        out.append(_halves_check(cam, halves[0], halves[1], distance_m, options))
    return out


def fitted_detections(cal: Calibration, detections: Detections) -> dict[str, dict[Any, Any]]:
    """The detections of the views the full fit kept (``cal.views``): a view it left out (a
    wide start that could not pose it, too few corners, every corner an outlier) stays out of
    the halves too, so the halves test the calibration that was made and not another one. When
    no detection key names a kept view (a method that renamed its views), all are kept."""
    names = {v.name for v in cal.views}
    if not any(str(k) in names for c in detections for k in detections[c]):
        return {c: dict(detections[c]) for c in detections}
    return {c: {k: d for k, d in detections[c].items() if str(k) in names} for c in detections}


def _halves_check(cam: str, ha: Calibration, hb: Calibration, distance_m: float,
                  options: AssessOptions) -> VerdictCheck:
    ma, mb = ha.cameras[cam].model, hb.cameras[cam].model
    try:
        ca, cb = camera_covariance(ha, cam), camera_covariance(hb, cam)
        diff = projection_difference(ma, mb, distance_m=distance_m, grid_step_px=options.grid_step_px)
        ua = projection_uncertainty(ma, ca, mode="camera", distance_m=distance_m, grid_step_px=options.grid_step_px)
        ub = projection_uncertainty(mb, cb, mode="camera", distance_m=distance_m, grid_step_px=options.grid_step_px)
    except RigcalError as e:
        return VerdictCheck("cross_validation", float("nan"), float("nan"), "σ", False,
                            f"the halves could not be compared: {e}", "calibrate again", camera=cam)
    C = ua.cov_px + ub.cov_px
    known = np.all(np.isfinite(C), axis=(-2, -1))
    lam = np.linalg.eigvalsh(np.where(known[..., None, None], C, 0.0))[..., -1]
    # the difference over its worst-direction σ: never above its Mahalanobis length (lenient by
    # at most the ratio of the two axes, where the difference lies across the worst direction)
    z = np.full(lam.shape, np.nan)
    use = known & (lam > 0) & np.isfinite(diff.diff_px)
    z[use] = diff.diff_px[use] / np.sqrt(lam[use])
    P = len(ca.intrinsic_names)
    limit = float(np.sqrt(chdtri(P, options.cross_validation_alpha)))  # χ²_P quantile at 1 − α
    if not np.isfinite(z).any():
        return VerdictCheck("cross_validation", float("nan"), limit, "σ", False,
                            "the halves map no common pixel", "calibrate again", camera=cam)
    zmax = float(np.nanmax(z))
    worst_px = float(np.nanmax(diff.diff_px))
    ok = zmax <= limit
    return VerdictCheck(
        "cross_validation", zmax, limit, "σ", ok,
        f"two halves of the views differ by up to {worst_px:.3g} px over the image, {zmax:.2g}× the σ their "
        f"covariances predict (limit {limit:.2g}: α {options.cross_validation_alpha:g} over {P} parameters)",
        "" if ok else "the halves disagree beyond their noise: the model misses something that depends on where "
        "the board was (a moving board, rolling shutter, a lens the model cannot represent); check the views "
        "with the largest residuals, or try a richer model", camera=cam)
