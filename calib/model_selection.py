"""The camera model chosen from the data (``--model auto``): the smallest model the corners support.

Candidates (:func:`candidates`): pinhole-opencv with nested distortion terms (none; k1; k1 k2;
k1 k2 k3; k1 k2 p1 p2; k1 k2 p1 p2 k3), and — when the lens may be wide (below) — Kannala–Brandt
with k1, k1 k2, k1…k3, k1…k4, the unified (omnidir) model with k1 k2 and with k1 k2 p1 p2, double
sphere and EUCM; and, for a candidate refused only for unsupported terms, the same candidate with
those held at zero (a tangential term alone, e.g. ``k1 k2 p1 (p2 = 0)``; a radial polynomial keeps
its lower orders). Every candidate is solved by the same bundle adjustment as a fixed model:

1. the *reference* fits, with the caller's outlier rule: pinhole-opencv k1 k2 p1 p2 k3 from
   scratch with :func:`~rigcal.calib.rig_from_boards.calibrate_rig`, and, when the lens may be
   wide, each wide class (Kannala–Brandt k1…k4, the unified model, double sphere, EUCM) from two
   starts: the wide start (``calib/wide_init.py``, Scaramuzza et al. 2006, what an explicit
   ``--model`` of the class solves) and a model converted from another class's fit (matched to
   its projection, its poses: the unified, double-sphere and EUCM models from the Kannala–Brandt
   wide-start fit, Kannala–Brandt from the best of those three). Of the two the one with the
   lower sum of squares on the corners both kept is the class's reference (a wide lens's cost
   has more than one minimum: a 200° double sphere converted from Kannala–Brandt lands in one
   at ξ 0.25 where the wide start finds the lens at ξ −0.18); the record names the start that
   won (``start``) and both starts' RMS on those corners (``starts``);
2. the common corner set: the inliers of the reference fit that keeps the most corners (within
   1 %, the lower RMS), in the views every class could start; every candidate is scored on
   exactly these corners;
3. the score is the Bayesian information criterion of Gaussian residuals with a known variance,
   ``BIC = Σ_cameras SSR / σ² + k ln n`` (Schwarz 1978): SSR a camera's sum of squared residuals
   (px²), n its residual coordinates, k its free intrinsics, and σ² per coordinate estimated from
   the reference fit over the common set, ``σ² = SSR_ref / (n − k_ref − 6 V)`` (V views: the
   board poses' share);
4. the candidates of the reference's own class are refitted on that set without rejection,
   started from the reference (terms they lack removed, or held at zero), in the order of the
   score the reference's covariance predicts for them — the sum of squares rises by the Wald
   statistic vᵀ Σ⁻¹ v of the terms left out — until the prediction lies
   :data:`PREDICTION_MARGIN` above the best candidate accepted so far; those left are recorded
   with the predicted score (a pinhole lens costs the reference, one or two refits and the last
   bundle); the other classes' candidates are all refitted;
5. a candidate is rejected when its solve fails (no convergence, a start the model refuses),
   when its RMS exceeds :data:`CANNOT_FIT_RATIO` times the best candidate's (it cannot fit the
   lens), or when a camera's fit keeps a term that
   :func:`~rigcal.calib.identifiability.unsupported_terms` rejects (the verdict's identifiability
   check: σ above the value, or correlated beyond 0.99); of the others the lowest BIC is chosen.
   When every candidate is rejected the lowest score is kept and the record says so
   (``fallback``), for the verdict to fail it.

One model for every camera of a rig (its score sums the cameras'; one model keeps the result
solvable again by the fixed-model solver, and ``solve`` holds its options); the result is one
last joint bundle of the chosen model over every corner with the caller's outlier rule, started
from the candidate's fit (the reference itself when it is chosen).

The lens may be wide (:func:`wide_reason`) when the pinhole reference fails, puts a corner more
than :data:`WIDE_ANGLE_DEG` off the axis, or leaves an RMS above :data:`WIDE_RMS_PX`; otherwise
the wide classes are not tried (a pinhole lens is not made slower by fisheye fits it would not
choose). The share of corners the pinhole fit rejects is no sign: rendered and real detections
alike leave a tenth of them beyond 4 robust σ on a lens the pinhole holds.

The record of the choice is stored in ``cal.extra["model_selection"]``
(:func:`selection_summary` reads it, :func:`selection_lines` prints it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .bundle import BoardObservation, bundle_adjust
from .calibration import Calibration
from .errors import InputError, RigcalError
from .identifiability import unsupported_terms
from .model_average import bic as information_criterion
from .model_average import residual_variance
from .models.base import CameraModel, model_class
from .models.pinhole import PinholeOpenCV
from .rig_from_boards import (
    MIN_CORNERS,
    CalibrationOptions,
    DetectionLike,
    _to_calibration,
    calibrate_rig,
    convergence_checks,
)
from .trace import NULL_TRACE, Trace
from .uncertainty import camera_covariance
from .wide_init import WIDE_MODELS

#: the value of ``--model`` that chooses the model from the data
AUTO = "auto"
#: the name of the score in the record and the printout
RULE = "BIC"
#: a candidate whose RMS exceeds this multiple of the best candidate's cannot fit the lens
CANNOT_FIT_RATIO = 1.5
#: a pinhole fit that puts a corner further off the axis than this (degrees) may be a wide lens
WIDE_ANGLE_DEG = 60.0
#: a pinhole fit with an RMS above this (px) is far above any detector's noise
WIDE_RMS_PX = 1.0
#: a candidate's refit for its score stops at this relative cost drop: the score needs the sum of
#: squares to a few digits, not to rounding
SCORE_FTOL = 1e-10
#: a candidate of the reference's class whose score, predicted from the reference's covariance,
#: lies this far above the best accepted candidate's is not refitted (BIC units: a prediction
#: error of this size is far beyond that of the Wald statistic for terms near zero)
PREDICTION_MARGIN = 10.0
#: two reference fits whose corner counts differ by less than this fraction keep the same corners
SAME_CORNERS_FRACTION = 0.01

PINHOLE_TERM_SETS: tuple[tuple[str, ...], ...] = (
    (), ("k1",), ("k1", "k2"), ("k1", "k2", "k3"), ("k1", "k2", "p1", "p2"), ("k1", "k2", "p1", "p2", "k3"),
)
KB_TERMS = ("k1", "k2", "k3", "k4")
_KB = "kannala-brandt"


@dataclass(frozen=True)
class Candidate:
    """One model a camera may be given: ``label`` as printed (``"pinhole-opencv k1 k2"``), the
    registered ``model`` with its structural ``model_options``, the ``terms`` it estimates, the
    terms it holds at zero (``zero``), and its ``family`` (``pinhole`` or ``wide``)."""

    label: str
    model: str
    model_options: Mapping[str, Any]
    terms: tuple[str, ...]
    zero: tuple[str, ...] = ()
    family: str = "pinhole"


def _pinhole(terms: tuple[str, ...]) -> Candidate:
    return Candidate(" ".join(("pinhole-opencv", *terms)) if terms else "pinhole-opencv (no distortion)",
                     "pinhole-opencv", {"distortion": list(terms)}, terms)


def candidates(wide: bool) -> list[Candidate]:
    """The candidates in the order they are listed: pinhole-opencv's nested term sets, then (with
    ``wide``) Kannala–Brandt's, the unified model's, double sphere and EUCM. The first candidate
    of each model class is its reference (the largest of the class)."""
    out = [_pinhole(t) for t in reversed(PINHOLE_TERM_SETS)]
    if wide:
        for n in range(4, 0, -1):
            kept = KB_TERMS[:n]
            out.append(Candidate(" ".join(("kannala-brandt", *kept)), "kannala-brandt", {}, kept,
                                 KB_TERMS[n:], "wide"))
        out.append(Candidate("omnidir k1 k2 p1 p2", "omnidir", {}, ("k1", "k2", "p1", "p2"), (), "wide"))
        out.append(Candidate("omnidir k1 k2", "omnidir", {}, ("k1", "k2"), ("p1", "p2"), "wide"))
        out.append(Candidate("double-sphere", "double-sphere", {}, (), (), "wide"))
        out.append(Candidate("eucm", "eucm", {}, (), (), "wide"))
    return out


@dataclass
class CandidateScore:
    """A candidate's fit on the common corners, over the cameras: ``rms_px``, ``params`` (free
    intrinsics k), ``points`` (corners), ``bic`` (None when it did not solve), ``rejected`` (why;
    None when it may be chosen), the ``unsupported`` terms among the reasons, and for a wide
    class the ``start`` its reference fit came from with every start's RMS (``starts``, px, on
    the corners the starts' fits both kept; None: that start did not solve)."""

    label: str
    model: str
    terms: tuple[str, ...]
    family: str
    rms_px: float = float("nan")
    params: int = 0
    points: int = 0
    bic: float | None = None
    rejected: str | None = None
    unsupported: tuple[str, ...] = ()
    predicted: float | None = None
    start: str | None = None
    starts: dict[str, float | None] = field(default_factory=dict)

    def to_dict(self, best_bic: float | None) -> dict[str, Any]:
        score = self.bic if self.bic is not None else self.predicted
        return {
            "label": self.label, "model": self.model, "terms": list(self.terms), "family": self.family,
            "rms_px": _num(self.rms_px), "params": self.params, "points": self.points,
            "score": _num(score), "predicted": self.bic is None and self.predicted is not None,
            "delta": None if score is None or best_bic is None else float(score - best_bic),
            "rejected": self.rejected, "start": self.start,
            "starts": {k: _num(v) for k, v in self.starts.items()},
        }


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass
class _Fit:
    """A candidate's joint fit (or why it has none); for a wide class's reference, the ``start``
    it came from and every start's RMS on the corners their fits both kept (``starts``, px)."""

    candidate: Candidate
    cal: Calibration | None = None
    error: str | None = None
    start: str | None = None
    starts: dict[str, float | None] = field(default_factory=dict)


@dataclass
class _Problem:
    """The usable corners of every camera, indexed as :func:`calibrate_rig` indexes views."""

    detections: dict[str, dict[Any, DetectionLike]]
    sizes: Mapping[str, tuple[int, int]]
    view_keys: list[Any]
    cams: list[str] = field(default_factory=list)

    @classmethod
    def of(cls, detections: Mapping[str, Mapping[Any, DetectionLike]],
           sizes: Mapping[str, tuple[int, int]]) -> _Problem:
        usable = {c: {v: d for v, d in detections[c].items() if d is not None and len(d.ids) >= MIN_CORNERS}
                  for c in detections}
        keys = sorted({v for c in usable for v in usable[c]}, key=lambda k: (str(type(k)), k))
        return cls(usable, sizes, keys, list(usable))

    def observations(self, drop: set[tuple[str, str, int]] | None = None,
                     views: set[str] | None = None) -> list[BoardObservation]:
        """Every usable corner as the bundle's observations, less the ``(camera, view, id)`` in
        ``drop``, of the views named in ``views`` (None: all)."""
        out = []
        for vi, v in enumerate(self.view_keys):
            if views is not None and str(v) not in views:
                continue
            for c in self.cams:
                d = self.detections[c].get(v)
                if d is None:
                    continue
                ids = np.asarray(d.ids)
                keep = np.ones(len(ids), bool)
                if drop:
                    keep = np.array([(c, str(v), int(i)) not in drop for i in ids], bool)
                if keep.sum() >= MIN_CORNERS:
                    out.append(BoardObservation(c, vi, ids[keep], np.asarray(d.q)[keep], np.asarray(d.p_board)[keep]))
        return out


def _outlier_set(cal: Calibration) -> set[tuple[str, str, int]]:
    return {(o.camera, o.view, int(o.corner_id)) for o in cal.outliers}


def _points(cal: Calibration, cam: str) -> int:
    return int(sum(v.points.get(cam, 0) for v in cal.views))


def _views(cal: Calibration, cam: str) -> int:
    return int(sum(1 for v in cal.views if v.points.get(cam, 0) > 0))


def _free(model: CameraModel, cand: Candidate, options: CalibrationOptions) -> list[str]:
    """The parameters that move: the caller's ``fix`` (names the candidate lacks are absent, that
    is zero, already) and the candidate's zero terms held."""
    held = set(options.fix) | set(cand.zero)
    return [n for n in model.param_names if n not in held]


def _ties(options: CalibrationOptions) -> dict[str, tuple[str, float]]:
    return {"fy": ("fx", 1.0 / options.aspect_ratio)} if options.fix_aspect_ratio else {}


def _free_count(model: CameraModel, cand: Candidate, options: CalibrationOptions) -> int:
    n = len(_free(model, cand, options))
    return n - 1 if options.fix_aspect_ratio and "fy" in _free(model, cand, options) else n


def _start(ref: CameraModel, cand: Candidate) -> CameraModel:
    """The candidate's start from its class's reference fit: terms it lacks removed (pinhole) or
    set to zero (held there)."""
    values = ref.params_dict()
    if cand.model == "pinhole-opencv":
        terms = list(cand.model_options["distortion"])
        kept = {n: 0.0 if n in cand.zero else values.get(n, 0.0) for n in ("fx", "fy", "cx", "cy", *terms)}
        return PinholeOpenCV.from_values(ref.image_size, kept, distortion=terms)
    for n in cand.zero:
        values[n] = 0.0
    return type(ref).from_values(ref.image_size, values, **ref.options())


#: the start of a wide class converted from another class's fit: ξ, α, β of a lens between the
#: equidistant and the stereographic, and the focal length in the class's own scale (a multiple
#: of the source's focal length on the axis)
_CONVERTED_START = {
    "kannala-brandt": {"scale": 1.0},
    "omnidir": {"xi": 1.0, "scale": 2.0},
    "double-sphere": {"xi": 0.0, "alpha": 0.5, "scale": 1.0},
    "eucm": {"alpha": 0.5, "beta": 1.0, "scale": 1.0},
}
#: the name of the start from ``calib/wide_init.py`` in the record
WIDE_START = "wide start"
#: two starts whose sums of squares on the same corners differ by less than this fraction reached
#: the same minimum (the bundle's own tolerance); the wide start is then kept
SAME_MINIMUM = 1e-6


def _converted_name(source: str) -> str:
    return f"converted from {source}"


def _axis_focal_px(model: CameraModel) -> tuple[float, float]:
    """(fx, fy) of ``model`` on its axis (px per radian of a ray 1e-4 rad off it): for
    Kannala–Brandt and EUCM fx, fy; for the unified model and double sphere fx / (1 + ξ)."""
    eps = 1e-4
    c, n = math.cos(eps), math.sin(eps)
    q = model.project(np.array([[0.0, 0.0, 1.0], [n, 0.0, c], [0.0, n, c]]))
    return float((q[1, 0] - q[0, 0]) / eps), float((q[2, 1] - q[0, 1]) / eps)


def _converted(ref: CameraModel, cand: Candidate, angle_max_rad: float) -> CameraModel:
    """A model of ``cand``'s class whose projection matches ``ref``'s (another wide class's fit)
    on the rays up to ``angle_max_rad`` off the axis: least squares in pixels over its intrinsics
    (the terms ``cand`` holds at zero left there). ModelInputError when no valid model matches."""
    from scipy.optimize import least_squares

    from .errors import ModelInputError

    th, ph = np.meshgrid(np.linspace(0.0, angle_max_rad, 13)[1:], np.linspace(0, 2 * np.pi, 12, endpoint=False))
    rays = np.column_stack([(np.sin(th) * np.cos(ph)).ravel(), (np.sin(th) * np.sin(ph)).ravel(), np.cos(th).ravel()])
    q = ref.project(rays)
    keep = np.all(np.isfinite(q), axis=1)
    rays, q = rays[keep], q[keep]
    start = dict(_CONVERTED_START[cand.model])
    scale = start.pop("scale")
    cls = model_class(cand.model)
    values = {n: 0.0 for n in cls.example().param_names if n != "s"}
    fx, fy = _axis_focal_px(ref)
    values.update(start, fx=scale * fx, fy=scale * fy, cx=ref.param("cx"), cy=ref.param("cy"))
    names = [n for n in values if n not in cand.zero]

    def build(x: np.ndarray) -> CameraModel:
        return cls.from_values(ref.image_size, values | dict(zip(names, x)))

    def residual(x: np.ndarray) -> np.ndarray:
        try:
            r = (build(x).project(rays) - q).ravel()
        except ModelInputError:
            return np.full(2 * len(q), 1e3)
        return np.where(np.isfinite(r), r, 1e3)

    fit = least_squares(residual, np.array([values[n] for n in names]), x_scale="jac", max_nfev=200)
    model = build(fit.x)
    if not np.sqrt(np.mean(residual(fit.x) ** 2)) < WIDE_RMS_PX:
        raise ModelInputError(f"{cand.model} cannot match the {ref.name} fit within {WIDE_RMS_PX} px")
    return model


def _converted_fit(problem: _Problem, cand: Candidate, source: _Fit, options: CalibrationOptions,
                   board: np.ndarray) -> _Fit:
    """``cand``'s class started from another class's reference fit ``source`` (its poses, and a
    model matched to its projection) and solved over every corner of ``source``'s views with the
    caller's outlier rule; ``board`` (M, 3) the board's outer points (metres) whose largest angle
    off the axis bounds the rays matched. The fit has an error when the start fails or the bundle
    does not converge to the lens from it."""
    name = _converted_name(source.candidate.model)
    try:
        angle = math.radians(min(_largest_off_axis_deg(source.cal, board) + 5.0, 120.0))
        models = {c: _converted(source.cal.cameras[c].model, cand, angle) for c in problem.cams}
        obs = problem.observations(views={v.name for v in source.cal.views})
        cal = _refit(problem, cand, source.cal, source.cal, obs, options, options.outliers, models=models)
    except (RigcalError, ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
        return _Fit(cand, error=f"did not solve from the start {name}: {e}", start=name)
    if not all(ch.passed for ch in cal.checks):
        return _Fit(cand, error=f"did not converge to the lens from the start {name}", start=name)
    if source.cal.extra.get("skipped_views"):
        cal.extra["skipped_views"] = source.cal.extra["skipped_views"]
    return _Fit(cand, cal, start=name)


def _sum_of_squares(problem: _Problem, cal: Calibration, obs: list[BoardObservation]) -> float:
    """The sum of squared reprojection errors (px²) of ``cal``'s cameras and board poses over
    ``obs`` (inf when a corner does not project)."""
    from .geometry import invert_T, transform_points

    poses = {v.name: v.T_rig_board for v in cal.views}
    total = 0.0
    for o in obs:
        cam = cal.cameras[o.camera]
        T = invert_T(cam.T_rig_cam) @ poses[str(problem.view_keys[o.view])]
        r = cam.model.project(transform_points(T, o.p_board)) - o.q
        total += float(np.sum(r * r))
    return total if math.isfinite(total) else math.inf


def _lower_cost(problem: _Problem, fits: list[_Fit]) -> _Fit:
    """Of one class's reference fits from different starts, the one with the lower sum of squares
    on the corners every solved one kept (the wide start when they are within
    :data:`SAME_MINIMUM` of each other: the same minimum), with every start's RMS there recorded;
    the first fit's error when none solved."""
    solved = [f for f in fits if f.cal is not None]
    starts: dict[str, float | None] = {f.start: None for f in fits if f.start is not None}
    if not solved:
        return replace(fits[0], error="; ".join(f.error for f in fits if f.error), starts=starts)
    views = set.intersection(*({v.name for v in f.cal.views} for f in solved))
    drop = set().union(*(_outlier_set(f.cal) for f in solved))
    obs = problem.observations(drop, views)
    n = sum(len(o.ids) for o in obs)  # RMS per corner, as the fits' own
    cost = {id(f): _sum_of_squares(problem, f.cal, obs) for f in solved}
    for f in solved:
        starts[f.start] = math.sqrt(cost[id(f)] / n) if n and math.isfinite(cost[id(f)]) else None
    low = min(cost.values())
    same = [f for f in solved if cost[id(f)] <= low * (1.0 + SAME_MINIMUM)]
    best = next((f for f in same if f.start == WIDE_START), same[0])
    return replace(best, starts=starts)


def _reference(problem: _Problem, cand: Candidate, options: CalibrationOptions, trace: Trace) -> _Fit:
    """The class's largest candidate solved from scratch with the caller's outlier rule (a wide
    class from the wide start, named in ``start``)."""
    opts = replace(options, model=cand.model, model_options=dict(cand.model_options),
                   fix=[*options.fix, *cand.zero])
    start = WIDE_START if cand.model in WIDE_MODELS else None
    try:
        cal = calibrate_rig(problem.detections, problem.sizes, opts, trace=trace)
    except (RigcalError, ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
        return _Fit(cand, error=f"did not solve: {e}", start=start)
    if not math.isfinite(cal.residuals.rms_px):
        return _Fit(cand, error="did not solve: the residuals are not finite", start=start)
    return _Fit(cand, cal, start=start)


def _refit(problem: _Problem, cand: Candidate, start: Calibration, poses_from: Calibration,
           obs: list[BoardObservation], options: CalibrationOptions, outliers: str,
           models: Mapping[str, CameraModel] | None = None, ftol: float | None = None) -> Calibration:
    """``cand`` solved by one joint bundle over ``obs``, started from ``start``'s models (or
    ``models``) and ``poses_from``'s camera and board poses; ``ftol`` as :func:`bundle_adjust`'s."""
    m0 = dict(models) if models else {c: _start(start.cameras[c].model, cand) for c in problem.cams}
    by_name = {v.name: v.T_rig_board for v in poses_from.views}
    poses = {vi: by_name[str(v)] for vi, v in enumerate(problem.view_keys) if str(v) in by_name}
    obs = [o for o in obs if o.view in poses]
    result = bundle_adjust(
        m0, {c: poses_from.cameras[c].T_rig_cam for c in problem.cams}, poses, obs,
        free={c: _free(m0[c], cand, options) for c in problem.cams},
        ties={c: _ties(options) for c in problem.cams},
        outliers=outliers, outlier_k=options.outlier_k, max_iterations=options.max_iterations,
        **({} if ftol is None else {"ftol": ftol}),
    )
    cal = _to_calibration(result, problem.cams, problem.view_keys, _solved_options(options, cand))
    if cand.model in WIDE_MODELS:  # as calibrate_rig checks a wide model's bundle
        cal.checks.extend(convergence_checks(result, problem.cams))
    return cal


def wide_reason(ref: _Fit, board: np.ndarray) -> str | None:
    """Why the wide models are tried after the pinhole reference ``ref`` (None: they are not);
    ``board`` (M, 3) the board's outer points (metres) whose angles off the axis are measured."""
    if ref.cal is None:
        return f"the pinhole fit {ref.error}"
    cal = ref.cal
    if cal.residuals.rms_px > WIDE_RMS_PX:
        return f"the pinhole fit leaves {cal.residuals.rms_px:.2f} px RMS (> {WIDE_RMS_PX} px)"
    angle = _largest_off_axis_deg(cal, board)
    if angle > WIDE_ANGLE_DEG:
        return f"corners lie {angle:.0f}° off the axis (> {WIDE_ANGLE_DEG:.0f}°)"
    return None


def _largest_off_axis_deg(cal: Calibration, corners: np.ndarray) -> float:
    """The largest angle between a camera's axis and the board's outer points ``corners`` (M, 3)
    in the views it saw (degrees)."""
    best = 0.0
    for c, cam in cal.cameras.items():
        T_cam_rig = np.linalg.inv(cam.T_rig_cam)
        for v in cal.views:
            if v.points.get(c, 0) <= 0:
                continue
            p = corners @ (T_cam_rig @ v.T_rig_board)[:3, :3].T + (T_cam_rig @ v.T_rig_board)[:3, 3]
            ang = np.degrees(np.arctan2(np.linalg.norm(p[:, :2], axis=1), p[:, 2]))
            best = max(best, float(ang.max()))
    return best


def _extent(problem: _Problem) -> np.ndarray:
    """The board points' bounding corners (4, 3), metres, from every detection."""
    p = np.concatenate([np.asarray(d.p_board, float) for c in problem.cams for d in problem.detections[c].values()])
    lo, hi = p.min(axis=0), p.max(axis=0)
    return np.array([[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [lo[0], hi[1], hi[2]], [hi[0], hi[1], hi[2]]])


def _score(fit: _Fit, cams: list[str], options: CalibrationOptions, sigma2: Mapping[str, float]) -> CandidateScore:
    """The candidate's BIC summed over the cameras, its RMS, free intrinsics and corners over
    them, and why it is rejected when a camera's fit keeps a term the data do not support."""
    cand = fit.candidate
    s = CandidateScore(cand.label, cand.model, cand.terms, cand.family)
    if fit.cal is None:
        s.rejected = fit.error
        return s
    sse, bic, reasons = 0.0, 0.0, []
    for cam in cams:
        res = fit.cal.cameras[cam]
        n_pts, k = _points(fit.cal, cam), _free_count(res.model, cand, options)
        if not math.isfinite(res.rms_px) or n_pts == 0:
            s.rejected = f"did not solve: no finite residuals of {cam}"
            return s
        sse += res.rms_px**2 * n_pts
        bic += information_criterion(res.rms_px**2 * n_pts / sigma2[cam], k, 2 * n_pts)
        s.params += k
        s.points += n_pts
        where = f"{cam}: " if len(cams) > 1 else ""
        try:
            cov = camera_covariance(fit.cal, cam)
        except InputError:
            reasons.append(f"{where}no covariance (the fit is singular)")
            continue
        values = res.model.params_dict()
        bad = unsupported_terms(cov.names, values, cov.matrix)
        reasons += [where + _why(b, values, cov) for b in bad]
        s.unsupported += tuple(b.name for b in bad if b.name not in s.unsupported)
    s.rms_px, s.bic = math.sqrt(sse / s.points), float(bic)
    s.rejected = "; ".join(reasons) or None
    return s


def _why(b: Any, values: Mapping[str, float], cov: Any) -> str:
    if b.partner is None and b.name in values:
        i = cov.names.index(b.name)
        sig = math.sqrt(max(float(cov.matrix[i, i]), 0.0))
        return f"{b.name} unsupported: σ {sig:.2g} > |{values[b.name]:.2g}|"
    return f"{b.name} unsupported: {b.reason}"


def _scored_fit(problem: _Problem, cand: Candidate, base: _Fit, common: list[BoardObservation],
                options: CalibrationOptions) -> _Fit:
    """``cand`` refitted on the common corners without rejection, started from ``base``."""
    if base.cal is None:
        return _Fit(cand, error=base.error)
    try:
        return _Fit(cand, _refit(problem, cand, base.cal, base.cal, common, options, "keep", ftol=SCORE_FTOL))
    except (RigcalError, ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
        return _Fit(cand, error=f"did not solve: {e}")


def _without(cand: Candidate, score: CandidateScore, known: list[Candidate]) -> Candidate | None:
    """``cand`` with the terms ``score`` found unsupported held at zero, when they are all among its
    estimated terms (not ξ, α, β), the radial terms left are the lowest orders (k1 … kn: a higher
    order without a lower one is not a smaller model) and no candidate of ``known`` already
    estimates the same terms. Tangential terms may be held one at a time (p2 = 0 keeps p1)."""
    bad = set(score.unsupported)
    if not bad or score.bic is None or not bad <= set(cand.terms):
        return None
    terms = tuple(t for t in cand.terms if t not in bad)
    order = list(cand.model_options.get("distortion") or (*cand.terms, *cand.zero))
    radial = [t for t in order if t.startswith("k")]
    kept_radial = [t for t in terms if t.startswith("k")]
    if kept_radial != radial[:len(kept_radial)]:  # a radial polynomial keeps its lower orders
        return None
    if any(k.model == cand.model and k.terms == terms for k in known):
        return None
    if cand.model == "pinhole-opencv":  # the radial terms left out, the tangential pair held
        tangential = any(t.startswith("p") for t in terms)
        present = [t for t in order if t in terms or (tangential and t.startswith("p"))]
        zero = tuple(t for t in present if t not in terms)
        name = " ".join(("pinhole-opencv", *terms))
        options: Mapping[str, Any] = {"distortion": present}
    else:
        zero = tuple(t for t in order if t not in terms)
        name = " ".join((cand.model, *terms))
        options = cand.model_options
    label = f"{name} ({', '.join(f'{t} = 0' for t in zero)})" if zero else name
    return Candidate(label, cand.model, options, terms, zero, cand.family)


def _predicted_delta(ref: _Fit, cand: Candidate, cams: list[str]) -> float | None:
    """BIC(cand) − BIC(ref) predicted from the reference fit alone (None when it cannot be): for a
    candidate of the reference's class whose terms are among the reference's, the sum of squares
    rises by the Wald statistic vᵀ Σ⁻¹ v of the terms it leaves out (or holds at zero), in units of
    the noise variance the covariance is scaled by, and the penalty falls by their count × ln n."""
    if ref.cal is None or cand.model != ref.candidate.model or not set(cand.terms) <= set(ref.candidate.terms):
        return None
    dropped = [t for t in ref.candidate.terms if t not in cand.terms]
    total = 0.0
    try:
        for c in cams:
            cov = camera_covariance(ref.cal, c)
            idx = [cov.names.index(t) for t in dropped if t in cov.names]
            v = np.array([ref.cal.cameras[c].model.param(cov.names[i]) for i in idx])
            wald = float(v @ np.linalg.solve(cov.matrix[np.ix_(idx, idx)], v)) if idx else 0.0
            total += wald - len(idx) * math.log(2 * _points(ref.cal, c))
    except (InputError, np.linalg.LinAlgError):
        return None
    return total if math.isfinite(total) else None


def _predicted_score(cand: Candidate, predicted: float, best: float, ref: _Fit, cams: list[str],
                     options: CalibrationOptions) -> CandidateScore:
    """The record of a candidate left unfitted: its predicted score and why it was not refitted."""
    s = CandidateScore(cand.label, cand.model, cand.terms, cand.family, bic=None, predicted=float(predicted))
    s.points = sum(_points(ref.cal, c) for c in cams)
    s.params = sum(_free_count(_start(ref.cal.cameras[c].model, cand), cand, options) for c in cams)
    s.rejected = (f"not refitted: its score predicted from the {ref.candidate.label} fit is "
                  f"{predicted - best:+.1f} above the best candidate's (margin {PREDICTION_MARGIN:g})")
    return s


def _with_start(score: CandidateScore, refs: Mapping[str, _Fit]) -> CandidateScore:
    """``score`` with the start its class's reference fit came from (every candidate of a class is
    refitted from that reference)."""
    ref = refs.get(score.model)
    if ref is not None:
        score.start, score.starts = ref.start, dict(ref.starts)
    return score


def _solved_options(options: CalibrationOptions, cand: Candidate) -> CalibrationOptions:
    """The fixed-model options the chosen candidate is solved with (what solving again repeats)."""
    return replace(options, model=cand.model, model_options=dict(cand.model_options),
                   fix=[*options.fix, *(z for z in cand.zero if z not in options.fix)])


def select_model(
    detections: Mapping[str, Mapping[Any, DetectionLike]],
    image_sizes: Mapping[str, tuple[int, int]],
    options: CalibrationOptions | None = None,
    *,
    wide: str = "auto",
    trace: Trace = NULL_TRACE,
) -> Calibration:
    """Calibrate ``detections[camera][view]`` with the model the data support (module text);
    ``options`` as for :func:`calibrate_rig` (its ``model`` and ``model_options`` are not used);
    ``wide``: ``auto`` (the wide models when the pinhole fit says the lens may be wide), ``always``
    or ``never``.

    One model for every camera of a rig: its score is the sum of the cameras' scores, and it is
    rejected when any camera's fit keeps an unsupported term. (One model keeps the result solvable
    again by the fixed-model solver: ``solve`` holds the chosen model's options.) The result's
    ``extra["model_selection"]`` records the choice and every candidate with its score.
    """
    if wide not in ("auto", "always", "never"):
        raise InputError(f"wide must be auto, always or never, got {wide!r}")
    options = options or CalibrationOptions()
    problem = _Problem.of(detections, image_sizes)

    pinhole = candidates(False)[0]
    trace.progress(0, 3, "model choice: the pinhole reference fit")
    refs = {pinhole.model: _reference(problem, pinhole, options, trace)}
    board = _extent(problem)
    why_wide = None if wide == "never" else ("asked for" if wide == "always"
                                            else wide_reason(refs[pinhole.model], board))
    cands = candidates(why_wide is not None)
    for cand in cands:
        if cand.model in refs:
            continue
        trace.progress(1, 3, f"model choice: the {cand.model} reference fit")
        fits = [_reference(problem, cand, options, trace)]
        kb = refs.get(_KB)
        if cand.model != _KB and cand.model in _CONVERTED_START and kb is not None and kb.cal is not None:
            fits.insert(0, _converted_fit(problem, cand, kb, options, board))
        refs[cand.model] = _lower_cost(problem, fits) if cand.model in WIDE_MODELS else fits[0]
    others = [f for m, f in refs.items() if m in WIDE_MODELS and m != _KB and f.cal is not None]
    if _KB in refs and others:  # Kannala–Brandt also from the best of the classes it started
        source = _best(others)
        trace.progress(1, 3, f"model choice: the {_KB} reference fit from the {source.candidate.model} fit")
        kb = refs[_KB]
        refs[_KB] = _lower_cost(problem, [_converted_fit(problem, kb.candidate, source, options, board), kb])
    solved = [f for f in refs.values() if f.cal is not None]
    if not solved:
        raise _no_candidate(refs)
    ref = _best(solved)
    # the same corners for every candidate: the reference's inliers, in the views every class
    # could start (a wide start leaves out views it cannot pose)
    started = set.intersection(*({v.name for v in f.cal.views} for f in solved))
    common = problem.observations(_outlier_set(ref.cal), started)

    trace.progress(2, 3, f"model choice: {len(cands)} candidates on the common corners")
    own = {v.name for v in ref.cal.views} <= started  # the reference's fit ended on exactly these corners

    def fit_of(cand: Candidate, base: _Fit) -> _Fit:
        return ref if own and cand == ref.candidate else _scored_fit(problem, cand, base, common, options)

    noise_fit = fit_of(ref.candidate, refs[ref.candidate.model])
    noise_cal = noise_fit.cal if noise_fit.cal is not None else ref.cal
    sigma2 = {}
    for cam in problem.cams:
        r = noise_cal.cameras[cam]
        n_pts = _points(noise_cal, cam)
        sigma2[cam] = residual_variance(r.rms_px, n_pts, _free_count(r.model, ref.candidate, options),
                                        _views(noise_cal, cam))

    fits: list[_Fit] = []
    scores: list[CandidateScore] = []
    known = list(cands)
    queue: list[tuple[float, Candidate, _Fit]] = []  # (predicted score, candidate, its start)

    def record(fit: _Fit) -> None:
        fits.append(fit)
        scores.append(_with_start(_score(fit, problem.cams, options, sigma2), refs))
        derived = _without(fit.candidate, scores[-1], known)  # refused only for unsupported terms
        if derived is not None and fit.cal is not None:
            known.append(derived)
            schedule(derived, fit)

    def schedule(cand: Candidate, base: _Fit) -> None:
        """Queue ``cand`` with the score the reference's covariance predicts, or refit it now."""
        pred = _predicted_delta(noise_fit, cand, problem.cams) if own and scores[0].bic is not None else None
        if pred is None:
            record(fit_of(cand, base))
        else:
            queue.append((scores[0].bic + pred, cand, base))

    record(noise_fit)
    for cand in cands:
        if cand != ref.candidate:
            schedule(cand, noise_fit if cand.model == ref.candidate.model else refs[cand.model])
    # the reference's own class in the order of the predicted score, until the prediction lies
    # PREDICTION_MARGIN above the best candidate accepted so far
    while queue:
        queue.sort(key=lambda e: e[0])
        pred, cand, base = queue.pop(0)
        accepted = [x.bic for x in scores if x.rejected is None and x.bic is not None]
        if accepted and pred > min(accepted) + PREDICTION_MARGIN:
            fits.append(_Fit(cand, error="not refitted"))
            scores.append(_with_start(_predicted_score(cand, pred, min(accepted), noise_fit, problem.cams, options),
                                      refs))
        else:
            record(fit_of(cand, base))
    cands = known
    finite = [s.rms_px for s in scores if s.bic is not None]
    best_rms = min(finite)
    for s in scores:
        if s.rejected is None and s.bic is not None and s.rms_px > CANNOT_FIT_RATIO * best_rms:
            s.rejected = f"cannot fit the lens: {s.rms_px:.3f} px RMS against {best_rms:.3f} px"
    ok = [s for s in scores if s.rejected is None and s.bic is not None]
    fallback = None
    if not ok:  # nothing passes: the lowest score, marked, for the verdict to fail
        ok = [s for s in scores if s.bic is not None]
        fallback = "every candidate was rejected: the lowest score is kept, with terms the data do not support"
    pick = min(ok, key=lambda s: s.bic)
    chosen = next(c for c in cands if c.label == pick.label)
    solved_with = _solved_options(options, chosen)

    trace.progress(3, 3, "model choice: the chosen model over every corner")
    if chosen == ref.candidate:
        cal = ref.cal
    else:
        fit = next(f for f in fits if f.candidate == chosen)
        cal = _refit(problem, chosen, fit.cal, refs[chosen.model].cal, problem.observations(), options,
                     options.outliers, models={c: fit.cal.cameras[c].model for c in problem.cams})
        skipped = refs[chosen.model].cal.extra.get("skipped_views")
        if skipped:
            cal.extra["skipped_views"] = skipped
    cal.solve.update(solved_with.to_dict())
    cal.extra["model_selection"] = {
        "rule": RULE, "chosen": chosen.label, "model": chosen.model, "terms": list(chosen.terms),
        "model_options": dict(chosen.model_options), "reference": ref.candidate.label, "wide": why_wide,
        "noise_px": {c: float(math.sqrt(v)) for c, v in sigma2.items()}, "fallback": fallback,
        "candidates": [s.to_dict(pick.bic) for s in scores],
    }
    return cal


def _best(fits: list[_Fit]) -> _Fit:
    """Of solved reference fits, the one that keeps the most corners (within
    :data:`SAME_CORNERS_FRACTION`, the lower RMS)."""
    most = max(f.cal.residuals.points for f in fits)
    return min((f for f in fits if f.cal.residuals.points >= (1.0 - SAME_CORNERS_FRACTION) * most),
               key=lambda f: f.cal.residuals.rms_px)


def _no_candidate(refs: Mapping[str, _Fit]) -> RigcalError:
    from .errors import DegenerateInputError

    reasons = "; ".join(f"{name}: {f.error}" for name, f in refs.items())
    return DegenerateInputError(f"no camera model could be fitted ({reasons}); capture more views of the board "
                                "at different tilts and distances")


def selection_summary(cal: Calibration) -> dict[str, Any] | None:
    """The model choice as plain data for ``--json`` and the file (None when the model was given):
    ``rule`` (BIC), the ``chosen`` label with its ``model``, ``terms`` and ``model_options``,
    ``reference`` (the fit the noise and the common corners come from), ``noise_px`` per camera,
    ``wide`` (why the wide models were tried, or None), ``fallback`` (None unless every candidate
    was rejected), and every candidate with its ``score``, ``delta`` from the chosen one,
    ``rms_px``, ``params`` (free intrinsics over the cameras), ``points``, why ``rejected``, and
    for a wide class the ``start`` its fit came from with every start's RMS (``starts``)."""
    rec = cal.extra.get("model_selection") if isinstance(cal.extra, dict) else None
    return dict(rec) if rec else None


def selection_lines(cal: Calibration, *, listed: int = 3) -> list[str]:
    """The printout of the choice (empty when the model was given): the chosen model and the rule,
    then the ``listed`` closest alternatives with their score difference and why they lost."""
    rec = selection_summary(cal)
    if not rec:
        return []
    noise = ", ".join(f"{c} {v:.3f} px" for c, v in rec["noise_px"].items())
    lines = [f"model: {rec['chosen']} chosen by {rec['rule']} (noise {noise})"]
    if rec.get("fallback"):
        lines.append(f"  {rec['fallback']}")
    if rec.get("wide"):
        lines.append(f"  wide-angle models tried: {rec['wide']}")
    mine = next((s for s in rec["candidates"] if s["label"] == rec["chosen"]), {})
    if mine.get("start") and len(mine.get("starts") or {}) > 1:
        rms = ", ".join(f"{k} {'no fit' if v is None else f'{v:.4f} px'}" for k, v in mine["starts"].items())
        lines.append(f"  start of the {rec['model']} fit: {mine['start']} (RMS on the corners every start's fit "
                     f"kept: {rms})")
    others = [s for s in rec["candidates"] if s["label"] != rec["chosen"]]
    others.sort(key=lambda s: (s["delta"] is None, s["delta"] if s["delta"] is not None else 0.0))
    for s in others[:listed]:
        score = "no score" if s["delta"] is None else f"{rec['rule']} {s['delta']:+.1f}"
        score += " predicted" if s.get("predicted") else ""
        rms = "" if s["rms_px"] is None else f", {s['rms_px']:.3f} px"
        lines.append(f"  rejected {s['label']} ({score}{rms}): {s['rejected'] or 'higher score'}")
    if len(others) > listed:
        lines.append(f"  and {len(others) - listed} more candidates (extra.model_selection of the file)")
    return lines


__all__ = ["AUTO", "Candidate", "CandidateScore", "candidates", "select_model",
           "selection_lines", "selection_summary", "wide_reason"]
