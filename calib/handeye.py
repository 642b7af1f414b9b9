"""Stage to rig: where the stage that moved the board (or the rig) is, from its motions (AX = XB).

Frames: ``base`` the fixed part of a stage or tracker, ``tool`` its moving part, ``rig`` the
camera rig (cam0), ``board`` the target. Two set-ups:

- **Hand-eye** (the rig rides on the tool, the board stands still, e.g. a tracked laparoscope):
  ``T_base_board = T_base_tool_k · X · T_rig_board_k`` for every pose k, with the unknown
  X = T_tool_rig. For two poses i, j, A = T_base_tool_i⁻¹ T_base_tool_j and
  B = T_rig_board_i T_rig_board_j⁻¹ satisfy A X = X B (Tsai & Lenz 1989; OpenCV's
  ``calibrateHandEye`` methods give the start). Then one joint refinement of X and
  Y = T_base_board over all poses and cameras, by the corners' reprojection:

      q = π_c(T_cam_rig · X⁻¹ · T_base_tool_k⁻¹ · Y · p_board)                             (H1)

  When the stage poses are themselves noisy (an optical tracker, with its lag), the corners'
  reprojection is the wrong yardstick; the refinement then takes the residual of A X = X B
  over every pair of poses, E = A X B⁻¹ X⁻¹ (identity when exact), as its rotation vector
  times a lever arm L (metres) and its translation:

      r_ij = (L · rvec(E_ij), t(E_ij))                                                      (H1')

  A rotation about one axis only leaves X's translation along that axis free, and pure
  translations leave its rotation free: both are refused.

- **Turntable** (the board rides on a rotary platter; the rig stands still): the commanded angle
  θ_k turns the board about the axis line (unit direction d, point c) in the rig frame,

      p_rig = R(θ_k d) (T_ref · p_board − c) + c                                           (H2)

  with T_ref the board pose at θ = 0. d, c (2 + 2 unknowns; c in the plane through the start
  point normal to d) and T_ref are refined over every corner of every pose and camera.
  ``calib/turntable.py``'s axis fit of the observed board poses gives the start.

- **Linear stage axes**: board translations t_k = t_0 + M s_k for commanded positions s_k (m);
  column j of M is axis j's direction times its scale error (linear least squares).        (H3)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from .bundle import BoardObservation, IntrinsicsParameterization
from .errors import DegenerateInputError, InputError, SolverError
from .geometry import (
    T_from_rvec_tvec,
    invert_T,
    left_jacobian_so3,
    rotation_about_axis,
    rotation_angle,
    rvec_from_rotation,
    rvec_tvec_from_T,
    skew,
    transform_points_jacobians,
)
from .init import mean_transform
from .lsq import solve_least_squares
from .models.base import CameraModel
from .trace import NULL_TRACE, Trace
from .turntable import fit_turntable_axis
from .verdict import VerdictCheck

#: OpenCV's hand-eye methods, by name
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
#: relative rotations smaller than this carry no information about the axes (degrees)
MIN_ROTATION_DEG = 2.0
#: rotation axes closer than this count as one axis (degrees)
SAME_AXIS_DEG = 3.0


class HandEyeInputError(DegenerateInputError):
    """The stage motions cannot determine the stage-to-rig transform."""


def check_motions(T_base_tool: Sequence[np.ndarray]) -> float:
    """Refuse motions that leave X undetermined; returns the largest angle (degrees) between
    the rotation axes of the relative motions (to the first pose)."""
    if len(T_base_tool) < 3:
        raise HandEyeInputError(f"hand-eye calibration needs at least 3 stage poses, got {len(T_base_tool)}")
    T0i = invert_T(T_base_tool[0])
    rv = np.array([rvec_from_rotation((T0i @ T)[:3, :3]) for T in T_base_tool[1:]])
    ang = np.linalg.norm(rv, axis=1)
    big = rv[ang > np.radians(MIN_ROTATION_DEG)]
    if big.shape[0] == 0:
        raise HandEyeInputError(
            f"the stage poses differ by pure translations (no rotation above {MIN_ROTATION_DEG}°); the rotation "
            "between stage and rig is not determined — add poses rotated 10–30° about two different axes"
        )
    axes = big / np.linalg.norm(big, axis=1, keepdims=True)
    # axes of all pairs of motions, not only against the first pose
    c = np.abs(axes @ axes.T)
    spread = float(np.degrees(np.arccos(np.clip(c.min(), -1.0, 1.0))))
    if spread < SAME_AXIS_DEG:
        raise HandEyeInputError(
            f"every stage motion turns about one axis (axes within {spread:.2f}°); the hand-eye translation "
            "along that axis is not determined — add poses rotated about a second axis at least 20° away, "
            "or, for a turntable, fit its axis instead (fit_stage_axis, rigcal calibrate --method handeye)"
        )
    return spread


def hand_eye_start(T_base_tool: Sequence[np.ndarray], T_rig_board: Sequence[np.ndarray],
                   method: str = "tsai") -> np.ndarray:
    """X = T_tool_rig (4, 4) by ``cv2.calibrateHandEye`` (its ``cam2gripper``) with ``method``."""
    if method not in HAND_EYE_METHODS:
        raise InputError(f"unknown hand-eye method {method!r}; use one of {', '.join(HAND_EYE_METHODS)}")
    if len(T_base_tool) != len(T_rig_board):
        raise InputError(
            f"{len(T_base_tool)} stage poses but {len(T_rig_board)} board poses; give one of each per pose"
        )
    R, t = cv2.calibrateHandEye(
        [np.asarray(T[:3, :3], float) for T in T_base_tool], [np.asarray(T[:3, 3], float) for T in T_base_tool],
        [np.asarray(T[:3, :3], float) for T in T_rig_board], [np.asarray(T[:3, 3], float) for T in T_rig_board],
        method=HAND_EYE_METHODS[method],
    )
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.ravel(t)
    return X


@dataclass
class HandEyeResult:
    """X = ``T_tool_rig`` (4, 4) and Y = ``T_base_board`` (4, 4); ``sigma_X`` (6,) σ of X as
    (rx, ry, rz [rad], tx, ty, tz [m]); ``rms_px`` of eq. (H1) per camera (or ``rms_m``, the
    translation RMS of eq. (H1')); ``starts`` the
    OpenCV start of each method; ``rotation_rms_rad``, ``translation_rms_m``: how well
    T_base_tool_k X T_rig_board_k agrees with Y over the poses."""

    T_tool_rig: np.ndarray
    T_base_board: np.ndarray
    sigma_X: np.ndarray
    sigma_Y: np.ndarray
    rms_px: dict[str, float]
    starts: dict[str, np.ndarray] = field(default_factory=dict)
    rotation_rms_rad: float = float("nan")
    translation_rms_m: float = float("nan")
    poses: int = 0
    rms_m: float = float("nan")


def _split(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return v[:3], v[3:6]


def refine_hand_eye(
    models: Mapping[str, CameraModel],
    T_rig_cam: Mapping[str, np.ndarray],
    observations: Sequence[BoardObservation],
    T_base_tool: Mapping[int, np.ndarray],
    X0: np.ndarray,
    Y0: np.ndarray,
    *,
    trace: Trace = NULL_TRACE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """Eq. (H1) in least squares: (X, Y, σ_X (6,), σ_Y (6,), RMS px per camera).

    ``observations[i].view`` indexes ``T_base_tool``; cameras' models and rig stay fixed.
    """
    obs = [o for o in observations if o.view in T_base_tool]
    if not obs:
        raise InputError("no observation has a stage pose (observation views must be keys of T_base_tool)")
    A_inv = {k: invert_T(T) for k, T in T_base_tool.items()}
    T_cam_rig = {c: invert_T(T) for c, T in T_rig_cam.items()}
    z0 = np.r_[rvec_tvec_from_T(invert_T(X0))]
    y0 = np.r_[rvec_tvec_from_T(Y0)]

    def fun(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        zr, zt = _split(x[:6])
        yr, yt = _split(x[6:])
        rs, Js = [], []
        for o in obs:
            n = o.ids.shape[0]
            p_base, Jyr, _ = transform_points_jacobians(yr, yt, o.p_board)
            Ai = A_inv[o.view]
            p_tool = p_base @ Ai[:3, :3].T + Ai[:3, 3]
            Jy = Ai[:3, :3] @ np.concatenate([Jyr, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
            p_rig, Jzr, Rz = transform_points_jacobians(zr, zt, p_tool)
            Jz = np.concatenate([Jzr, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
            Tcr = T_cam_rig[o.camera]
            p_cam = p_rig @ Tcr[:3, :3].T + Tcr[:3, 3]
            q, Jp, _ = models[o.camera].project_jacobians(p_cam)
            Jc = Jp @ Tcr[:3, :3]
            rs.append((q - o.q).reshape(-1))
            Js.append(np.concatenate([Jc @ Jz, Jc @ (Rz @ Jy)], axis=2).reshape(2 * n, 12))
        return np.concatenate(rs), np.concatenate(Js)

    res = solve_least_squares(fun, np.r_[z0, y0], covariance=True, trace=trace, trace_name="handeye/refine")
    Z = T_from_rvec_tvec(res.x[:3], res.x[3:6])
    X = invert_T(Z)
    Y = T_from_rvec_tvec(res.x[6:9], res.x[9:12])
    # σ of X = Z⁻¹ by first-order propagation through the inversion
    J = np.empty((6, 6))
    for k in range(6):
        h = np.zeros(6)
        h[k] = 1e-7
        a = np.r_[rvec_tvec_from_T(invert_T(T_from_rvec_tvec(*_split(res.x[:6] + h))))]
        b = np.r_[rvec_tvec_from_T(invert_T(T_from_rvec_tvec(*_split(res.x[:6] - h))))]
        J[:, k] = (a - b) / 2e-7
    cov = res.covariance
    sigma_X = np.sqrt(np.diag(J @ cov[:6, :6] @ J.T))
    sigma_Y = np.sqrt(np.diag(cov[6:, 6:]))
    r = res.residuals.reshape(-1, 2)
    rms, start = {}, 0
    per: dict[str, list[float]] = {}
    for o in obs:
        n = o.ids.shape[0]
        per.setdefault(o.camera, []).extend(np.sum(r[start:start + n] ** 2, axis=1).tolist())
        start += n
    for c, e in per.items():
        rms[c] = float(np.sqrt(np.mean(e)))
    return X, Y, sigma_X, sigma_Y, rms


def refine_hand_eye_motions(
    T_base_tool: Mapping[int, np.ndarray],
    T_rig_board: Mapping[int, np.ndarray],
    X0: np.ndarray,
    *,
    lever_m: float | None = None,
    trace: Trace = NULL_TRACE,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Eq. (H1') in least squares over every pair of poses: (X, σ_X (6,), RMS rotation [rad],
    RMS translation [m] of the motion residuals).

    ``lever_m`` turns rotation residuals into metres (default: the median board distance).
    The pairs share poses, so σ is scaled by √(pairs / (poses − 1)): K poses hold K − 1
    independent motions.
    """
    keys = sorted(k for k in T_base_tool if k in T_rig_board)
    if len(keys) < 3:
        raise HandEyeInputError(f"hand-eye refinement needs at least 3 poses, got {len(keys)}")
    pairs = [(i, j) for i in range(len(keys)) for j in range(i + 1, len(keys))]
    A = [np.asarray(T_base_tool[k], float) for k in keys]
    B = [np.asarray(T_rig_board[k], float) for k in keys]
    MA = np.array([invert_T(A[i]) @ A[j] for i, j in pairs])
    MB_inv = np.array([B[j] @ invert_T(B[i]) for i, j in pairs])  # (B_i B_j⁻¹)⁻¹
    L = float(np.median([np.linalg.norm(T[:3, 3]) for T in B])) if lever_m is None else float(lever_m)

    def resid(x: np.ndarray) -> np.ndarray:
        X = T_from_rvec_tvec(x[:3], x[3:])
        E = MA @ X @ MB_inv @ invert_T(X)  # (pairs, 4, 4), identity when A X = X B
        out = np.concatenate([Rotation.from_matrix(E[:, :3, :3]).as_rotvec() * L, E[:, :3, 3]], axis=1)
        return out.reshape(-1)

    def fun(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = resid(x)
        J = np.empty((r.size, 6))
        for k in range(6):  # six unknowns: central differences
            h = np.zeros(6)
            h[k] = 1e-7
            J[:, k] = (resid(x + h) - resid(x - h)) / 2e-7
        return r, J

    x0 = np.r_[rvec_from_rotation(X0[:3, :3]), X0[:3, 3]]
    res = solve_least_squares(fun, x0, residual_group=3, covariance=True, trace=trace,
                              trace_name="handeye/refine_motions")
    X = T_from_rvec_tvec(res.x[:3], res.x[3:])
    r = res.residuals.reshape(-1, 6)
    sig = res.sigma * np.sqrt(len(pairs) / (len(keys) - 1))
    return (X, sig, float(np.sqrt(np.mean(np.sum(r[:, :3] ** 2, 1)))) / L,
            float(np.sqrt(np.mean(np.sum(r[:, 3:] ** 2, 1)))))


def hand_eye(
    models: Mapping[str, CameraModel],
    T_rig_cam: Mapping[str, np.ndarray],
    observations: Sequence[BoardObservation],
    T_base_tool: Mapping[int, np.ndarray],
    T_rig_board: Mapping[int, np.ndarray],
    *,
    method: str = "tsai",
    residual: str = "reprojection",
    trace: Trace = NULL_TRACE,
) -> HandEyeResult:
    """The rig on a moving tool: check the motions, start X by every OpenCV method (``method``'s
    is used; a method OpenCV cannot run on these motions is left out of ``starts``), Y by
    averaging, then refine by eq. (H1) (``residual="reprojection"``: exact
    stage poses; X and Y jointly) or eq. (H1') (``residual="motions"``: noisy poses such as
    a tracker's; X, then Y by averaging)."""
    if residual not in ("reprojection", "motions"):
        raise InputError(f"residual must be 'reprojection' or 'motions', got {residual!r}")
    keys = sorted(k for k in T_base_tool if k in T_rig_board)
    As = [np.asarray(T_base_tool[k], float) for k in keys]
    Bs = [np.asarray(T_rig_board[k], float) for k in keys]
    spread = check_motions(As)
    starts = {}
    for m in HAND_EYE_METHODS:
        try:
            starts[m] = hand_eye_start(As, Bs, m)
        except cv2.error as e:  # some methods fail on some motion sets; the chosen one must not
            if m == method:
                raise SolverError(f"OpenCV's {m} hand-eye method failed ({e.err}); try method='park' or 'tsai'") from e
    X0 = starts[method]
    Y0 = mean_transform([A @ X0 @ B for A, B in zip(As, Bs)])
    trace.stage("handeye/start", T=X0, frame="tool/rig", method=method, axis_spread_deg=spread, poses=len(keys))
    rms_m = float("nan")
    if residual == "reprojection":
        X, Y, sX, sY, rms = refine_hand_eye(models, T_rig_cam, observations, {k: T_base_tool[k] for k in keys},
                                            X0, Y0, trace=trace)
    else:
        X, sX, _, rms_m = refine_hand_eye_motions({k: T_base_tool[k] for k in keys},
                                                  {k: T_rig_board[k] for k in keys}, X0, trace=trace)
        Y = mean_transform([A @ X @ B for A, B in zip(As, Bs)])
        sY = np.full(6, np.nan)
        rms = {}
    Ys = [A @ X @ B for A, B in zip(As, Bs)]
    rot = [rotation_angle(Yk[:3, :3] @ Y[:3, :3].T) for Yk in Ys]
    tr = [np.linalg.norm(Yk[:3, 3] - Y[:3, 3]) for Yk in Ys]
    trace.stage("handeye/done", T=X, frame="tool/rig", residual=residual, rms_m=rms_m,
                **{f"rms_px/{c}": v for c, v in rms.items()})
    return HandEyeResult(X, Y, sX, sY, rms, starts, float(np.sqrt(np.mean(np.square(rot)))),
                         float(np.sqrt(np.mean(np.square(tr)))), len(keys), rms_m)


# --- turntable ----------------------------------------------------------------------------------

@dataclass
class StageAxis:
    """A rotary stage axis in the rig frame: unit ``direction`` (3,) (commanded angles turn
    positively about it), ``point`` (3,) on it (nearest the boards' centroid), their σ
    (``sigma_direction_rad``, ``sigma_point_m``: root of the summed variances of the two
    components normal to the axis), ``T_rig_board0`` the board at θ = 0, ``rms_px`` per camera,
    and the observed-minus-commanded angle per pose (radians, mean removed)."""

    direction: np.ndarray
    point: np.ndarray
    sigma_direction_rad: float
    sigma_point_m: float
    T_rig_board0: np.ndarray
    rms_px: dict[str, float]
    angle_residuals_rad: np.ndarray
    poses: int
    models_out: dict[str, CameraModel] = field(default_factory=dict)
    T_rig_cam_out: dict[str, np.ndarray] = field(default_factory=dict)
    #: the fit's sum of squared corner residuals (px²), its residual count (2 per corner) and its
    #: unknowns, for the test of the commanded motions (:func:`stage_constraint_check`)
    rss_px2: float = float("nan")
    residual_count: int = 0
    parameter_count: int = 0
    #: views whose board pose the commanded angles fix (the constraint's 6 dof per view)
    constrained_views: int = 0


def _rotate_about_line(d: np.ndarray, c: np.ndarray, theta: float) -> np.ndarray:
    R = rotation_about_axis(d, theta)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c - R @ c
    return T


def fit_stage_axis(
    models: Mapping[str, CameraModel],
    T_rig_cam: Mapping[str, np.ndarray],
    observations: Sequence[BoardObservation],
    angles_rad: Mapping[int, float],
    T_rig_board: Mapping[int, np.ndarray],
    *,
    refine_cameras: bool = True,
    free: Mapping[str, Sequence[str]] | None = None,
    trace: Trace = NULL_TRACE,
) -> StageAxis:
    """Eq. (H2): the turntable axis from commanded angles (radians, per view) and the corners.

    ``T_rig_board`` (observed board poses per view, e.g. from the calibration) give the start.
    With ``refine_cameras`` the cameras' parameters (``free[cam]``, default all) and the rig
    transforms are refined in the same least squares — a bundle adjustment whose board poses
    are tied to the commanded angles — so that σ of the axis includes the calibration's own
    uncertainty (the axis' depth hangs on the focal lengths). Refined models are in
    ``models_out`` / ``T_rig_cam_out`` of the result.
    Raises DegenerateInputError when the commanded angles span less than 5°.
    """
    keys = sorted(k for k in angles_rad if k in T_rig_board)
    if len(keys) < 3:
        raise DegenerateInputError(f"the turntable axis needs at least 3 poses with a commanded angle, got {len(keys)}")
    th = np.array([float(angles_rad[k]) for k in keys])
    if np.ptp(th) < np.radians(5.0):
        raise DegenerateInputError(
            f"the commanded angles span {np.degrees(np.ptp(th)):.2f}°; the axis is not determined — sweep the "
            "turntable over at least 30°"
        )
    start = fit_turntable_axis([T_rig_board[k] for k in keys], th)
    d0, c0 = start.direction, start.point
    Ed = _tangent(d0)
    Ec = Ed  # c moves in the plane through c0 normal to d0
    ref0 = mean_transform([_rotate_about_line(d0, c0, -t) @ T_rig_board[k] for k, t in zip(keys, th)])
    obs = [o for o in observations if o.view in angles_rad or (refine_cameras and o.view in T_rig_board)]
    cams = list(models)
    T_cam_rig0 = {c: invert_T(T_rig_cam[c]) for c in cams}
    # columns: axis (2 + 2), reference pose (6), then per camera its free intrinsics, rig (6, not cam0)
    pz = {c: IntrinsicsParameterization(models[c], (free or {}).get(c, models[c].param_names)) for c in cams}
    col = 10
    intr: dict[str, slice] = {}
    rig: dict[str, slice] = {}
    if refine_cameras:
        for c in cams:
            intr[c] = slice(col, col + len(pz[c].free))
            col += len(pz[c].free)
        for c in cams[1:]:
            rig[c] = slice(col, col + 6)
            col += 6
    # views without a commanded angle (free-standing calibration views) keep a pose of their own
    loose: dict[int, slice] = {}
    for v in sorted({o.view for o in obs if o.view not in angles_rad}):
        loose[v] = slice(col, col + 6)
        col += 6

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        v = d0 + Ed @ x[:2]
        nv = float(np.linalg.norm(v))
        return v / nv, c0 + Ec @ x[2:4], nv

    def cameras_at(x: np.ndarray) -> tuple[dict[str, CameraModel], dict[str, np.ndarray]]:
        if not refine_cameras:
            return dict(models), T_cam_rig0
        ms = {c: models[c].with_params(pz[c].params(x[intr[c]])) for c in cams}
        tcr = {cams[0]: T_cam_rig0[cams[0]]}
        tcr.update({c: T_from_rvec_tvec(x[s][:3], x[s][3:]) for c, s in rig.items()})
        return ms, tcr

    def fun(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, c, nv = unpack(x)
        dd = (np.eye(3) - np.outer(d, d)) @ Ed / nv
        ms, tcr = cameras_at(x)
        rs, blocks = [], []
        row = 0
        for o in obs:
            n = o.ids.shape[0]
            if o.view in loose:
                sl = loose[o.view]
                p_rig, Jr, _ = transform_points_jacobians(x[sl][:3], x[sl][3:], o.p_board)
                Jx = np.concatenate([Jr, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
                cols = sl
            else:
                t = float(angles_rad[o.view])
                p, Jr, _ = transform_points_jacobians(x[4:7], x[7:10], o.p_board)
                Jref = np.concatenate([Jr, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
                w = t * d
                R = rotation_about_axis(d, t) if abs(t) > 0 else np.eye(3)
                p_rig = (p - c) @ R.T + c
                Jw = -skew(p_rig - c) @ left_jacobian_so3(w)  # d(R(w) v)/dw
                Ja = Jw @ (t * dd)
                Jc = np.broadcast_to((np.eye(3) - R) @ Ec, (n, 3, 2))
                Jx = np.concatenate([Ja, Jc, R @ Jref], axis=2)  # (n, 3, 10)
                cols = slice(0, 10)
            Tcr = tcr[o.camera]
            if o.camera in rig:
                rs_ = rig[o.camera]
                p_cam, Jcr, _ = transform_points_jacobians(x[rs_][:3], x[rs_][3:], p_rig)
            else:
                p_cam = p_rig @ Tcr[:3, :3].T + Tcr[:3, 3]
                Jcr = None
            q, Jp, Jk = ms[o.camera].project_jacobians(p_cam)
            rs.append((q - o.q).reshape(-1))
            blocks.append((row, cols, (Jp @ Tcr[:3, :3] @ Jx).reshape(2 * n, -1)))
            if refine_cameras:
                blocks.append((row, intr[o.camera], (Jk @ pz[o.camera].A).reshape(2 * n, -1)))
                if Jcr is not None:
                    Jrig = np.concatenate([Jcr, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
                    blocks.append((row, rig[o.camera], (Jp @ Jrig).reshape(2 * n, 6)))
            row += 2 * n
        return np.concatenate(rs), _sparse(blocks, row, col)

    rv, tv = rvec_tvec_from_T(ref0)
    x0 = np.zeros(col)
    x0[4:10] = np.r_[rv, tv]
    for c in intr:
        x0[intr[c]] = pz[c].z0()
    for c, sl in rig.items():
        x0[sl] = np.r_[rvec_tvec_from_T(T_cam_rig0[c])]
    for v, sl in loose.items():
        x0[sl] = np.r_[rvec_tvec_from_T(T_rig_board[v])]
    n_cov = col - 6 * len(loose)  # the loose views' poses are not wanted
    res = solve_least_squares(fun, x0, covariance=np.arange(n_cov), trace=trace, trace_name="handeye/turntable")
    d, c, _ = unpack(res.x)
    ref = T_from_rvec_tvec(res.x[4:7], res.x[7:10])
    ms_out, tcr_out = cameras_at(res.x)
    cov = res.covariance
    # the point nearest the boards' centroid, as the minimal fit reports it
    centroid = np.mean([T_rig_board[k][:3, 3] for k in keys], axis=0)
    point = c + d * float(np.dot(centroid - c, d))
    r = res.residuals.reshape(-1, 2)
    per: dict[str, list[float]] = {}
    s = 0
    for o in obs:
        n = o.ids.shape[0]
        per.setdefault(o.camera, []).extend(np.sum(r[s:s + n] ** 2, axis=1).tolist())
        s += n
    # observed angle of each pose about the refined axis, against the commanded one
    obs_ang = []
    for k in keys:
        rel = T_rig_board[k] @ invert_T(ref)
        obs_ang.append(float(rvec_from_rotation(rel[:3, :3]) @ d))
    ang_res = np.array(obs_ang) - th
    ang_res -= ang_res.mean()
    out = StageAxis(
        direction=d, point=point,
        sigma_direction_rad=float(np.sqrt(cov[0, 0] + cov[1, 1])),
        sigma_point_m=float(np.sqrt(cov[2, 2] + cov[3, 3])),
        T_rig_board0=ref, rms_px={cam: float(np.sqrt(np.mean(e))) for cam, e in per.items()},
        angle_residuals_rad=ang_res, poses=len(keys),
        models_out=ms_out, T_rig_cam_out={cam: invert_T(T) for cam, T in tcr_out.items()},
        rss_px2=float(np.sum(res.residuals**2)), residual_count=int(res.residuals.size), parameter_count=col,
        constrained_views=len({o.view for o in obs if o.view not in loose}),
    )
    trace.stage("handeye/turntable", direction=d, point=point, sigma_direction_rad=out.sigma_direction_rad,
                sigma_point_m=out.sigma_point_m)
    return out


#: the false-alarm rate of the commanded-motion test: one clean session in a thousand fails it
STAGE_TEST_FALSE_ALARM = 1e-3
#: the factor on F's quantile for errors shared by the corners of one view. Independent corner
#: noise gives F = 0.77–1.21 on clean simulated sweeps (21 views, four seeds), as F(k, n − p)
#: should; corners detected on rendered frames give 1.24–1.67 (640x400, 8 views, five seeds) and
#: 1.96 and 2.19 (the turntable-stereo demo, 1280x800, 5 sweep views, two seeds): part of a view's
#: detection error moves all its corners together, which the camera-only fit's free pose absorbs
#: and the stage model cannot, inflating F about twofold. Three times the quantile keeps a clean
#: session's false alarms below the rate for an inflation up to 3; a stage 0.1° off per step
#: still gives F = 718 against a limit of 6.8.
SHARED_VIEW_ERROR_ALLOWANCE = 3.0
#: what fixes a stage whose motions disagree with what the cameras saw
STAGE_ACTION = ("the stage did not move as commanded: check the step size, the axis's steps per unit and its "
                "backlash, or re-home it, then capture the sweep again")


def free_pose_rss(
    models: Mapping[str, CameraModel],
    T_rig_cam: Mapping[str, np.ndarray],
    T_rig_board: Mapping[int, np.ndarray],
    observations: Sequence[BoardObservation],
) -> tuple[float, int]:
    """The camera-only fit's sum of squared corner residuals (px²) and residual count (2 per
    corner) over ``observations``: every board at its own estimated pose ``T_rig_board[view]``."""
    rss, count = 0.0, 0
    for o in observations:
        T = invert_T(np.asarray(T_rig_cam[o.camera], float)) @ np.asarray(T_rig_board[o.view], float)
        q = models[o.camera].project(o.p_board @ T[:3, :3].T + T[:3, 3])
        rss += float(np.sum((q - o.q) ** 2))
        count += 2 * o.ids.shape[0]
    return rss, count


def stage_constraint_check(
    rss_free_px2: float,
    rss_constrained_px2: float,
    residual_count: int,
    constrained_parameters: int,
    constraints: int,
    *,
    false_alarm: float = STAGE_TEST_FALSE_ALARM,
    allowance: float = SHARED_VIEW_ERROR_ALLOWANCE,
) -> VerdictCheck:
    """Check ``handeye_residual``: do the commanded motions agree with what the cameras saw?

    The camera-only fit gives every board its own pose; the stage fit ties them to the commanded
    motions, removing ``constraints`` unknowns (turntable: 6 per posed view less the axis' 4 and the
    reference pose's 6, eq. H2). Both fits use the same ``residual_count`` corner coordinates, and
    the stage fit has ``constrained_parameters`` unknowns, the camera-only one that plus
    ``constraints``. With the noise variance estimated from the camera-only fit,
    σ̂² = RSS_free / (n − p_free), the increase of the residual when the constraint holds is
    RSS_constrained − RSS_free ~ σ²·χ²_k, so

        F = ((RSS_constrained − RSS_free) / k) / σ̂²  ~  F(k, n − p_free)

    (the extra-sum-of-squares test of nested least-squares fits). The check's value is F, its
    limit F's (1 − ``false_alarm``) quantile times ``allowance`` (corner errors shared within a
    view, :data:`SHARED_VIEW_ERROR_ALLOWANCE`): a session whose stage moved as commanded fails it
    at most at the rate ``false_alarm``; the detail gives the p-value of F under independent
    noise and both fits' RMS.
    """
    n, k = int(residual_count), int(constraints)
    dof = n - int(constrained_parameters) - k
    if k <= 0 or dof <= 0 or not (rss_free_px2 > 0 and np.isfinite(rss_constrained_px2)):
        return _untestable(k, dof)
    F = max(0.0, (rss_constrained_px2 - rss_free_px2) / k) / (rss_free_px2 / dof)
    rms_free = float(np.sqrt(2.0 * rss_free_px2 / n))
    rms_con = float(np.sqrt(2.0 * rss_constrained_px2 / n))
    return _f_check(F, k, dof, f"RMS {rms_con:.3f} px with the stage model against {rms_free:.3f} px camera-only",
                    false_alarm, allowance)


#: the advisory axis comparison flags an axis this many of its σ from the board poses' own axis
AXIS_SIGMA_LIMIT = 3.0


def stage_axis_check(axis: StageAxis, T_rig_board: Sequence[np.ndarray], angles_rad: np.ndarray) -> VerdictCheck:
    """Check ``handeye_axis`` (advisory): the axis eq. (H2) fits with the commanded angles against
    the axis of the observed board poses alone (:func:`rigcal.calib.turntable.fit_turntable_axis`,
    which the angles only orient), in units of the H2 axis' σ. A stage that does not turn by the
    commanded angles bends the H2 axis while the poses' own axis stays where it is. Advisory: the
    scale leaves out the poses' axis' own σ, which the minimal fit does not give; the F test of
    ``handeye_residual`` decides."""
    free = fit_turntable_axis(list(T_rig_board), np.asarray(angles_rad, float))
    ang = float(np.arccos(np.clip(abs(float(axis.direction @ free.direction)), 0.0, 1.0)))
    ratio = ang / axis.sigma_direction_rad if axis.sigma_direction_rad > 0 else float("nan")
    passed = bool(np.isfinite(ratio) and ratio <= AXIS_SIGMA_LIMIT)
    detail = (f"the axis fitted with the commanded angles is {np.degrees(ang):.3f}° ({ratio:.2g} σ of "
              f"{np.degrees(axis.sigma_direction_rad):.3f}°) from the axis of the board poses alone")
    return VerdictCheck("handeye_axis", ratio, AXIS_SIGMA_LIMIT, "sigma", passed, detail,
                        "" if passed else STAGE_ACTION, advisory=True)


def _untestable(k: int, dof: int) -> VerdictCheck:
    return VerdictCheck(
        "handeye_residual", float("nan"), float("nan"), "F", False,
        f"the commanded motions could not be tested ({k} constraints, {dof} residual degrees of freedom)",
        "capture more poses of the stage sweep (at least 3 commanded positions seen by the cameras)")


def _f_check(F: float, k: int, dof: int, figures: str, false_alarm: float, allowance: float) -> VerdictCheck:
    """The ``handeye_residual`` check of a statistic F on (k, dof) degrees of freedom."""
    from scipy.stats import f as f_dist

    limit = allowance * float(f_dist.isf(false_alarm, k, dof))
    p = float(f_dist.sf(F, k, dof))
    passed = F <= limit
    verb = "agree with" if passed else "disagree with"
    detail = (f"the commanded motions {verb} the board poses the cameras saw: {figures}, F = {F:.3g} on ({k}, {dof}) "
              f"dof (p = {p:.2g} under independent corner noise; the limit is {allowance:g}x F's "
              f"{1 - false_alarm:.3g} quantile)")
    return VerdictCheck("handeye_residual", float(F), limit, "F", bool(passed), detail,
                        "" if passed else STAGE_ACTION)


def board_translation_covariances(
    models: Mapping[str, CameraModel],
    T_rig_cam: Mapping[str, np.ndarray],
    T_rig_board: Mapping[int, np.ndarray],
    observations: Sequence[BoardObservation],
    variance_px2: float,
) -> dict[int, np.ndarray]:
    """Covariance (3, 3) m² of each board pose's translation in the rig frame, the cameras held:
    ``variance_px2`` (per image coordinate) times the translation block of (JᵀJ)⁻¹, J the corners'
    Jacobian in every camera that saw the view with respect to the board's (rvec, t)."""
    JtJ: dict[int, np.ndarray] = {}
    for o in observations:
        rv, tv = rvec_tvec_from_T(np.asarray(T_rig_board[o.view], float))
        p_rig, Jr, _ = transform_points_jacobians(rv, tv, o.p_board)
        n = o.ids.shape[0]
        Jpose = np.concatenate([Jr, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)  # (n, 3, 6)
        Tcr = invert_T(np.asarray(T_rig_cam[o.camera], float))
        _, Jp, _ = models[o.camera].project_jacobians(p_rig @ Tcr[:3, :3].T + Tcr[:3, 3])
        J = (Jp @ Tcr[:3, :3] @ Jpose).reshape(2 * n, 6)
        JtJ[o.view] = JtJ.get(o.view, np.zeros((6, 6))) + J.T @ J
    return {v: variance_px2 * np.linalg.inv(A)[3:, 3:] for v, A in JtJ.items()}


def linear_stage_check(
    models: Mapping[str, CameraModel],
    T_rig_cam: Mapping[str, np.ndarray],
    T_rig_board: Mapping[int, np.ndarray],
    observations: Sequence[BoardObservation],
    commanded_m: Mapping[int, np.ndarray],
    free_parameters: int,
    *,
    false_alarm: float = STAGE_TEST_FALSE_ALARM,
    allowance: float = SHARED_VIEW_ERROR_ALLOWANCE,
) -> VerdictCheck:
    """Check ``handeye_residual`` of linear stage axes: eq. (H3), t_k = t_0 + M s_k, weighted by each
    board translation's covariance from the camera-only fit (``free_parameters`` unknowns over the
    ``observations``; σ̂² = RSS / (n − p)):

        χ² = Σ_k r_kᵀ Σ_k⁻¹ r_k,   r_k = t_k − t_0 − M s_k,   k = 3 K − 3 (1 + axes)

    is σ²/σ̂² · χ²_k when the stage moved along straight axes in proportion to its commands, so
    F = χ² / k ~ F(k, n − p). M's columns carry each axis' scale, so a steps-per-unit error alone
    is absorbed (it shows in ``scales``); backlash, missed steps and a bent axis are not.
    """
    keys = sorted(k for k in commanded_m if k in T_rig_board)
    rss, n = free_pose_rss(models, T_rig_cam, T_rig_board, observations)
    dof = n - int(free_parameters)
    S = np.array([np.atleast_1d(np.asarray(commanded_m[k], float)) for k in keys]) if keys else np.zeros((0, 1))
    k = 3 * len(keys) - 3 * (1 + S.shape[1])
    if k <= 0 or dof <= 0 or rss <= 0:
        return _untestable(k, dof)
    cov = board_translation_covariances(models, T_rig_cam, T_rig_board, observations, rss / dof)
    rows, rhs = [], []
    for i, key in enumerate(keys):
        W = np.linalg.cholesky(np.linalg.inv(cov[key]))  # W Wᵀ = Σ⁻¹: whitening by Wᵀ
        A = np.kron(np.r_[1.0, S[i]][None, :], np.eye(3))  # (3, 3 (1 + axes)): t_0 then M's columns
        rows.append(W.T @ A)
        rhs.append(W.T @ np.asarray(T_rig_board[key], float)[:3, 3])
    A, b = np.concatenate(rows), np.concatenate(rhs)
    beta, *_ = np.linalg.lstsq(A, b, rcond=None)
    chi2 = float(np.sum((b - A @ beta) ** 2))
    r_m = np.array([np.asarray(T_rig_board[key], float)[:3, 3] - np.kron(np.r_[1.0, S[i]][None, :], np.eye(3)) @ beta
                    for i, key in enumerate(keys)])
    rms_um = 1e6 * float(np.sqrt(np.mean(np.sum(r_m**2, axis=1))))
    return _f_check(chi2 / k, k, dof, f"board translations {rms_um:.3g} µm RMS off straight axes, χ² = {chi2:.4g}",
                    false_alarm, allowance)


def _sparse(blocks: list[tuple[int, slice, np.ndarray]], rows: int, cols: int) -> sp.csr_matrix:
    """Dense blocks (first row, column slice, values (m, k)) -> one sparse (rows, cols) matrix."""
    ri, ci, vals = [], [], []
    for r0, sl, B in blocks:
        m, k = B.shape
        if k == 0:
            continue
        ri.append(np.repeat(np.arange(r0, r0 + m), k))
        ci.append(np.tile(np.arange(sl.start, sl.stop), m))
        vals.append(B.reshape(-1))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(ri), np.concatenate(ci))), shape=(rows, cols))


def _tangent(v: np.ndarray) -> np.ndarray:
    v = v / np.linalg.norm(v)
    a = np.eye(3)[int(np.argmin(np.abs(v)))]
    e1 = np.cross(v, a)
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(v, e1)])


# --- linear axes -----------------------------------------------------------------------------------

@dataclass
class LinearAxes:
    """Linear stage axes in the rig frame: unit ``directions`` (n, 3), ``scales`` (n,) metres of
    board motion per commanded metre, σ of each direction (radians), the angles between the
    axes (radians, (n, n)) and the RMS of eq. (H3) in metres."""

    names: list[str]
    directions: np.ndarray
    scales: np.ndarray
    sigma_direction_rad: np.ndarray
    angles_rad: np.ndarray
    rms_m: float


def fit_linear_axes(T_rig_board: Sequence[np.ndarray], commanded_m: np.ndarray, names: Sequence[str]) -> LinearAxes:
    """Eq. (H3) from board poses (4, 4) and commanded positions (K, n) in metres."""
    S = np.asarray(commanded_m, dtype=float)
    if S.ndim != 2 or S.shape[0] != len(T_rig_board) or S.shape[1] != len(names):
        raise InputError(f"commanded positions must be (poses={len(T_rig_board)}, axes={len(names)}), got {S.shape}")
    tk = np.array([np.asarray(T, float)[:3, 3] for T in T_rig_board])
    A = np.c_[np.ones(len(tk)), S]
    if np.linalg.matrix_rank(A) < A.shape[1] or len(tk) <= A.shape[1]:
        raise DegenerateInputError(
            f"the commanded positions do not move every axis independently ({len(tk)} poses for {len(names)} axes); "
            "move each axis alone over its range, at more poses than axes + 1"
        )
    coef, *_ = np.linalg.lstsq(A, tk, rcond=None)
    res = tk - A @ coef
    dof = len(tk) - A.shape[1]
    s2 = float(np.sum(res**2) / (3 * dof))
    M = coef[1:]  # (n, 3)
    scales = np.linalg.norm(M, axis=1)
    dirs = M / scales[:, None]
    cov = s2 * np.linalg.inv(A.T @ A)[1:, 1:]
    sig = np.sqrt(2.0 * np.diag(cov)) / scales  # two components normal to the axis
    ang = np.arccos(np.clip(dirs @ dirs.T, -1.0, 1.0))
    return LinearAxes(list(names), dirs, scales, sig, ang, float(np.sqrt(np.mean(np.sum(res**2, axis=1)))))
