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
  where no corner constrains it (it cannot contain its own bias there), so the richer models of
  its family (:data:`FAMILY_LADDERS`: the nested term sets of ``--model auto`` up to OpenCV's
  five terms for a pinhole, up to every Kannala–Brandt or unified-model term) are refitted on the
  same corners (:func:`uncertainty_reference`) and the projection is averaged over them and the
  calibrated model by their evidence (Bayesian model averaging with BIC weights,
  ``calib/model_average.py``): each model's σ at the rays the calibrated model assigns to the
  pixels and its offset from the calibrated projection there. The check judges the radius about
  the calibrated projection that holds 68.3 % of that average (the calibrated model's σ when it
  holds all the evidence; about ``sqrt(offset² + σ²)`` of a richer model the data prefer), and
  states every model's weight, σ and offset. The worst value and the value at the image corners against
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
from .model_average import bic, bic_weights, folded_normal_mass, mixture_radius, residual_variance
from .model_selection import KB_TERMS, PINHOLE_TERM_SETS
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
    transform into the rig was estimated): the radius holding 68.3 % of the projection averaged
    over the calibrated model and the richer models of its family refitted on the same corners,
    each by its evidence (:func:`whole_image_uncertainty`, :func:`combined_sigma`), every model's
    weight, σ and offset stated."""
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
        grid, s = judged.grid, judged.sigma_px
        if np.isnan(s).all():
            out.append(VerdictCheck(name, float("nan"), limit, "px", False,
                                    "the model maps no pixel of the image to a ray", "calibrate again", camera=cam))
            continue
        worst = float(np.nanmax(s))
        iy, ix = np.unravel_index(int(np.nanargmax(s)), s.shape)
        where = _region_of(grid, ix, iy, model.image_size)
        corners = [float(c) for c in corner_values(s) if not np.isnan(c)]
        corner_text = f", image corners up to {max(corners):.3g} px" if corners else ""
        centre = float(np.nanmedian(s[focus_mask(grid, model.image_size)]))
        ok = worst <= limit
        what = "of the camera" if mode == "camera" else "of rig points in this camera"
        source = f", mostly from {maps[int(judged.source[iy, ix])].label}" if len(maps) > 1 else ""
        detail = (f"projection σ {what} at {distance_m:.2g} m: worst {worst:.3g} px ({where}{source}){corner_text}, "
                  f"centre {centre:.3g} px")
        if np.isinf(worst):
            detail += ("; models with much of the weight project no ray at some pixels the calibration maps, so "
                       "the σ is unbounded there")
        if len(maps) > 1:
            sig, off = judged.largest_by_model(), judged.largest_offset_by_model()
            detail += ("; averaged over the models by their evidence (BIC weight; the radius holding 68.3 % of "
                       "the projection): " + ", ".join(
                           f"{m.label} weight {m.weight:.3g}, σ {sig[m.label]:.3g} px"
                           + (f", {off[m.label]:.3g} px from the calibrated" if k else "")
                           for k, m in enumerate(maps)))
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


# --- the models the whole-image σ is averaged over -------------------------------------------
#: where :func:`assess_calibration` keeps the refits of :func:`uncertainty_reference`
REFERENCE_KEY = "uncertainty_reference"
#: each family's nested term sets, smallest first: the richer models a calibration's σ is averaged
#: with. pinhole-opencv: the nested sets of ``--model auto``, up to OpenCV's five terms (the
#: rational k4 k5 k6 fold the image of a board that stays in the centre)
FAMILY_LADDERS: dict[str, tuple[tuple[str, ...], ...]] = {
    "pinhole-opencv": PINHOLE_TERM_SETS,
    "kannala-brandt": tuple(KB_TERMS[:n] for n in range(1, len(KB_TERMS) + 1)),
    "omnidir": (("k1", "k2"), ("k1", "k2", "p1", "p2")),
}
#: the terms of each family a refit may free even where the calibration held them at zero
FAMILY_TERMS: dict[str, tuple[str, ...]] = {name: ladder[-1] for name, ladder in FAMILY_LADDERS.items()}


def free_family_terms(model: CameraModel, fix: list[str]) -> tuple[str, ...]:
    """The family terms ``model`` estimates (its distortion terms for pinhole-opencv, else the
    family's terms not in ``fix``), in the family's order."""
    if isinstance(model, PinholeOpenCV):
        return tuple(t for t in OPENCV_TERMS if t in model.options()["distortion"] and t not in fix)
    return tuple(t for t in FAMILY_TERMS.get(model.name, ()) if t not in fix)


def with_terms(model: CameraModel, terms: tuple[str, ...]) -> CameraModel:
    """``model`` able to estimate ``terms`` (a pinhole-opencv gets them as distortion terms, started
    at zero where it had none; other families hold every term already)."""
    if not isinstance(model, PinholeOpenCV):
        return model
    have = model.options()["distortion"]
    kept = [t for t in OPENCV_TERMS if t in set(have) | set(terms)]
    values = model.params_dict()
    return PinholeOpenCV.from_values(model.image_size, {n: values.get(n, 0.0) for n in ("fx", "fy", "cx", "cy",
                                                                                       *kept)}, distortion=kept)


def richer_term_sets(model: CameraModel, fix: list[str]) -> list[tuple[str, ...]]:
    """The term sets of ``model``'s family ladder (:data:`FAMILY_LADDERS`) that strictly contain
    the terms it estimates, smallest first (none for a family without one, or a model richer
    than its ladder's top)."""
    have = set(free_family_terms(model, fix))
    return [s for s in FAMILY_LADDERS.get(model.name, ()) if have < set(s)]


def _label(model: CameraModel, free: list[str] | tuple[str, ...]) -> str:
    terms = [n for n in free if n in FAMILY_TERMS.get(model.name, ())]
    return " ".join((model.name, *terms)) if terms else model.name


def calibrated_label(cal: Calibration, cam: str) -> str:
    """How the verdict names the calibrated model of ``cam``: ``"the calibrated <model> <terms>"``."""
    model = cal.cameras[cam].model
    return f"the calibrated {_label(model, free_family_terms(model, _fixed(cal)))}"


def _fixed(cal: Calibration) -> list[str]:
    return [str(n) for n in (cal.solve.get("fix") or [])]


def _ties(cal: Calibration) -> dict[str, tuple[str, float]]:
    return {"fy": ("fx", 1.0 / float(cal.solve.get("aspect_ratio", 1.0)))} if cal.solve.get("fix_aspect_ratio") else {}


def _reference_observations(cal: Calibration, detections: Detections, views: list[Any]) -> list[Any]:
    """The corners the calibration's solution rests on: the inliers of the views it kept."""
    from .bundle import BoardObservation  # noqa: PLC0415 (a second bundle, only here)

    names = [v.name for v in views]
    outliers = {(o.camera, o.view, int(o.corner_id)) for o in cal.outliers}
    obs = []
    for c in cal.cameras:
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
    return obs


def uncertainty_reference(cal: Calibration, detections: Detections) -> dict[str, Any] | None:
    """The calibration's cameras refitted on the same corners (the inliers of the views the full
    fit kept, from its solution) with each richer model of their family's ladder
    (:func:`richer_term_sets`; a rig whose cameras differ in model or terms gets each camera's
    family's top model), and each model's weight by its evidence beside the calibrated model's
    (``calib/model_average.py``: BIC with every camera's noise variance from the richest fit), for
    the whole-image σ: a lean model's own σ cannot hold what it leaves out where no corner
    constrains it; the richer models the same corners support say what that may be.

    As stored under ``extra["uncertainty_reference"]``: ``rule`` ``"BIC"``; ``calibrated``
    (``label``, ``bic``, ``weight``); ``models``, richer first to last, each with ``label``,
    ``bic``, ``weight``, per camera ``cameras[cam]`` (``model``, ``image_size``, ``values``,
    ``options``, ``rms_px``, ``T_rig_cam``) and ``covariance`` (``cam/param`` names, matrix).
    None when no camera has a richer model, when the calibrated model's residuals cannot be
    taken, or when no refit can be made (then the calibrated model's σ stands alone)."""
    from .bundle import bundle_adjust  # noqa: PLC0415 (a second bundle, only here)

    cams = list(cal.cameras)
    views = [v for v in cal.views if v.T_rig_board is not None]
    if not views or any(cal.cameras[c].model.name not in FAMILY_TERMS for c in cams):
        return None
    fix, ties = _fixed(cal), _ties(cal)
    first = cal.cameras[cams[0]].model
    same = all(cal.cameras[c].model.name == first.name
               and free_family_terms(cal.cameras[c].model, fix) == free_family_terms(first, fix) for c in cams)
    if same:
        steps = [{c: s for c in cams} for s in richer_term_sets(first, fix)]
    else:
        steps = [{c: FAMILY_TERMS[cal.cameras[c].model.name] for c in cams}]
    steps = [st for st in steps
             if any(set(st[c]) > set(free_family_terms(cal.cameras[c].model, fix)) for c in cams)]
    obs = _reference_observations(cal, detections, views)
    if not steps or not obs:
        return None
    poses = {i: np.asarray(v.T_rig_board, dtype=float) for i, v in enumerate(views)}
    rig = {c: cal.cameras[c].T_rig_cam for c in cams}
    points = {c: sum(len(o.ids) for o in obs if o.camera == c) for c in cams}
    n_views = {c: sum(1 for o in obs if o.camera == c) for c in cams}
    try:  # the calibrated model's residuals on exactly these corners
        r0 = bundle_adjust({c: cal.cameras[c].model for c in cams}, rig, poses, obs, optimize_rig=False,
                           max_iterations=0, covariance=False)
    except RigcalError:
        return None
    fits = []
    for st in steps:
        models = {c: with_terms(cal.cameras[c].model, st[c]) for c in cams}
        free = {c: [n for n in models[c].param_names
                    if n in st[c] or (n not in FAMILY_TERMS[models[c].name] and n not in fix)] for c in cams}
        try:
            r = bundle_adjust(models, rig, poses, obs, free=free, ties={c: ties for c in cams} if ties else None,
                              optimize_rig=len(cams) > 1, ftol=REFERENCE_FTOL)
        except RigcalError:
            continue
        cov = r.lsq.covariance
        names = [f"{c}/{n}" for c in cams for n in r.sigma[c] if not (ties and n == "fy")]
        names += [f"{c}/rig/{n}" for c in r.sigma_rig for n in ("rx", "ry", "rz", "tx", "ty", "tz")]
        if cov is None or cov.shape != (len(names), len(names)) or not np.all(np.isfinite(cov)):
            continue
        fits.append((free, r, names, cov))
    if not fits:
        return None
    # the noise variance of each camera from the richest fit made: the yardstick of every score
    free_top, r_top, _, _ = fits[-1]
    sigma2 = {c: residual_variance(float(r_top.rms_px[c]), points[c], _free_count(free_top[c], ties), n_views[c])
              for c in cams}

    def score(rms: Mapping[str, float], free_count: Mapping[str, int]) -> float:
        return sum(bic(float(rms[c]) ** 2 * points[c] / sigma2[c], free_count[c], 2 * points[c]) for c in cams)

    cal_free = {c: _free_count([n for n in cal.cameras[c].model.param_names if n not in fix], ties) for c in cams}
    scores = [score(r0.rms_px, cal_free)]
    scores += [score(r.rms_px, {c: _free_count(free[c], ties) for c in cams}) for free, r, _, _ in fits]
    weights = bic_weights(scores)
    out_models = []
    for (free, r, names, cov), s, w in zip(fits, scores[1:], weights[1:], strict=True):
        labels = sorted({_label(r.models[c], free[c]) for c in cams})
        out_models.append({
            "label": " / ".join(labels), "bic": float(s), "weight": float(w),
            "cameras": {c: {"model": r.models[c].name, "image_size": list(r.models[c].image_size),
                            "values": r.models[c].params_dict(), "options": r.models[c].options(),
                            "rms_px": float(r.rms_px[c]), "T_rig_cam": np.asarray(r.T_rig_cam[c], dtype=float)}
                        for c in cams},
            "covariance": {"names": names, "matrix": np.array(cov, dtype=float)},
        })
    labels = sorted({calibrated_label(cal, c).removeprefix("the calibrated ") for c in cams})
    return {"rule": "BIC", "calibrated": {"label": " / ".join(labels), "bic": float(scores[0]),
                                          "weight": float(weights[0])},
            "models": out_models}


def _free_count(free: list[str], ties: Mapping[str, Any]) -> int:
    return len([n for n in free if n not in ties])


#: the reference refit starts at the calibration's optimum and needs its σ, not the last digits
REFERENCE_FTOL = 1e-10


@dataclass(frozen=True)
class ReferenceModel:
    """One refitted model of :func:`uncertainty_reference` for one camera: ``label``, ``weight``
    (its share of the evidence), the ``model`` and its covariance block, and the camera's pose in
    the rig it was fitted with (4, 4)."""

    label: str
    weight: float
    model: CameraModel
    covariance: ParameterCovariance
    T_rig_cam: np.ndarray


def reference_models(cal: Calibration, cam: str) -> tuple[float, list[ReferenceModel]]:
    """The calibrated model's weight and the stored refitted models of ``cam`` (1.0 and none when
    the calibration carries no reference). A reference stored before the models were weighted
    (one refit, no ``models``) counts as that refit with all the weight."""
    ref = cal.extra.get(REFERENCE_KEY) if isinstance(cal.extra, dict) else None
    if not ref:
        return 1.0, []
    entries = ref.get("models")
    own = float((ref.get("calibrated") or {}).get("weight", 0.0))
    if entries is None:  # one refit of the family's richest model
        entries, own = [{**ref, "weight": 1.0}], 0.0
    out = []
    for k, e in enumerate(entries):
        if cam not in (e.get("cameras") or {}):
            continue
        m = e["cameras"][cam]
        model = model_class(m["model"]).from_values(tuple(m["image_size"]), dict(m["values"]),
                                                    **(m.get("options") or {}))
        T = np.asarray(m.get("T_rig_cam", cal.cameras[cam].T_rig_cam), dtype=float)
        cov = covariance_block(e["covariance"], cam, _ties(cal), f"extra.{REFERENCE_KEY}.models[{k}].covariance")
        out.append(ReferenceModel(f"the {_label(model, cov.intrinsic_names)} refitted on the same corners",
                                  float(e["weight"]), model, cov, T))
    return own, out


@dataclass(frozen=True)
class ModelSigma:
    """One model's part of the whole-image σ of a camera: ``label``; ``weight`` its share of the
    evidence; ``uncertainty`` its projection σ map at the scene points the calibrated model
    assigns to the pixels; ``offset_px`` (H', W') how far its projection of those points lies
    from the calibrated model's (0 for the calibrated model; NaN where it projects none)."""

    label: str
    weight: float
    uncertainty: ProjectionUncertainty
    offset_px: np.ndarray

    @property
    def sigma_px(self) -> np.ndarray:
        return self.uncertainty.sigma_px


def _offset_px(cal: Calibration, cam: str, ref: ReferenceModel, *, mode: str, distance_m: float | None,
               grid_step_px: float) -> np.ndarray:
    """How far ``ref`` projects the calibrated model's scene points from the pixels (H', W') px:
    mode ``camera`` after the rotation that best aligns the two in the image's middle (as their
    σ, ``calib/compare.py``); mode ``rig`` a rig-frame point at ``distance_m`` through each model's
    own camera-to-rig transform, nothing removed."""
    cr = cal.cameras[cam]
    if mode == "camera":
        return projection_difference(cr.model, ref.model, distance_m=distance_m, grid_step_px=grid_step_px).diff_px
    grid = PixelGrid.over(cr.model.image_size, grid_step_px)
    q = grid.points()
    p = scene_points(cr.model, q, distance_m)
    T = np.asarray(cr.T_rig_cam, dtype=float)
    p_rig = p @ T[:3, :3].T + T[:3, 3]
    Ti = np.linalg.inv(ref.T_rig_cam)
    q_ref = ref.model.project(p_rig @ Ti[:3, :3].T + Ti[:3, 3])
    return np.linalg.norm(q_ref - q, axis=1).reshape(grid.shape)


def whole_image_uncertainty(cal: Calibration, cam: str, *, mode: str = "camera", distance_m: float | None,
                            grid_step_px: float) -> list[ModelSigma]:
    """The models the whole-image σ of ``cam`` is averaged over (``calib/uncertainty.py`` for each
    σ): the calibrated model's own, labelled ``"the calibrated <model>"``, then — when the
    calibration carries its :func:`uncertainty_reference` — each refitted model's, at the scene
    points the calibrated model assigns to the pixels (so that a model that folds inside the
    image, or whose own rays there are far off, still gives a σ at every pixel the calibration
    maps), with its offset from the calibrated projection and its weight."""
    cr = cal.cameras[cam]
    own_weight, refs = reference_models(cal, cam)
    own = projection_uncertainty(cr.model, camera_covariance(cal, cam), mode=mode, distance_m=distance_m,
                                 T_rig_cam=cr.T_rig_cam, grid_step_px=grid_step_px)
    out = [ModelSigma(calibrated_label(cal, cam), own_weight, own, np.where(np.isfinite(own.sigma_px), 0.0, np.nan))]
    for ref in refs:
        u = projection_uncertainty(ref.model, ref.covariance, mode=mode, distance_m=distance_m,
                                   T_rig_cam=ref.T_rig_cam, grid_step_px=grid_step_px, rays_from=cr.model)
        out.append(ModelSigma(ref.label, ref.weight, u,
                              _offset_px(cal, cam, ref, mode=mode, distance_m=distance_m,
                                                         grid_step_px=grid_step_px)))
    return out


def combined_sigma(maps: list[ModelSigma]) -> np.ndarray:
    """The whole-image σ the verdict judges (H', W') px: at each node the radius about the
    calibrated projection that holds 68.3 % of the models' evidence-weighted mixture
    (``calib/model_average.py``); NaN where the calibrated model (the first map) gives no σ, inf
    where the models that project the node hold less than that mass."""
    s = mixture_radius([m.weight for m in maps], [m.offset_px for m in maps], [m.sigma_px for m in maps])
    return np.where(np.isfinite(maps[0].sigma_px), s, np.nan)


#: where :func:`assess_calibration` records the distance and grid of the σ it judged
SIGMA_MAP_KEY = "uncertainty_map"


@dataclass(frozen=True)
class JudgedSigma:
    """The σ map the ``uncertainty`` check judges, as the report and the recording show it.

    ``grid`` the pixel grid (H', W'); ``sigma_px`` (H', W') px: :func:`combined_sigma` of ``maps``
    inside the image circle, NaN outside it and where the calibrated model maps no ray;
    ``source`` (H', W') int: the index into ``maps`` of the model whose spread the radius holds
    there (the most weight beyond it, :func:`mass_beyond`; -1 where NaN); ``inside`` (H', W')
    bool: the image circle's nodes; ``maps`` the models (:func:`whole_image_uncertainty`)."""

    grid: PixelGrid
    sigma_px: np.ndarray
    source: np.ndarray
    inside: np.ndarray
    maps: list[ModelSigma]

    @property
    def labels(self) -> list[str]:
        return [m.label for m in self.maps]

    def worst(self) -> tuple[float, str | None]:
        """The largest σ (px; NaN when none is known) and the label of the model whose spread the
        radius holds there."""
        if not np.isfinite(self.sigma_px).any() and not np.isinf(self.sigma_px).any():
            return float("nan"), None
        iy, ix = np.unravel_index(int(np.nanargmax(self.sigma_px)), self.sigma_px.shape)
        return float(self.sigma_px[iy, ix]), self.maps[int(self.source[iy, ix])].label

    def largest_by_model(self) -> dict[str, float]:
        """Each model's largest σ inside the image circle (px; NaN when it has none)."""
        return {m.label: _nanmax(np.where(self.inside, m.sigma_px, np.nan)) for m in self.maps}

    def largest_offset_by_model(self) -> dict[str, float]:
        """Each model's largest distance from the calibrated projection inside the image circle (px)."""
        return {m.label: _nanmax(np.where(self.inside, m.offset_px, np.nan)) for m in self.maps}


def judged_sigma(cal: Calibration, cam: str, maps: list[ModelSigma]) -> JudgedSigma:
    """The σ the ``uncertainty`` check judges from ``maps`` (:func:`whole_image_uncertainty`)."""
    grid = maps[0].uncertainty.grid
    # a circular fisheye's dark surround holds no ray of the scene: judged inside its circle
    inside = inside_image_circle(cal, cam, grid)
    s = np.where(inside, combined_sigma(maps), np.nan)
    source = np.where(np.isnan(s), -1, np.argmax(np.stack([mass_beyond(m, s) for m in maps]), axis=0))
    return JudgedSigma(grid, s, source, inside, maps)


def mass_beyond(m: ModelSigma, radius_px: np.ndarray) -> np.ndarray:
    """The weight of ``m`` that lies beyond ``radius_px`` of the calibrated projection (H', W'):
    all of it where ``m`` projects no ray (the model whose spread the radius holds has the most)."""
    inside = folded_normal_mass(np.where(np.isfinite(radius_px), radius_px, 0.0), m.offset_px, m.sigma_px)
    return m.weight * np.where(np.isfinite(inside) & np.isfinite(radius_px), 1.0 - inside, 1.0)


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
