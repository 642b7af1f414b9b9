"""Tsai's calibration by the radial alignment constraint (seed 000 §10.2; Tsai 1987).

Coplanar points (the five-unknown linear system of eqs. 10.5–10.11), non-coplanar points
(Tsai's seven-unknown form, which also gives the horizontal scale sx), the recovery of the
rotation and translation, the camera constant f and p_z (eqs. 10.12–10.28), and the nonlinear
refinements: f, p_z and κ1 by eq. 10.34, then, for non-coplanar points, every Tsai parameter
including the image centre. Several views: Tsai per view, then one joint refinement with shared
intrinsics on the bundle code.

Frames inside this module. The text's image-plane coordinates have ỹ pointing up (eq. 10.4)
while the camera looks along +z (eqs. 10.29–10.30). Its camera frame is therefore the mirror
image in y of rigcal's (x right, y down, z forward), and so that every rotation stays proper
(det +1, the third row the cross product of the first two) the world is mirrored in y too:

    p_J = F p,   R_J = F R F,   t_J = F t,   F = diag(1, −1, 1).

Only this module (and the affine and nonlinear methods that share its helpers) sees J
quantities; everything returned is in rigcal's frames, ``T_cam_world`` mapping world points
into the camera.

Where the PDF text of the chapter is garbled, the formulas were derived again:

* eq. 10.12: the 2x2 block C = [[u1, u2], [u3, u4]] = R₂/p_y of a rotation has
  ‖R₂‖²_F = 1 + r_zz² and det R₂ = r_zz, so s = 1/p_y² solves s² − U s + D² = 0 with
  D = det C, U = ‖C‖²_F, and the root with |r_zz| ≤ 1 is s = (U + √(U² − 4D²))/2:
  p_y² = (U − √(U² − 4D²)) / (2 D²) (the text drops the square of D), computed here as
  2 / (U + √(U² − 4D²)), which also covers eqs. 10.13–10.14 (D = 0) without a division by zero;
* eqs. 10.20–10.24: r_xz = √(1 − r_xx² − r_xy²), r_yz = −sign(r_xx r_yx + r_xy r_yy) √(1 − r_yx² − r_yy²)
  (orthogonality of the first two rows), and the third row is the cross product of the first
  two (the text's divisions by r_xz, r_yz break down for a board parallel to the image);
* the sign fix when f < 0 (after eq. 10.28) negates r_xz, r_yz, r_zx and r_zy together, the
  other rotation of the same first 2x2 block (negating r_zx, r_zy alone would not leave a rotation);
* eqs. 10.26–10.27: with ỹ already in sensor units (eq. 10.4) the rows are (y_c, −ỹ) and the
  right side w ỹ with w = r_zx x + r_zy y (+ r_zz z), from ỹ (w + p_z) = f y_c.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .bundle import BoardObservation, BundleResult, bundle_adjust
from .errors import DegenerateInputError, InputError, SolverError
from .geometry import T_from_rvec_tvec, invert_T, make_T, rvec_tvec_from_T, transform_points_jacobians
from .lsq import solve_least_squares
from .models.tsai import TsaiModel
from .trace import NULL_TRACE, Trace
from .verdict import VerdictCheck

F_MIRROR = np.diag([1.0, -1.0, 1.0])

#: Relative depth spread (smallest / largest singular value of the centred points) below
#: which points count as coplanar.
COPLANAR_RATIO = 1e-3
#: Condition 2 of §10.2: the world origin must image at least this fraction of the image
#: half-height away from the row through the centre (p_y not close to zero).
MIN_ORIGIN_ROW_OFFSET = 0.5
#: Refuse a coplanar view whose plane is tilted less than this from the image plane:
#: f and p_z then scale together and cannot be separated (eq. 10.26 loses rank).
MIN_TILT_DEG = 2.0
#: Refuse when the refined f is this uncertain (one standard deviation relative to f).
MAX_REL_SIGMA_F = 0.05


# --- sensor ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sensor:
    """Sensor constants of Tsai's model (pixel units by default: dx = dy = 1).

    ``dx``, ``dy`` centre-to-centre element distances (sensor unit, e.g. mm); ``ncx`` sensor
    elements and ``nfx`` frame pixels per line (default: the image width); ``cx``, ``cy`` the
    nominal image centre in pixels (default eqs. 10.1–10.2, the centre of the array).
    """

    dx: float = 1.0
    dy: float = 1.0
    ncx: float | None = None
    nfx: float | None = None
    cx: float | None = None
    cy: float | None = None
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        for key in ("dx", "dy", "ncx", "nfx"):
            v = getattr(self, key)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"sensor {key} must be a positive number, got {v!r}")

    def constants(self, image_size: tuple[int, int]) -> dict[str, float]:
        """``dx dy ncx nfx`` for a model of this image size."""
        w = image_size[0]
        return {
            "dx": float(self.dx),
            "dy": float(self.dy),
            "ncx": float(self.ncx if self.ncx is not None else w),
            "nfx": float(self.nfx if self.nfx is not None else w),
        }

    def centre(self, image_size: tuple[int, int]) -> tuple[float, float]:
        """Nominal image centre (pixels), eqs. 10.1–10.2 when not given."""
        w, h = image_size
        return (
            float(self.cx if self.cx is not None else (w - 1) / 2.0),
            float(self.cy if self.cy is not None else (h - 1) / 2.0),
        )

    def pitch(self, image_size: tuple[int, int]) -> tuple[float, float]:
        """Effective pixel pitch (dpx, dpy) = (dx ncx / nfx, dy), sensor unit per pixel."""
        c = self.constants(image_size)
        return c["dx"] * c["ncx"] / c["nfx"], c["dy"]


def image_plane(q: np.ndarray, dpx: float, dpy: float, cx: float, cy: float, sx: float = 1.0) -> np.ndarray:
    """Eqs. 10.3–10.4: pixels (N, 2) = (column j, row i) -> image-plane (x̃, ỹ) (N, 2), ỹ up.

    x̃ = dpx (j − cx) / sx, ỹ = −dpy (i − cy): Tsai's sx is the inverse of the text's τx and
    dpx = dx ncx / nfx his correction for a frame grabber that resamples the lines.
    """
    q = np.asarray(q, dtype=float)
    return np.stack([dpx * (q[:, 0] - cx) / sx, -dpy * (q[:, 1] - cy)], axis=1)


def pose_from_J(R_J: np.ndarray, t_J: np.ndarray) -> np.ndarray:
    """T_cam_world (4, 4) in rigcal's frames from a J-frame rotation (3, 3) and translation (3,)."""
    return make_T(F_MIRROR @ R_J @ F_MIRROR, F_MIRROR @ t_J)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation (det +1) closest to M (3, 3) in the Frobenius norm."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def rpy_rotation(M: np.ndarray) -> np.ndarray:
    """Willson's orthonormalisation of an estimated rotation M (3, 3): roll-pitch-yaw angles
    read from r1, r4, r7 and r2, r3, r5, r6 (his ``solve_RPY_transform``), rebuilt by
    ``apply_RPY_transform`` (R = Rz(γ) Ry(β) Rx(α)). Conjugation by F_MIRROR commutes with it.
    """
    r1, r2, r3, r4, r5, r6, r7, _, _ = np.asarray(M, dtype=float).ravel()
    g = np.arctan2(r4, r1)
    sg, cg = np.sin(g), np.cos(g)
    b = np.arctan2(-r7, r1 * cg + r4 * sg)
    a = np.arctan2(r3 * sg - r6 * cg, r5 * cg - r2 * sg)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    return np.array([
        [cb * cg, cg * sa * sb - ca * sg, sa * sg + ca * cg * sb],
        [cb * sg, sa * sb * sg + ca * cg, ca * sb * sg - cg * sa],
        [-sb, cb * sa, ca * cb],
    ])


ORTHONORMALIZE = {"svd": nearest_rotation, "rpy": rpy_rotation}


# --- input checks ------------------------------------------------------------------------
def check_correspondences(p_world: Any, q: Any, what: str = "view") -> tuple[np.ndarray, np.ndarray]:
    """Validate world points (N, 3) and pixels (N, 2); returns float64 copies."""
    p = np.asarray(p_world, dtype=float)
    qq = np.asarray(q, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{what}: world points must have shape (N, 3), got {p.shape}")
    if qq.ndim != 2 or qq.shape[1] != 2:
        raise InputError(f"{what}: pixels must have shape (N, 2), got {qq.shape}")
    if p.shape[0] != qq.shape[0]:
        raise InputError(f"{what}: {p.shape[0]} world points but {qq.shape[0]} pixels; they must pair up")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(qq))):
        raise InputError(f"{what}: the correspondences contain NaN or infinity; remove those points")
    return p.copy(), qq.copy()


def planarity(p: np.ndarray) -> tuple[float, np.ndarray]:
    """(smallest / largest singular value of the centred points, T_world_plane (4, 4)).

    T_world_plane maps plane coordinates (x, y, 0) into the world; it is the identity when the
    points already lie in z = 0, so that the user's own origin is tried first.
    """
    c = p.mean(axis=0)
    _, s, Vt = np.linalg.svd(p - c, full_matrices=False)
    ratio = float(s[2] / s[0]) if s[0] > 0 else 0.0
    extent = float(s[0]) / np.sqrt(p.shape[0])
    if np.max(np.abs(p[:, 2])) <= 1e-9 * max(extent, 1e-300):
        return ratio, np.eye(4)
    R = Vt.T.copy()
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return ratio, make_T(R, c)


# --- results -----------------------------------------------------------------------------
@dataclass
class TsaiViewResult:
    """One view calibrated by Tsai's method.

    ``model`` the Tsai camera; ``T_cam_world`` (4, 4); ``rms_px`` the RMS reprojection error
    (pixels) of the final model; ``sigma`` one standard deviation per refined parameter
    (model parameters and ``tz``); ``origin`` the world point (3,) used as the origin of the
    linear solution (the user's origin unless it broke the placement conditions);
    ``stages`` the intermediate values, in order.
    """

    model: TsaiModel
    T_cam_world: np.ndarray
    rms_px: float
    residuals: np.ndarray
    sigma: dict[str, float] = field(default_factory=dict)
    coplanar: bool = True
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    origin_moved: bool = False
    stages: dict[str, Any] = field(default_factory=dict)


# --- placement conditions of §10.2 -------------------------------------------------------
def _homography(xy: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Normalised DLT homography (3, 3) from plane (x, y) (N, 2) to pixels (N, 2)."""
    def norm(a: np.ndarray) -> np.ndarray:
        c = a.mean(axis=0)
        s = np.sqrt(2.0) / max(np.mean(np.linalg.norm(a - c, axis=1)), 1e-300)
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    Ta, Tb = norm(xy), norm(q)
    a = np.c_[xy, np.ones(len(xy))] @ Ta.T
    b = np.c_[q, np.ones(len(q))] @ Tb.T
    rows = []
    for (x, y, _), (u, v, _) in zip(a, b):
        rows.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        rows.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    _, _, Vt = np.linalg.svd(np.asarray(rows))
    Hn = Vt[-1].reshape(3, 3)
    return np.linalg.solve(Tb, Hn @ Ta)


def placement_ok(q0: np.ndarray, w0_sign: float, image_size: tuple[int, int], cy: float) -> tuple[bool, bool]:
    """Conditions 1 and 2 of §10.2 for an origin imaged at ``q0`` (2,) (homogeneous sign ``w0_sign``).

    1: the origin is not in the field of view (outside the image, or behind the camera — then it
    is also refused, since a negative p_z is not what the method expects);
    2: it does not image close to the row through the centre, where p_y would vanish. The text
    says "the y axis"; what the method needs is p_y ≠ 0, i.e. ỹ of the origin ≠ 0.
    """
    w, h = image_size
    if w0_sign <= 0:
        return False, False
    inside = -0.5 <= q0[0] <= w - 0.5 and -0.5 <= q0[1] <= h - 0.5
    far_from_row = abs(q0[1] - cy) >= MIN_ORIGIN_ROW_OFFSET * h / 2.0
    return (not inside), far_from_row


def choose_origin(
    xy: np.ndarray, q: np.ndarray, image_size: tuple[int, int], cy: float
) -> tuple[np.ndarray, bool, dict[str, Any]]:
    """A plane point (2,) to use as the world origin so that conditions 1 and 2 hold.

    The user's origin (0, 0) is kept when it satisfies both. Otherwise the candidates are the
    plane points that image at (cx ± 0.75 w or cx, cy ± 0.75 h), outside the image and far from
    the centre row; a candidate must lie on the visible side of the plane's horizon; the one
    closest to the points wins. Raises DegenerateInputError when none qualifies.
    """
    w, h = image_size
    H = _homography(xy, q)
    data_w = np.sign(np.mean((np.c_[xy, np.ones(len(xy))] @ H.T)[:, 2]))
    Hs = H * data_w  # homogeneous coordinate positive on the visible side
    o = Hs @ np.array([0.0, 0.0, 1.0])
    q0 = o[:2] / o[2] if abs(o[2]) > 1e-300 else np.array([np.inf, np.inf])
    c1, c2 = placement_ok(q0, o[2], image_size, cy)
    info: dict[str, Any] = {"user_origin_px": q0, "condition1": c1, "condition2": c2}
    if c1 and c2:
        return np.zeros(2), False, info
    Hinv = np.linalg.inv(Hs)
    centroid = xy.mean(axis=0)
    extent = float(np.max(np.linalg.norm(xy - centroid, axis=1)))
    best = None
    for du in (-0.75 * w, 0.0, 0.75 * w):
        for dv in (-0.75 * h, 0.75 * h):
            target = np.array([(w - 1) / 2.0 + du, cy + dv, 1.0])
            m = Hinv @ target
            if m[2] <= 1e-12 * np.linalg.norm(m):
                continue  # beyond the horizon of the plane
            cand = m[:2] / m[2]
            back = Hs @ np.r_[cand, 1.0]
            ok1, ok2 = placement_ok(back[:2] / back[2], back[2], image_size, cy)
            dist = float(np.linalg.norm(cand - centroid))
            if ok1 and ok2 and dist < 50.0 * max(extent, 1e-300):
                if best is None or dist < best[0]:
                    best = (dist, cand, target[:2])
    if best is None:
        raise DegenerateInputError(
            "Tsai's method (§10.2) needs a world origin out of view and away from the image's centre row, "
            "and no point of the target plane within 50 target sizes images there: the target covers too "
            "little of the image (or is seen too obliquely). Fill more of the image with the target"
        )
    info["moved_to_px"] = best[2]
    return best[1], True, info


# --- coplanar linear solution (eqs. 10.5–10.28) -------------------------------------------
def _py_from_u(u1: float, u2: float, u3: float, u4: float) -> float:
    """|p_y| from the 2x2 block (eq. 10.12 re-derived, see the module; 10.13–10.14 included)."""
    U = u1 * u1 + u2 * u2 + u3 * u3 + u4 * u4
    D = u1 * u4 - u2 * u3
    disc = max(U * U - 4.0 * D * D, 0.0)
    if U <= 0:
        raise DegenerateInputError("the radial-alignment system has the zero solution; the points are degenerate")
    return float(np.sqrt(2.0 / (U + np.sqrt(disc))))


def _far_point(xt: np.ndarray) -> int:
    """Index of the image point farthest from the image centre (the sign test of p_y)."""
    return int(np.argmax(np.sum(xt * xt, axis=1)))


def _solve_f_pz(yc: np.ndarray, w: np.ndarray, yt: np.ndarray) -> tuple[float, float, float]:
    """Eqs. 10.25–10.28: (f, p_z) from f y_c − ỹ p_z = w ỹ by least squares (SVD); and the
    column-normalised condition ratio s_min / s_max of the system."""
    A = np.stack([yc, -yt], axis=1)
    b = w * yt
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    sol, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    s = np.linalg.svd(A / scale, compute_uv=False)
    return float(sol[0] / scale[0]), float(sol[1] / scale[1]), float(s[-1] / s[0])


def coplanar_linear(P: np.ndarray, xt: np.ndarray, trace: Trace = NULL_TRACE) -> dict[str, Any]:
    """Coplanar Tsai in the J frame: P (N, 3) with z = 0, image-plane points xt (N, 2) (ỹ up).

    Returns ``R`` (3, 3) proper rotation, ``t`` (3,) and ``f`` (sensor unit), all J frame, and
    the intermediate ``u``, ``condition`` of eq. 10.26. Implements eqs. 10.5–10.28.
    """
    x, y = P[:, 0], P[:, 1]
    X, Y = xt[:, 0], xt[:, 1]
    A = np.stack([Y * x, Y * y, -X * x, -X * y, Y], axis=1)  # eq. 10.5
    u, *_ = np.linalg.lstsq(A, X, rcond=None)  # eq. 10.11 by SVD
    u1, u2, u3, u4, u5 = u
    trace.stage("tsai/linear", u=u, rank=int(np.linalg.matrix_rank(A)))
    py = _py_from_u(u1, u2, u3, u4)

    k = _far_point(xt)
    for sign in (1.0, -1.0):  # the farthest-point rule for the sign of p_y
        p_y = sign * py
        rxx, rxy, ryx, ryy, px = u1 * p_y, u2 * p_y, u3 * p_y, u4 * p_y, u5 * p_y  # eqs. 10.15–10.19
        xi_x = rxx * x[k] + rxy * y[k] + px
        xi_y = ryx * x[k] + ryy * y[k] + p_y
        if np.sign(xi_x) == np.sign(X[k]) and np.sign(xi_y) == np.sign(Y[k]):
            break
    trace.stage("tsai/py_sign", py=p_y, far_point=k)

    rxz = np.sqrt(max(1.0 - rxx * rxx - rxy * rxy, 0.0))  # eq. 10.20
    ryz = np.sqrt(max(1.0 - ryx * ryx - ryy * ryy, 0.0))  # eq. 10.21
    if rxx * ryx + rxy * ryy > 0:
        ryz = -ryz
    r1 = np.array([rxx, rxy, rxz])
    r2 = np.array([ryx, ryy, ryz])
    R = nearest_rotation(np.stack([r1, r2, np.cross(r1, r2)]))  # eqs. 10.22–10.24 as a cross product
    for attempt in range(2):
        yc = R[1, 0] * x + R[1, 1] * y + p_y
        w = R[2, 0] * x + R[2, 1] * y
        f, pz, cond = _solve_f_pz(yc, w, Y)
        if f > 0 or attempt == 1:
            break
        R = R * np.array([[1, 1, -1], [1, 1, -1], [-1, -1, 1]])  # the other rotation, f < 0 fix
    trace.stage("tsai/f_pz", f=f, pz=pz, R=R, condition=cond)
    return {"R": R, "t": np.array([px, p_y, pz]), "f": f, "u": u, "condition": cond}


def noncoplanar_linear(
    P: np.ndarray, xt: np.ndarray, trace: Trace = NULL_TRACE, orthonormalize: str = "svd"
) -> dict[str, Any]:
    """Non-coplanar Tsai (Tsai 1987, seven unknowns) in the J frame.

    ``xt`` (N, 2) are image-plane points computed with sx = 1. The radial alignment
    x̃ y_c = sx ỹ x_c, divided by p_y, is linear in
    a = (sx r_x / p_y, sx p_x / p_y, r_y / p_y) (7 unknowns): rows (ỹ x, ỹ y, ỹ z, ỹ, −x̃ x, −x̃ y, −x̃ z),
    right side x̃. Then |p_y| = 1/‖a5..7‖, sx = ‖a1..3‖ |p_y|, the sign of p_y by the
    farthest-point rule, r_z = r_x × r_y, and (f, p_z) from the y equations (eq. 10.25 with z).
    ``orthonormalize``: ``svd`` (nearest rotation) or ``rpy`` (Willson's, see :func:`rpy_rotation`).
    """
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    X, Y = xt[:, 0], xt[:, 1]
    A = np.stack([Y * x, Y * y, Y * z, Y, -X * x, -X * y, -X * z], axis=1)
    a, *_ = np.linalg.lstsq(A, X, rcond=None)
    trace.stage("tsai/linear", u=a, rank=int(np.linalg.matrix_rank(A)))
    n_y = np.linalg.norm(a[4:7])
    if n_y <= 0:
        raise DegenerateInputError("the radial-alignment system gives r_y = 0; the points are degenerate")
    py = 1.0 / n_y
    sx = float(np.linalg.norm(a[0:3]) * py)
    k = _far_point(xt)
    for sign in (1.0, -1.0):
        p_y = sign * py
        rx = a[0:3] * p_y / sx
        px = a[3] * p_y / sx
        ry = a[4:7] * p_y
        xi_x = rx @ P[k] + px
        xi_y = ry @ P[k] + p_y
        if np.sign(xi_x) == np.sign(X[k]) and np.sign(xi_y) == np.sign(Y[k]):
            break
    trace.stage("tsai/py_sign", py=p_y, sx=sx, far_point=k)
    R = ORTHONORMALIZE[orthonormalize](np.stack([rx, ry, np.cross(rx, ry)]))
    yc = P @ R[1] + p_y
    w = P @ R[2]
    f, pz, cond = _solve_f_pz(yc, w, Y)
    if f <= 0:
        raise DegenerateInputError(
            f"non-coplanar Tsai gives a negative camera constant (f = {f:.4g}): the world points are "
            "mirrored relative to the image (a left-handed world frame, or u and v swapped); check the "
            "point file's axes"
        )
    trace.stage("tsai/f_pz", f=f, pz=pz, R=R, condition=cond)
    return {"R": R, "t": np.array([px, p_y, pz]), "f": f, "sx": sx, "u": a, "condition": cond}


# --- refinements -------------------------------------------------------------------------
def refine_f_pz_kappa1(
    P: np.ndarray, xt: np.ndarray, R: np.ndarray, t: np.ndarray, f: float, dpy: float,
    trace: Trace = NULL_TRACE, coordinates: str = "y",
) -> tuple[float, float, float, np.ndarray]:
    """Eq. 10.34 by nonlinear regression: (f, p_z, κ1) from ỹ (1 + κ1 r²) = f y_c / z_c (J frame).

    ``coordinates="y"`` uses the y equations only, as the text does (x is affected by τx);
    ``"xy"`` adds the x equations x̃ (1 + κ1 r²) = f x_c / z_c, as Tsai 1987 and Willson's
    ``ncc_compute_exact_f_and_Tz`` do once sx is known. Residuals are divided by dpy so that
    they are in (undistorted-plane) pixels. Starts from κ1 = 0 and the linear f, p_z. Returns
    f, p_z, κ1 and their standard deviations (3,).
    """
    if coordinates not in ("y", "xy"):
        raise InputError(f"coordinates must be 'y' or 'xy', got {coordinates!r}")
    X, Y = xt[:, 0], xt[:, 1]
    r2 = X * X + Y * Y
    yc0 = P @ R[1] + t[1]
    xc0 = P @ R[0] + t[0]
    w = P @ R[2]

    def fun(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ff, pz, k1 = v
        zc = w + pz
        res = (Y * (1.0 + k1 * r2) - ff * yc0 / zc) / dpy
        J = np.stack([-yc0 / zc, ff * yc0 / zc**2, Y * r2], axis=1) / dpy
        if coordinates == "xy":
            rx = (X * (1.0 + k1 * r2) - ff * xc0 / zc) / dpy
            Jx = np.stack([-xc0 / zc, ff * xc0 / zc**2, X * r2], axis=1) / dpy
            res, J = np.r_[rx, res], np.r_[Jx, J]
        return res, J

    sol = solve_least_squares(fun, np.array([f, t[2], 0.0]), trace=trace, trace_name="tsai/refine_f_pz_k1")
    rms = float(np.sqrt(np.mean(sol.residuals**2)))
    trace.stage("tsai/refine_f_pz_k1", f=sol.x[0], pz=sol.x[1], kappa1=sol.x[2], rms=rms)
    return float(sol.x[0]), float(sol.x[1]), float(sol.x[2]), sol.sigma


def refine_full(
    model: TsaiModel, T_cam_world: np.ndarray, p: np.ndarray, q: np.ndarray, *,
    free: tuple[str, ...] = ("f", "kappa1", "sx", "cx", "cy"), trace: Trace = NULL_TRACE,
) -> tuple[TsaiModel, np.ndarray, np.ndarray, dict[str, float]]:
    """Reprojection-error refinement of the Tsai parameters in ``free`` and the pose of one view.

    Unknowns: the free model parameters, then the rotation vector and translation of
    T_cam_world; residuals project(T p) − q in pixels (N·2,). Returns the model, T_cam_world,
    residuals (N, 2) and one standard deviation per free parameter (plus ``tz``).
    """
    names = list(model.param_names)
    idx = [names.index(n) for n in free]
    base = model.params.copy()
    rv0, tv0 = rvec_tvec_from_T(T_cam_world)
    x0 = np.r_[base[idx], rv0, tv0]
    k = len(idx)

    def unpack(x: np.ndarray) -> TsaiModel:
        pp = base.copy()
        pp[idx] = x[:k]
        return model.with_params(pp)

    def fun(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = unpack(x)
        pc, Jr, Rm = transform_points_jacobians(x[k:k + 3], x[k + 3:k + 6], p)
        qq, Jp, Jk = m.project_jacobians(pc)
        n = p.shape[0]
        J = np.empty((n, 2, k + 6))
        J[:, :, :k] = Jk[:, :, idx]
        J[:, :, k:k + 3] = Jp @ Jr
        J[:, :, k + 3:] = Jp
        return (qq - q).reshape(-1), J.reshape(2 * n, -1)

    try:
        sol = solve_least_squares(fun, x0, trace=trace, trace_name="tsai/refine_full")
    except (ValueError, FloatingPointError) as e:  # a model step outside its domain
        raise SolverError(f"Tsai full refinement failed: {e}") from None
    m = unpack(sol.x)
    T = T_from_rvec_tvec(sol.x[k:k + 3], sol.x[k + 3:k + 6])
    sigma = {n: float(s) for n, s in zip(free, sol.sigma[:k])}
    sigma["tz"] = float(sol.sigma[k + 5])
    res = sol.residuals.reshape(-1, 2)
    trace.stage("tsai/refine_full", rms_px=float(np.sqrt(np.mean(np.sum(res**2, axis=1)))), **m.params_dict())
    return m, T, res, sigma


# --- one view ----------------------------------------------------------------------------
def calibrate_view(
    p_world: Any, q: Any, image_size: tuple[int, int], sensor: Sensor | None = None, *,
    fix_center: bool = False, refine: bool = True, full: bool | None = None, trace: Trace = NULL_TRACE,
    what: str = "view", orthonormalize: str = "svd", coordinates: str = "y", form: str = "auto",
) -> TsaiViewResult:
    """Tsai's method on one view; coplanar or non-coplanar is decided from the points.

    ``p_world`` (N, 3) in any length unit (the translation comes out in it); ``q`` (N, 2) pixels;
    ``sensor`` the constants (pixel units when None). Coplanar points: §10.2 with the placement
    conditions checked and the origin moved when needed, then f, p_z, κ1 by eq. 10.34 (sx = 1 and
    the nominal centre stay fixed: one plane cannot determine them). Non-coplanar points: the
    seven-unknown form, eq. 10.34, then (``full``, default True) every parameter including the
    centre unless ``fix_center``. ``orthonormalize`` and ``coordinates`` choose the variants of
    :func:`noncoplanar_linear` and :func:`refine_f_pz_kappa1` (defaults: the text's). ``form``:
    ``auto`` decides from the points; ``coplanar`` or ``noncoplanar`` insists, and points that do not
    fit it are refused with DegenerateInputError.
    """
    sensor = sensor or Sensor()
    if orthonormalize not in ORTHONORMALIZE:
        raise InputError(f"orthonormalize must be one of {sorted(ORTHONORMALIZE)}, got {orthonormalize!r}")
    p, q = check_correspondences(p_world, q, what)
    w, h = (int(v) for v in image_size)
    if p.shape[0] < 7:
        raise DegenerateInputError(
            f"{what}: Tsai's method needs at least 7 points (5 unknowns coplanar, 7 non-coplanar, "
            f"more than that for a least-squares fit); got {p.shape[0]}"
        )
    consts = sensor.constants((w, h))
    dpx, dpy = sensor.pitch((w, h))
    cx, cy = sensor.centre((w, h))
    ratio, T_world_plane = planarity(p)
    coplanar = ratio < COPLANAR_RATIO
    if form not in ("auto", "coplanar", "noncoplanar"):
        raise InputError(f"form must be 'auto', 'coplanar' or 'noncoplanar', got {form!r}")
    if form == "noncoplanar" and coplanar:
        raise DegenerateInputError(
            f"{what}: the non-coplanar form of Tsai's method needs points at several depths, but these lie "
            f"in one plane (depth spread ratio {ratio:.2g} < {COPLANAR_RATIO}); the seven unknowns are not "
            "determined. Use the coplanar form, or add points off the plane"
        )
    if form == "coplanar" and not coplanar:
        raise DegenerateInputError(
            f"{what}: the coplanar form of Tsai's method needs points in one plane, but their depth spread "
            f"ratio is {ratio:.2g} (>= {COPLANAR_RATIO}); use the non-coplanar form"
        )
    stages: dict[str, Any] = {"planarity": ratio}
    trace.stage("tsai/input", p=p, q=q, coplanar=coplanar, planarity=ratio)

    if coplanar:
        T_plane_world = invert_T(T_world_plane)
        P = p @ T_plane_world[:3, :3].T + T_plane_world[:3, 3]
        P[:, 2] = 0.0
        o_xy, moved, info = choose_origin(P[:, :2], q, (w, h), cy)
        stages["placement"] = info
        trace.stage("tsai/placement", origin=o_xy, moved=moved, **{k: v for k, v in info.items()})
        P0 = P - np.r_[o_xy, 0.0]
        xt = image_plane(q, dpx, dpy, cx, cy)
        lin = coplanar_linear(P0 @ F_MIRROR, xt, trace)
        stages["linear"] = lin
        R, t, f = lin["R"], lin["t"], lin["f"]
        tilt = float(np.degrees(np.arccos(min(abs(R[2, 2]), 1.0))))
        stages["tilt_deg"] = tilt
        if tilt < MIN_TILT_DEG or lin["condition"] < 1e-9:
            raise DegenerateInputError(
                f"{what}: the board is nearly parallel to the image (tilted {tilt:.2f} degrees, at least "
                f"{MIN_TILT_DEG} needed): coplanar Tsai cannot tell the camera constant f from the distance "
                "p_z (eq. 10.26 loses rank). Tilt the board by 20 degrees or more"
            )
        if f <= 0:
            raise SolverError(f"{what}: coplanar Tsai gives no positive camera constant (f = {f:.4g})")
        sig = {}
        if refine:
            f, pz, k1, s = refine_f_pz_kappa1(P0 @ F_MIRROR, xt, R, t, f, dpy, trace, coordinates)
            t = np.r_[t[:2], pz]
            sig = {"f": float(s[0]), "tz": float(s[1]), "kappa1": float(s[2])}
            if not np.isfinite(f) or f <= 0 or pz <= 0:
                raise SolverError(f"{what}: the refinement of f, p_z, κ1 left f = {f:.4g}, p_z = {pz:.4g}")
            if np.isfinite(sig["f"]) and sig["f"] > MAX_REL_SIGMA_F * f:
                raise DegenerateInputError(
                    f"{what}: f is not determined (sigma {sig['f']:.3g} is more than {MAX_REL_SIGMA_F:.0%} "
                    f"of f = {f:.4g}); tilt the board more or use more points"
                )
        else:
            k1 = 0.0
        T_cam_plane0 = pose_from_J(R, t)
        T_cam_world = T_cam_plane0 @ make_T(np.eye(3), -np.r_[o_xy, 0.0]) @ T_plane_world
        model = TsaiModel((w, h), np.array([f, k1, 1.0, cx, cy]), **consts)
        origin = (T_world_plane @ np.r_[o_xy, 0.0, 1.0])[:3]
        res = model.project(p @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]) - q
    else:
        moved = False
        origin = np.zeros(3)
        xt = image_plane(q, dpx, dpy, cx, cy)
        lin = noncoplanar_linear(p @ F_MIRROR, xt, trace, orthonormalize)
        stages["linear"] = lin
        R, t, f, sx = lin["R"], lin["t"], lin["f"], lin["sx"]
        xt_s = xt / np.array([sx, 1.0])
        sig = {}
        k1 = 0.0
        if refine:
            f, pz, k1, s = refine_f_pz_kappa1(p @ F_MIRROR, xt_s, R, t, f, dpy, trace, coordinates)
            t = np.r_[t[:2], pz]
            sig = {"f": float(s[0]), "tz": float(s[1]), "kappa1": float(s[2])}
        T_cam_world = pose_from_J(R, t)
        model = TsaiModel((w, h), np.array([f, k1, sx, cx, cy]), **consts)
        stages["basic"] = {"model": model, "T_cam_world": T_cam_world}
        if refine and (full is None or full):
            free = ("f", "kappa1", "sx") if fix_center else ("f", "kappa1", "sx", "cx", "cy")
            model, T_cam_world, res, sig = refine_full(model, T_cam_world, p, q, free=free, trace=trace)
        res = model.project(p @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]) - q
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    trace.stage("tsai/view", rms_px=rms, T=T_cam_world, frame="cam0/world", residuals=res)
    return TsaiViewResult(
        model=model, T_cam_world=T_cam_world, rms_px=rms, residuals=res, sigma=sig, coplanar=coplanar,
        origin=origin, origin_moved=moved, stages=stages,
    )


# --- several views -----------------------------------------------------------------------
@dataclass
class TsaiMultiResult:
    """Tsai per view, then one joint refinement with shared intrinsics.

    ``model`` the shared camera; ``T_cam_world[v]`` (4, 4) per view; ``per_view`` the single-view
    results that started it; ``bundle`` the joint refinement (sigma, residuals, RMS per view),
    None for a single view (then the single-view refinement is the result).
    """

    model: TsaiModel
    T_cam_world: list[np.ndarray]
    per_view: list[TsaiViewResult]
    bundle: BundleResult | None
    sigma: dict[str, float]
    rms_px: float


def calibrate_views(
    views: list[tuple[Any, Any]], image_size: tuple[int, int], sensor: Sensor | None = None, *,
    fix_center: bool = False, trace: Trace = NULL_TRACE, **options: Any,
) -> TsaiMultiResult:
    """Several views ``[(p_world (N, 3), q (N, 2)), ...]`` of one camera: Tsai per view (no full
    refinement), then :func:`rigcal.calib.bundle.bundle_adjust` on f, κ1, sx, cx, cy (cx, cy held
    at the nominal centre with ``fix_center``) and every view's pose.

    The shared start is the median of the per-view f and κ1, the median sx of the non-coplanar
    views (1 when all are coplanar) and the nominal centre. One view gives the single-view result.
    """
    if not views:
        raise InputError("no views given; pass at least one (world points, pixels) pair")
    sensor = sensor or Sensor()
    w, h = (int(v) for v in image_size)
    if len(views) == 1:
        r = calibrate_view(views[0][0], views[0][1], (w, h), sensor, fix_center=fix_center, trace=trace,
                           what="view 0", **options)
        return TsaiMultiResult(r.model, [r.T_cam_world], [r], None, dict(r.sigma), r.rms_px)
    per = []
    for i, (p, q) in enumerate(views):
        trace.progress(i, len(views), f"Tsai on view {i}")
        per.append(calibrate_view(p, q, (w, h), sensor, fix_center=True, full=False, trace=trace,
                                  what=f"view {i}", **options))
    f0 = float(np.median([r.model.param("f") for r in per]))
    k0 = float(np.median([r.model.param("kappa1") for r in per]))
    sxs = [r.model.param("sx") for r in per if not r.coplanar]
    sx0 = float(np.median(sxs)) if sxs else 1.0
    cx, cy = sensor.centre((w, h))
    model = per[0].model.with_params(np.array([f0, k0, sx0, cx, cy]))
    obs = []
    for i, (p, q) in enumerate(views):
        pp, qq = check_correspondences(p, q, f"view {i}")
        obs.append(BoardObservation("cam0", i, np.arange(pp.shape[0]), qq, pp))
    free = ["f", "kappa1", "sx"] + ([] if fix_center else ["cx", "cy"])
    trace.stage("tsai/joint_start", f=f0, kappa1=k0, sx=sx0, views=len(views))
    bundle = bundle_adjust(
        {"cam0": model}, {"cam0": np.eye(4)}, {i: r.T_cam_world for i, r in enumerate(per)}, obs,
        free={"cam0": free}, trace=trace,
    )
    return _multi_result(bundle, per)


def _multi_result(bundle: BundleResult, per: list[TsaiViewResult]) -> TsaiMultiResult:
    model = bundle.models["cam0"]
    if not isinstance(model, TsaiModel):
        raise SolverError("the joint refinement did not return a Tsai model")
    Ts = [bundle.T_rig_board[v] for v in sorted(bundle.T_rig_board)]
    return TsaiMultiResult(model, Ts, per, bundle, dict(bundle.sigma["cam0"]), bundle.rms_total_px)


# --- the method's own check ----------------------------------------------------------------
#: what calibrates the image centre that one coplanar view cannot
CENTRE_ACTION = "give a non-coplanar target or several views, or --fix-center to hold it at the sensor's centre"


def single_view_check(result: TsaiMultiResult, fix_center: bool) -> VerdictCheck:
    """Check ``tsai_single_view``: is the image centre calibrated?

    §10.2 of seed 000 ends, after eq. 10.34: "Since the calibration points were in a plane, the
    scale factor τ_x cannot be determined. Also, the location of the image center, c_x and c_y,
    has not been calibrated." One coplanar view therefore holds (cx, cy) at the sensor's nominal
    centre and sx at 1 (:func:`calibrate_view`), and its f and σ_f hold only if the centre really
    is there. Value: the terms held that nobody asked to hold (cx and cy: 2, else 0), limit 0.
    Passes for non-coplanar points or several views (the centre is refined), and for a centre held
    by ``fix_center``, saying so.
    """
    m = result.model
    cx, cy = m.param("cx"), m.param("cy")
    f, sf = m.param("f"), result.sigma.get("f", float("nan"))
    single_plane = result.bundle is None and result.per_view[0].coplanar
    if fix_center:
        detail = f"image centre held at the sensor's centre ({cx:.1f}, {cy:.1f}) px, as --fix-center asks"
        if single_plane:
            detail += "; sx held at 1 (one coplanar view cannot determine it, §10.2)"
        return VerdictCheck("tsai_single_view", 0.0, 0.0, "terms", True, detail)
    if single_plane:
        return VerdictCheck(
            "tsai_single_view", 2.0, 0.0, "terms", False,
            f"image centre (cx, cy) not calibrated: one coplanar view (Tsai's method, Jain, Kasturi & Schunck "
            f"§10.2); held at the sensor's centre ({cx:.1f}, {cy:.1f}) px and sx at 1, so f = {f:.4g} ± {sf:.2g} "
            "holds only if the true centre is there",
            CENTRE_ACTION)
    how = ("several views" if result.bundle is not None else "non-coplanar points")
    return VerdictCheck("tsai_single_view", 0.0, 0.0, "terms", True,
                        f"image centre calibrated from {how}: ({cx:.1f}, {cy:.1f}) px")
