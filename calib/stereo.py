"""Binocular stereo calibration (seed 000 §10.5): the seven tasks and the three approaches.

Tasks: (1) intrinsics of each camera, (2) relative orientation, (3) rectification so that
epipolar lines are image rows (``calib/rectify.py``), (4) conjugate pairs by correlation along
rows (:func:`disparity`), (5) stereo intersection (``calib/triangulate.py``), (6) the baseline,
(7) absolute orientation into a frame the user gives (``calib/absolute_orientation.py``).

The calibration itself is one joint refinement of both cameras, their rig transform and every
board pose (``calibrate_rig``, the rig constraint). Beside it, the three approaches of §10.5
are computed from the same detections and compared:

1. ``relative_known_distances``: relative orientation from conjugate pairs alone, with unit
   baseline, then the baseline from known distances (the board's corner-to-corner distances);
2. ``relative_absolute_orientation``: the same unit-baseline relative orientation, then the
   absolute orientation with scale (Horn / Umeyama) of the triangulated corners to the board
   frame of each view (the frame the user gives), whose scale is the baseline;
3. ``exterior``: the exterior orientation of each camera in the board (world) frame from the
   single-camera calibrations, ``T_c1_c0 = T_c1_board T_board_c0`` averaged over the views.

Relative orientation (task 2) minimises the Sampson distance, in ideal pixels, of every
conjugate pair to the epipolar constraint u1ᵀ F u0 = 0 with F = K1⁻ᵀ [t]x R K0⁻¹, |t| = 1:

    r_i = u1ᵀ F u0 / sqrt((F u0)_1² + (F u0)_2² + (Fᵀ u1)_1² + (Fᵀ u1)_2²)            (R1)

started from the linear eight-point essential matrix of the normalised coordinates, decomposed
as E = U diag(1, 1, 0) Vᵀ, R = U W Vᵀ or U Wᵀ Vᵀ, t = ±U e3, chosen by positive depth.  (R2)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from .absolute_orientation import Similarity, absolute_orientation
from .calibration import Calibration
from .errors import DegenerateInputError, InputError
from .geometry import invert_T, make_T, rotation_angle, rotation_from_rvec, rvec_from_rotation, skew
from .init import homography, mean_transform
from .lsq import solve_least_squares
from .models.base import CameraModel
from .rectify import Rectification, rectify_any, rectify_points
from .rig_from_boards import MIN_CORNERS, CalibrationOptions, DetectionLike, calibrate_rig
from .trace import NULL_TRACE, Trace
from .triangulate import triangulate, triangulate_linear

#: views both cameras must share for the relative orientation
MIN_COMMON_VIEWS = 3
#: board planes whose vanishing lines are this close (degrees, normalised image) count as parallel;
#: about the tilt between the boards times max(w, h) / f — a few degrees of tilt — and above what
#: lens distortion alone gives parallel boards at different places (≈ 4° at k1 = −0.12)
PARALLEL_LIMIT_DEG = 8.0

APPROACHES = ("joint", "relative_known_distances", "relative_absolute_orientation", "exterior")


@dataclass
class Pairs:
    """Conjugate corners of one view: ``ids`` (N,), pixels ``q0``, ``q1`` (N, 2), board points (N, 3) m."""

    view: Any
    ids: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    p_board: np.ndarray


def conjugate_pairs(d0: Mapping[Any, DetectionLike], d1: Mapping[Any, DetectionLike],
                    min_corners: int = MIN_CORNERS) -> list[Pairs]:
    """Corners seen in the same view by both cameras, matched by id (views with ≥ ``min_corners``)."""
    out = []
    for v in d0:
        if v not in d1 or d0[v] is None or d1[v] is None:
            continue
        a, b = d0[v], d1[v]
        common, ia, ib = np.intersect1d(np.asarray(a.ids), np.asarray(b.ids), return_indices=True)
        if common.size < min_corners:
            continue
        out.append(Pairs(v, common, np.asarray(a.q, float)[ia], np.asarray(b.q, float)[ib],
                         np.asarray(a.p_board, float)[ia]))
    return out


def in_front(m0: CameraModel, m1: CameraModel, pairs: Sequence[Pairs], min_z: float = 0.05) -> list[Pairs]:
    """The pairs restricted to corners whose rays point forward in both cameras (z > ``min_z`` of
    a unit ray, i.e. less than ~87° off axis): the figures in ideal pixel coordinates need them.
    Views left with fewer than MIN_CORNERS corners are dropped."""
    out = []
    for p in pairs:
        _, d0 = m0.unproject(p.q0)
        _, d1 = m1.unproject(p.q1)
        ok = (d0[:, 2] / np.linalg.norm(d0, axis=1) > min_z) & (d1[:, 2] / np.linalg.norm(d1, axis=1) > min_z)
        if ok.sum() >= MIN_CORNERS:
            out.append(Pairs(p.view, p.ids[ok], p.q0[ok], p.q1[ok], p.p_board[ok]))
    return out


def check_board_tilts(dets: Mapping[Any, DetectionLike], image_size: tuple[int, int], camera: str) -> float:
    """Refuse views whose board planes are all parallel; returns the largest angle found (degrees).

    Parallel planes share their vanishing line l = H⁻ᵀ e3 (H: board → image homography), so
    the angle between the views' vanishing lines, in image coordinates centred and scaled by
    the image size, measures how differently the board was tilted (no intrinsics needed).
    """
    w, h = image_size
    s = float(max(w, h))
    C = np.array([[1 / s, 0, -(w - 1) / (2 * s)], [0, 1 / s, -(h - 1) / (2 * s)], [0, 0, 1]])
    lines = []
    for d in dets.values():
        if d is None or len(d.ids) < MIN_CORNERS or np.ptp(np.asarray(d.p_board)[:, 2]) > 0:
            continue
        H = C @ homography(np.asarray(d.p_board)[:, :2], np.asarray(d.q))
        lv = np.linalg.inv(H).T @ np.array([0.0, 0.0, 1.0])
        lines.append(lv / np.linalg.norm(lv))
    if len(lines) < 2:
        return 0.0
    L = np.array(lines)
    c = np.clip(np.abs(L @ L.T), -1.0, 1.0)
    worst = float(np.degrees(np.arccos(c.min())))
    if worst < PARALLEL_LIMIT_DEG:
        raise DegenerateInputError(
            f"camera {camera}: the board planes of all {len(lines)} views are parallel (vanishing lines within "
            f"{worst:.2f}°); the focal length and the relative orientation are not determined — capture views "
            "with the board tilted 20–40° about different axes (left/right and up/down)"
        )
    return worst


# --- relative orientation (task 2) ---------------------------------------------------------------

@dataclass
class RelativeOrientation:
    """``T_c1_c0`` (4, 4) with unit baseline, RMS Sampson distance (ideal px), σ of (rvec, 2 t-angles)."""

    T_c1_c0: np.ndarray
    rms_px: float
    sigma: np.ndarray
    pairs: int


def _normalised(model: CameraModel, q: np.ndarray, which: str) -> np.ndarray:
    o, d = model.unproject(q)
    if np.any(np.abs(o) > 0):
        raise InputError(f"the relative orientation needs central cameras; {which} is {model.name}")
    if np.any(d[:, 2] <= 1e-6):
        raise DegenerateInputError(f"{which}: conjugate points beyond 90° off the axis; drop them")
    return d / d[:, 2:3]


def _essential_linear(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    A = np.einsum("ni,nj->nij", x1, x0).reshape(-1, 9)
    _, _, Vt = np.linalg.svd(A)
    E = Vt[-1].reshape(3, 3)
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def _decompose(E: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Eq. (R2): the one of the four (R, t) with most points in front of both cameras."""
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    best, best_n = None, -1
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for t in (U[:, 2], -U[:, 2]):
            T = make_T(R, t)
            X = triangulate_linear(x0, x1, T)
            n = int(np.sum((X[:, 2] > 0) & ((X @ R.T + t)[:, 2] > 0)))
            if n > best_n:
                best, best_n = T, n
    return best


def _tangent_basis(v: np.ndarray) -> np.ndarray:
    """(3, 2): two unit vectors orthogonal to v and to each other."""
    v = v / np.linalg.norm(v)
    a = np.eye(3)[int(np.argmin(np.abs(v)))]
    e1 = np.cross(v, a)
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(v, e1)])


def relative_orientation(
    m0: CameraModel, m1: CameraModel, pairs: Sequence[Pairs], *, trace: Trace = NULL_TRACE
) -> RelativeOrientation:
    """Eqs. (R1), (R2): rotation and baseline direction of camera 1 from conjugate pairs alone."""
    q0 = np.concatenate([p.q0 for p in pairs])
    q1 = np.concatenate([p.q1 for p in pairs])
    if q0.shape[0] < 8:
        raise DegenerateInputError(f"the relative orientation needs at least 8 conjugate pairs, got {q0.shape[0]}")
    x0 = _normalised(m0, q0, "camera 0")
    x1 = _normalised(m1, q1, "camera 1")
    T0 = _decompose(_essential_linear(x0, x1), x0, x1)
    K0, K1 = m0.K(), m1.K()
    K0i, K1i = np.linalg.inv(K0), np.linalg.inv(K1)
    u0 = x0 @ K0.T
    u1 = x1 @ K1.T
    t0 = T0[:3, 3]
    B = _tangent_basis(t0)
    r0 = rvec_from_rotation(T0[:3, :3])

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = t0 + B @ p[3:5]
        return rotation_from_rvec(p[:3]), t / np.linalg.norm(t)

    def sampson(p: np.ndarray) -> np.ndarray:
        R, t = unpack(p)
        F = K1i.T @ skew(t) @ R @ K0i
        Fu0 = u0 @ F.T
        Ftu1 = u1 @ F
        num = np.sum(u1 * Fu0, axis=1)
        return num / np.sqrt(Fu0[:, 0] ** 2 + Fu0[:, 1] ** 2 + Ftu1[:, 0] ** 2 + Ftu1[:, 1] ** 2)

    def fun(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = sampson(p)
        # five parameters: central differences are cheap and accurate to ~1e-9 here
        J = np.empty((r.size, 5))
        for k in range(5):
            h = np.zeros(5)
            h[k] = 1e-7
            J[:, k] = (sampson(p + h) - sampson(p - h)) / 2e-7
        return r, J

    res = solve_least_squares(fun, np.r_[r0, 0.0, 0.0], residual_group=1, covariance=True, trace=trace,
                              trace_name="stereo/relative_orientation")
    R, t = unpack(res.x)
    rms = float(np.sqrt(np.mean(res.residuals**2)))
    trace.stage("stereo/relative_orientation", T=make_T(R, t), frame="cam1/cam0", rms_px=rms)
    return RelativeOrientation(make_T(R, t), rms, res.sigma, int(q0.shape[0]))


# --- quality figures -------------------------------------------------------------------------------

def epipolar_distances(m0: CameraModel, m1: CameraModel, T_c1_c0: np.ndarray, q0: np.ndarray,
                       q1: np.ndarray) -> np.ndarray:
    """Distances (N, 2) in ideal pixels of each point to the epipolar line of its partner:
    column 0 in image 1 (q1 to F u0), column 1 in image 0 (q0 to Fᵀ u1)."""
    u0 = _normalised(m0, q0, "camera 0") @ m0.K().T
    u1 = _normalised(m1, q1, "camera 1") @ m1.K().T
    T = np.asarray(T_c1_c0, float)
    F = np.linalg.inv(m1.K()).T @ skew(T[:3, 3]) @ T[:3, :3] @ np.linalg.inv(m0.K())
    l1 = u0 @ F.T
    l0 = u1 @ F
    num = np.abs(np.sum(u1 * l1, axis=1))
    return np.column_stack([num / np.hypot(l1[:, 0], l1[:, 1]), num / np.hypot(l0[:, 0], l0[:, 1])])


@dataclass
class LengthErrors:
    """Triangulated corner-to-corner distances against the board: errors in metres over ``pairs``
    distances, ``rms_m``, ``max_m``, ``rel_rms`` (error / true distance)."""

    rms_m: float
    max_m: float
    rel_rms: float
    pairs: int


def length_errors(m0: CameraModel, m1: CameraModel, T_c1_c0: np.ndarray, pairs: Sequence[Pairs],
                  method: str = "optimal") -> LengthErrors:
    """Triangulate every view's corners and compare all their distances with the board's."""
    errs, rel = [], []
    for p in pairs:
        X = triangulate(m0, m1, T_c1_c0, p.q0, p.q1, method).points
        iu = np.triu_indices(X.shape[0], 1)
        dm = np.linalg.norm(X[iu[0]] - X[iu[1]], axis=1)
        dt = np.linalg.norm(p.p_board[iu[0]] - p.p_board[iu[1]], axis=1)
        errs.append(dm - dt)
        rel.append((dm - dt) / dt)
    e = np.concatenate(errs)
    r = np.concatenate(rel)
    return LengthErrors(float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e))), float(np.sqrt(np.mean(r**2))),
                        int(e.size))


@dataclass
class StereoQuality:
    """The figures of a stereo calibration (pixels, metres).

    ``epipolar_*``: distance to the epipolar line on the views in ``epipolar_views`` (held back
    from the fit when ``held_out``); ``row_*``: |v0 − v1| of the rectified corners (all views);
    ``length``: triangulated corner-to-corner distances against the board.
    """

    rms_px: dict[str, float]
    epipolar_mean_px: float
    epipolar_p95_px: float
    epipolar_pairs: int
    epipolar_views: list[str]
    held_out: bool
    row_mean_px: float
    row_p95_px: float
    length: LengthErrors

    def to_dict(self) -> dict[str, Any]:
        return {
            "rms_px": dict(self.rms_px),
            "epipolar_mean_px": self.epipolar_mean_px,
            "epipolar_p95_px": self.epipolar_p95_px,
            "epipolar_pairs": self.epipolar_pairs,
            "epipolar_views": list(self.epipolar_views),
            "epipolar_held_out": self.held_out,
            "rectified_row_mean_px": self.row_mean_px,
            "rectified_row_p95_px": self.row_p95_px,
            "length_rms_m": self.length.rms_m,
            "length_max_m": self.length.max_m,
            "length_rel_rms": self.length.rel_rms,
            "length_pairs": self.length.pairs,
        }


@dataclass
class Approach:
    """One §10.5 approach: ``T_c1_c0`` (4, 4), its baseline, and its rotation and baseline
    difference to the joint refinement (radians, metres)."""

    name: str
    T_c1_c0: np.ndarray
    baseline_m: float
    rotation_diff_rad: float = 0.0
    baseline_diff_m: float = 0.0
    info: dict[str, float] = field(default_factory=dict)


@dataclass
class StereoResult:
    """A calibrated stereo pair.

    ``calibration``: the joint refinement (all views; ``method`` ``stereo``, figures also in its
    ``extra["stereo"]``); ``T_c1_c0`` (4, 4) camera 0 into camera 1 (OpenCV's R, T);
    ``sigma_rig`` (6,) σ of (rx, ry, rz, tx, ty, tz) of ``T_c1_c0``; ``sigma_baseline_m``;
    ``rectification`` (eq. S2/S3); ``quality``; ``approaches`` by name.
    """

    calibration: Calibration
    cameras: tuple[str, str]
    T_c1_c0: np.ndarray
    baseline_m: float
    sigma_rig: np.ndarray
    sigma_baseline_m: float
    rectification: Rectification
    quality: StereoQuality
    approaches: dict[str, Approach]

    def to_extra(self) -> dict[str, Any]:
        """Plain values for ``calibration.extra["stereo"]``."""
        r = self.rectification
        return {
            "cameras": list(self.cameras),
            "T_c1_c0": self.T_c1_c0.tolist(),
            "baseline_m": self.baseline_m,
            "sigma_baseline_m": self.sigma_baseline_m,
            "sigma_T_c1_c0": [float(v) for v in self.sigma_rig],
            "rectification": {"R0": r.R0.tolist(), "R1": r.R1.tolist(), "P0": r.P0.tolist(),
                              "P1": r.P1.tolist(), "Q": r.Q.tolist()},
            "quality": self.quality.to_dict(),
            "approaches": {
                n: {"baseline_m": a.baseline_m, "rotation_diff_rad": a.rotation_diff_rad,
                    "baseline_diff_m": a.baseline_diff_m, "T_c1_c0": a.T_c1_c0.tolist(), **a.info}
                for n, a in self.approaches.items()
            },
        }


def _pair_of(cal: Calibration, cams: tuple[str, str]) -> tuple[CameraModel, CameraModel, np.ndarray]:
    c0, c1 = cal.cameras[cams[0]], cal.cameras[cams[1]]
    return c0.model, c1.model, invert_T(c1.T_rig_cam) @ c0.T_rig_cam


def _scale_from_distances(m0: CameraModel, m1: CameraModel, T_unit: np.ndarray, pairs: Sequence[Pairs]) -> float:
    """Task 6 by known distances: least-squares s in s·d_measured ≈ d_true over all corner pairs."""
    num = den = 0.0
    for p in pairs:
        X = triangulate(m0, m1, T_unit, p.q0, p.q1, "optimal").points
        iu = np.triu_indices(X.shape[0], 1)
        dm = np.linalg.norm(X[iu[0]] - X[iu[1]], axis=1)
        dt = np.linalg.norm(p.p_board[iu[0]] - p.p_board[iu[1]], axis=1)
        num += float(dm @ dt)
        den += float(dm @ dm)
    return num / den


def calibrate_stereo(
    detections: Mapping[str, Mapping[Any, DetectionLike]],
    image_sizes: Mapping[str, tuple[int, int]],
    options: CalibrationOptions | None = None,
    *,
    cameras: tuple[str, str] | None = None,
    holdout_every: int = 4,
    alpha: float = 0.0,
    approaches: bool = True,
    trace: Trace = NULL_TRACE,
) -> StereoResult:
    """Calibrate a stereo pair from board detections ``detections[camera][view]``.

    ``cameras``: the two cameras (default: the first two); ``holdout_every``: every k-th shared
    view is held back from a second fit to measure the epipolar error on unseen views (0: measure
    on the fitted views); ``alpha``: free scaling of the rectification (0 keeps valid pixels only);
    ``approaches``: also compute the three §10.5 approaches for comparison.
    Raises DegenerateInputError (what to capture) for parallel boards or too few shared views.
    """
    options = options or CalibrationOptions()
    names = list(detections)
    cams = cameras or tuple(names[:2])
    if len(cams) != 2 or any(c not in detections for c in cams):
        raise InputError(f"stereo calibration needs two cameras; got {names}")
    c0, c1 = cams
    pairs = conjugate_pairs(detections[c0], detections[c1])
    if len(pairs) < MIN_COMMON_VIEWS:
        raise DegenerateInputError(
            f"only {len(pairs)} views are seen by both {c0} and {c1} (≥ {MIN_CORNERS} common corners); the "
            f"relative orientation needs at least {MIN_COMMON_VIEWS}: capture views in which both cameras "
            "see the board"
        )
    for c in cams:
        check_board_tilts(detections[c], image_sizes[c], c)
    dets2 = {c: detections[c] for c in cams}
    trace.stage("stereo/start", cameras=list(cams), shared_views=len(pairs))
    cal = calibrate_rig(dets2, image_sizes, options, trace=trace)
    cal.method = "stereo"
    m0, m1, T = _pair_of(cal, cams)
    B = float(np.linalg.norm(T[:3, 3]))
    sig = np.asarray(cal.extra.get("sigma_rig", {}).get(c1, [np.nan] * 6), float)
    u = T[:3, 3] / B
    sigma_B = float(np.sqrt(np.sum((u * sig[3:]) ** 2)))  # diagonal of the covariance only
    trace.stage("stereo/joint", T=T, frame=f"{c1}/{c0}", baseline_m=B, sigma_baseline_m=sigma_B)

    # epipolar error on views held back from a second fit
    held = [p for i, p in enumerate(pairs) if holdout_every > 0 and i % holdout_every == holdout_every - 1]
    held_out = bool(held) and len(pairs) - len(held) >= MIN_COMMON_VIEWS
    if held_out:
        keep = {str(p.view) for p in held}
        train = {c: {v: d for v, d in dets2[c].items() if str(v) not in keep} for c in cams}
        fit = calibrate_rig(train, image_sizes, options)
        fm0, fm1, fT = _pair_of(fit, cams)
        eval_pairs = held
    else:
        fm0, fm1, fT = m0, m1, T
        eval_pairs = pairs
    eval_pairs = in_front(fm0, fm1, eval_pairs)
    if not eval_pairs:
        raise DegenerateInputError("no shared corner lies within 87° of both optical axes; capture views nearer the "
                                   "image centres")
    ep = np.concatenate([epipolar_distances(fm0, fm1, fT, p.q0, p.q1).ravel() for p in eval_pairs])
    rect = rectify_any(m0, m1, T, alpha)
    front = in_front(m0, m1, pairs)
    rows = np.concatenate([
        np.abs(rectify_points(m0, rect.R0, rect.P0, p.q0)[:, 1] - rectify_points(m1, rect.R1, rect.P1, p.q1)[:, 1])
        for p in front
    ])
    quality = StereoQuality(
        rms_px={c: cal.cameras[c].rms_px for c in cams},
        epipolar_mean_px=float(ep.mean()), epipolar_p95_px=float(np.percentile(ep, 95)),
        epipolar_pairs=int(ep.size // 2), epipolar_views=[str(p.view) for p in eval_pairs], held_out=held_out,
        row_mean_px=float(rows.mean()), row_p95_px=float(np.percentile(rows, 95)),
        length=length_errors(m0, m1, T, front),
    )
    trace.stage("stereo/quality", **{k: v for k, v in quality.to_dict().items() if not isinstance(v, dict | list)})
    for k, v in quality.to_dict().items():
        if isinstance(v, float):
            trace.scalar(f"stereo/{k}", v, 0)

    found = {"joint": Approach("joint", T, B)}
    if approaches:
        found.update(_approaches(detections, image_sizes, options, cams, pairs, T, trace))
    result = StereoResult(cal, (c0, c1), T, B, sig, sigma_B, rect, quality, found)
    cal.extra["stereo"] = result.to_extra()
    return result


def orient_to_world(m0: CameraModel, m1: CameraModel, T_c1_c0: np.ndarray, q0: np.ndarray, q1: np.ndarray,
                    p_world: np.ndarray) -> Similarity:
    """Task 7 (approach 2): conjugate pixels q0, q1 (N, 2) triangulated with a relative orientation
    of any baseline length (unit, say), then the absolute orientation with scale (eq. A1) onto the
    same points p_world (N, 3) in the user's frame. ``scale · |t|`` is the baseline in the world's
    units, and ``apply`` maps camera-0 points into the world."""
    X = triangulate(m0, m1, T_c1_c0, q0, q1, "optimal").points
    return absolute_orientation(X, p_world)


def _approaches(
    detections: Mapping[str, Mapping[Any, DetectionLike]], image_sizes: Mapping[str, tuple[int, int]],
    options: CalibrationOptions, cams: tuple[str, str], pairs: list[Pairs], T_joint: np.ndarray, trace: Trace,
) -> dict[str, Approach]:
    c0, c1 = cams
    mono = {c: calibrate_rig({c: detections[c]}, {c: image_sizes[c]}, options) for c in cams}
    mm0, mm1 = mono[c0].cameras[c0].model, mono[c1].cameras[c1].model
    B_joint = float(np.linalg.norm(T_joint[:3, 3]))
    out: dict[str, Approach] = {}

    def add(name: str, T: np.ndarray, **info: float) -> None:
        B = float(np.linalg.norm(T[:3, 3]))
        a = Approach(name, T, B, rotation_angle(T[:3, :3] @ T_joint[:3, :3].T), B - B_joint, dict(info))
        out[name] = a
        trace.stage(f"stereo/approach/{name}", T=T, frame=f"{c1}/{c0}", baseline_m=B,
                    rotation_diff_rad=a.rotation_diff_rad, **info)

    # 1 and 2: relative orientation (unit baseline) from conjugate pairs, with each camera's own intrinsics
    pairs = in_front(mm0, mm1, pairs)
    ro = relative_orientation(mm0, mm1, pairs, trace=trace)
    s = _scale_from_distances(mm0, mm1, ro.T_c1_c0, pairs)
    T1 = ro.T_c1_c0.copy()
    T1[:3, 3] *= s
    add("relative_known_distances", T1, sampson_rms_px=ro.rms_px)
    scales, weights, rms = [], [], []
    for p in pairs:
        sim = orient_to_world(mm0, mm1, ro.T_c1_c0, p.q0, p.q1, p.p_board)  # the view's board: the user's world
        scales.append(sim.scale)
        weights.append(len(p.ids))
        rms.append(sim.rms)
    s2 = float(np.average(scales, weights=weights))
    T2 = ro.T_c1_c0.copy()
    T2[:3, 3] *= s2
    add("relative_absolute_orientation", T2, scale_spread=float(np.std(scales)),
        absolute_rms_m=float(np.sqrt(np.average(np.square(rms), weights=weights))))
    # 3: exterior orientation of each camera in the board frame of every shared view
    v0 = {v.name: v.T_rig_board for v in mono[c0].views}
    v1 = {v.name: v.T_rig_board for v in mono[c1].views}
    rel = [v1[str(p.view)] @ invert_T(v0[str(p.view)]) for p in pairs if str(p.view) in v0 and str(p.view) in v1]
    add("exterior", mean_transform(rel))
    return out


# --- conjugate pairs by correlation (task 4) ---------------------------------------------------------

def disparity(left: np.ndarray, right: np.ndarray, *, max_disparity: int = 128, block: int = 5) -> np.ndarray:
    """Disparity (H, W) float64 pixels of rectified images by semi-global block matching
    (``cv2.StereoSGBM``); NaN where no match. Positive d: u_left − u_right."""
    for name, im in (("left", left), ("right", right)):
        if im.ndim not in (2, 3) or im.dtype != np.uint8:
            raise InputError(
                f"disparity: the {name} image must be uint8 (H, W) or (H, W, 3), got {im.dtype} {im.shape}"
            )
    if left.shape != right.shape:
        raise InputError(f"disparity: rectified images differ in size, {left.shape} and {right.shape}")
    n = int(np.ceil(max_disparity / 16.0) * 16)
    ch = 1 if left.ndim == 2 else 3
    sgbm = cv2.StereoSGBM.create(
        minDisparity=0, numDisparities=n, blockSize=block, P1=8 * ch * block**2, P2=32 * ch * block**2,
        disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM,
    )
    d = sgbm.compute(left, right).astype(np.float64) / 16.0
    d[d < 0] = np.nan
    return d


def corner_disparity_check(disp: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> tuple[float, float]:
    """Task 4 as a check of task 3: SGBM disparity at rectified corners u0 (N, 2) of the left
    image against the corners' own disparity u0_x − u1_x. Returns (median |difference| px,
    fraction of corners where SGBM found a match)."""
    h, w = disp.shape
    c = np.rint(np.asarray(u0, float)).astype(int)
    inside = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    d = np.full(len(c), np.nan)
    d[inside] = disp[c[inside, 1], c[inside, 0]]
    ok = np.isfinite(d)
    if not ok.any():
        return float("nan"), 0.0
    ref = np.asarray(u0, float)[:, 0] - np.asarray(u1, float)[:, 0]
    return float(np.median(np.abs(d[ok] - ref[ok]))), float(ok.mean())


# --- OpenCV on the same detections ------------------------------------------------------------------

def opencv_stereo(pairs: Sequence[Pairs], image_size: tuple[int, int], *, fisheye: bool = False,
                  distortion_terms: int = 5) -> dict[str, Any]:
    """``cv2.stereoCalibrate`` (or ``cv2.fisheye.stereoCalibrate``) on conjugate corners, both
    cameras' intrinsics refined jointly from their ``calibrateCamera`` starts; for comparison.

    Returns rms (px), K0, D0, K1, D1, R, T (OpenCV's: camera 0 into camera 1, metres).
    """
    op = [p.p_board.astype(np.float32).reshape(-1, 1, 3) for p in pairs]
    q0 = [p.q0.astype(np.float32).reshape(-1, 1, 2) for p in pairs]
    q1 = [p.q1.astype(np.float32).reshape(-1, 1, 2) for p in pairs]
    size = tuple(int(v) for v in image_size)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    if fisheye:
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        op64 = [o.astype(np.float64) for o in op]
        q064 = [q.astype(np.float64) for q in q0]
        q164 = [q.astype(np.float64) for q in q1]
        _, K0, D0, _, _ = cv2.fisheye.calibrate(op64, q064, size, None, None, flags=flags, criteria=crit)
        _, K1, D1, _, _ = cv2.fisheye.calibrate(op64, q164, size, None, None, flags=flags, criteria=crit)
        out = cv2.fisheye.stereoCalibrate(op64, q064, q164, K0, D0, K1, D1, size,
                                          flags=cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS,
                                          criteria=crit)
        rms, K0, D0, K1, D1, R, T = out[:7]
    else:
        flags = 0 if distortion_terms == 5 else cv2.CALIB_FIX_K3
        _, K0, D0, _, _ = cv2.calibrateCamera(op, q0, size, None, None, flags=flags)
        _, K1, D1, _, _ = cv2.calibrateCamera(op, q1, size, None, None, flags=flags)
        rms, K0, D0, K1, D1, R, T, _, _ = cv2.stereoCalibrate(
            op, q0, q1, K0, D0, K1, D1, size, flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS, criteria=crit)
    return {"rms": float(rms), "K0": K0, "D0": np.ravel(D0), "K1": K1, "D1": np.ravel(D1),
            "R": np.asarray(R, float), "T": np.ravel(T).astype(float)}
