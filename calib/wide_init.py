"""A start for wide-angle models (fields of view up to and past 180°) that needs no homography.

Zhang's start (``calib/init.py``) fits a homography per view, which a fisheye's corners are not:
far off axis it is biased, for corners past 90° it is meaningless, and a view whose few corners
happen to be collinear stops the run. This start is the linear calibration of

    D. Scaramuzza, A. Martinelli and R. Siegwart, "A Flexible Technique for Accurate
    Omnidirectional Camera Calibration and Structure from Motion", ICVS 2006, §4,

then a fit of the requested model to the rays it found:

1. Pixels are taken about the image centre, (u, v) = s (q − c) with s = 2 / (w + h), and the
   pixel's ray is (u, v, f(ρ)), ρ = √(u² + v²), f(ρ) = a0 + a2 ρ² + a3 ρ³ + a4 ρ⁴ (their eq. 4,
   a1 = 0); f(ρ) < 0 is a ray past 90°, so nothing here is limited to the front half-space.
2. A board point P = R (X, Y, 0) + t lies on its ray, so (u, v, f(ρ)) × P = 0 (their eq. 9).
   The third row, u P_y − v P_x = 0, does not hold f: it is linear and homogeneous in
   (r11, r12, r21, r22, t1, t2) (their eq. 10), solved per view by SVD. Its sign is the one
   that puts the points on the rays' side (u P_x + v P_y > 0); r31, r32 and the scale follow
   from R's orthonormal columns (two solutions, ±(r31, r32)).
3. The other two rows are linear in (a0, a2, a3, a4) and each view's t3 (their eq. 11); each
   view takes the solution of step 2 that fits them best, and all views are solved together.
   A view that the polynomial of all the other views does not fit (leave one out) is left out.
4. The requested model (Kannala–Brandt, Mei's unified ``omnidir``, double sphere, EUCM) is
   fitted to the rays of f over the radii the corners cover (principal point at the centre,
   fy = fx, no tangential terms), and each view's pose is R, t of steps 2–3.

A view that cannot be started — fewer than :data:`MIN_CORNERS` corners, collinear corners,
corners the started model cannot project, or corners that disagree with the lens the other views
found — is left out and named in :attr:`WideStart.skipped` with the reason, never fatal.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy.optimize import least_squares

from .errors import DegenerateInputError, InputError
from .geometry import make_T, transform_points
from .init import pose_from_rays
from .models.base import CameraModel, model_class

#: the models this start serves (all represent rays past 90°)
WIDE_MODELS = ("kannala-brandt", "omnidir", "double-sphere", "eucm")
#: fewest corners a view needs: six unknowns of eq. (10) up to scale, plus one to spare
MIN_CORNERS = 6
#: a view is left out when its corners' median distance from the started model exceeds this
#: fraction of the image width (the start is a few pixels off on good views)
MAX_START_ERROR_FRACTION = 0.04
#: a view whose misfit to the polynomial of eq. (11) that the other views give exceeds this many
#: times the median view's is left out of the joint solve (and of the calibration)
OUTLIER_MISFIT = 8.0


class BoardViewLike(Protocol):
    q: np.ndarray
    p_board: np.ndarray


@dataclass
class WideStart:
    """The start of one camera: ``model`` (principal point at the image centre), ``poses[view]``
    T_cam_board (4, 4) of every view that could be started, ``skipped[view]`` the reason for
    every view that could not, ``polynomial`` (a0, a2, a3, a4) of f in the normalised pixels of
    the module text (scale ``pixel_scale``), ``start_error_px[view]`` the median distance of each
    started view's corners from the started model (px)."""

    model: CameraModel
    poses: dict[Hashable, np.ndarray]
    skipped: dict[Hashable, str] = field(default_factory=dict)
    polynomial: np.ndarray = field(default_factory=lambda: np.zeros(4))
    pixel_scale: float = 1.0
    start_error_px: dict[Hashable, float] = field(default_factory=dict)


@dataclass
class _ViewSolution:
    """Steps 2–3 for one view: the two rotation candidates (3, 3) each, (t1, t2) and the
    normalised data (u, v, ρ, board X, Y about their mean, scale L, mean m)."""

    R: list[np.ndarray]
    t12: np.ndarray
    uv: np.ndarray
    rho: np.ndarray
    XY: np.ndarray
    L: float
    mean: np.ndarray
    z0: float
    choice: int = 0
    t3: float = 0.0


def _extrinsic_rows(uv: np.ndarray, XY: np.ndarray) -> np.ndarray:
    """Eq. (10) of Scaramuzza et al. 2006: rows (N, 6) on (r11, r12, r21, r22, t1, t2)."""
    u, v = uv[:, 0], uv[:, 1]
    X, Y = XY[:, 0], XY[:, 1]
    return np.stack([-v * X, -v * Y, u * X, u * Y, -v, u], axis=1)


def _solve_view(uv: np.ndarray, p_board: np.ndarray) -> _ViewSolution | str:
    """Step 2 for one planar view, or the reason it cannot be solved."""
    z0 = float(p_board[0, 2])
    mean = p_board[:, :2].mean(axis=0)
    XYc = p_board[:, :2] - mean
    L = float(np.sqrt(np.mean(np.sum(XYc**2, axis=1))))
    if not L > 0:
        return "its corners coincide"
    XY = XYc / L
    M = _extrinsic_rows(uv, XY)
    _, sv, Vt = np.linalg.svd(M, full_matrices=False)
    # a unique line of solutions needs rank 5; collinear corners leave two or more
    if sv.size < 6 or sv[-2] < 1e-6 * sv[0]:
        return "its corners are collinear: they fix no board pose"
    h = Vt[-1]
    r11, r12, r21, r22, t1, t2 = h
    Px = r11 * XY[:, 0] + r12 * XY[:, 1] + t1
    Py = r21 * XY[:, 0] + r22 * XY[:, 1] + t2
    if np.sum(uv[:, 0] * Px + uv[:, 1] * Py) < 0:
        h = -h
        r11, r12, r21, r22, t1, t2 = h
    A, B, C = r11**2 + r21**2, r12**2 + r22**2, r11 * r12 + r21 * r22
    # r31 r32 = −C and r31² − r32² = B − A (equal column norms, orthogonal columns)
    r31_sq = 0.5 * ((B - A) + np.sqrt((B - A) ** 2 + 4.0 * C * C))
    if r31_sq > 1e-12 * (A + B):
        r31 = np.sqrt(r31_sq)
        r32 = -C / r31
    else:
        r31, r32 = 0.0, np.sqrt(max(A - B, 0.0))
    Rs = []
    for sign in (1.0, -1.0):
        c1 = np.array([r11, r21, sign * r31])
        c2 = np.array([r12, r22, sign * r32])
        lam = 0.5 * (np.linalg.norm(c1) + np.linalg.norm(c2))
        c1, c2 = c1 / lam, c2 / lam
        R = np.column_stack([c1, c2, np.cross(c1, c2)])
        U, _, Wt = np.linalg.svd(R)
        Rs.append(U @ np.diag([1.0, 1.0, np.linalg.det(U @ Wt)]) @ Wt)
        if sign > 0:
            t12 = np.array([t1, t2]) / lam
    return _ViewSolution(Rs, t12, uv, np.hypot(uv[:, 0], uv[:, 1]), XY, L, mean, z0)


def _intrinsic_rows(sol: _ViewSolution, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (11): rows (2N, 4) on (a0, a2, a3, a4), the column (2N,) of t3 and the right side (2N,)."""
    X, Y = sol.XY[:, 0], sol.XY[:, 1]
    u, v, rho = sol.uv[:, 0], sol.uv[:, 1], sol.rho
    Px = R[0, 0] * X + R[0, 1] * Y + sol.t12[0]
    Py = R[1, 0] * X + R[1, 1] * Y + sol.t12[1]
    Pz = R[2, 0] * X + R[2, 1] * Y
    powers = np.stack([np.ones_like(rho), rho**2, rho**3, rho**4], axis=1)
    # v (Pz + t3) − f(ρ) Py = 0 and f(ρ) Px − u (Pz + t3) = 0
    rows = np.concatenate([-Py[:, None] * powers, Px[:, None] * powers])
    col = np.concatenate([v, -u])
    rhs = np.concatenate([-v * Pz, u * Pz])
    return rows, col, rhs


def _fit_view(sol: _ViewSolution, R: np.ndarray, a: np.ndarray | None) -> tuple[float, np.ndarray, float]:
    """(t3, a, relative residual) of one view and candidate; a is solved too when not given."""
    rows, col, rhs = _intrinsic_rows(sol, R)
    if a is None:
        A = np.column_stack([rows, col])
        x, *_ = np.linalg.lstsq(A, rhs, rcond=None)
        a_out, t3 = x[:4], float(x[4])
    else:
        r = rhs - rows @ a
        t3 = float(col @ r / max(col @ col, 1e-300))
        a_out = a
    res = rows @ a_out + col * t3 - rhs
    return t3, a_out, float(np.linalg.norm(res) / max(np.linalg.norm(rhs) + np.linalg.norm(col * t3), 1e-300))


def _joint_polynomial(sols: list[_ViewSolution]) -> tuple[np.ndarray, np.ndarray]:
    """Step 3 over all views: (a0, a2, a3, a4) and every view's t3, by linear least squares."""
    V = len(sols)
    blocks, rhs = [], []
    for k, s in enumerate(sols):
        rows, col, b = _intrinsic_rows(s, s.R[s.choice])
        T = np.zeros((rows.shape[0], V))
        T[:, k] = col
        blocks.append(np.column_stack([rows, T]))
        rhs.append(b)
    A = np.concatenate(blocks)
    b = np.concatenate(rhs)
    scale = np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    x, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    x /= scale
    return x[:4], x[4:]


def _ray_start(name: str, options: Mapping[str, Any], image_size: tuple[int, int],
               theta: np.ndarray, rho_px: np.ndarray, fix: Sequence[str] = ()) -> CameraModel:
    """The model of kind ``name`` closest to the rays θ(ρ) (radians, pixels from the centre);
    the terms named in ``fix`` stay at their starting shape's value (distortion terms zero)."""
    cls = model_class(name)
    w, h = image_size
    values: dict[str, float] = {n: 0.0 for n in cls.example().param_names}
    if name == "omnidir" and options.get("skew"):
        values["s"] = 0.0
    values.update(cx=(w - 1) / 2.0, cy=(h - 1) / 2.0)
    # starting shapes that every ray up to 180° can take: equidistant, ξ = 1 (stereographic),
    # and α = 1/2 (also stereographic), with the focal length that fits the median ray
    if name == "kannala-brandt":
        f = np.median(rho_px / theta)
    elif name == "omnidir":
        values["xi"] = 1.0
        f = np.median(rho_px / np.tan(theta / 2.0))
    elif name in ("double-sphere", "eucm"):
        values["alpha"] = 0.5
        if name == "eucm":
            values["beta"] = 1.0
        f = np.median(rho_px / (2.0 * np.tan(theta / 2.0)))
    else:
        raise InputError(f"the wide-angle start serves {', '.join(WIDE_MODELS)}, not {name!r}")
    values.update(fx=float(f), fy=float(f))
    model = cls.from_values(image_size, values, **dict(options))
    names = list(model.param_names)
    free = [i for i, n in enumerate(names) if n not in ("fy", "cx", "cy", "s", "p1", "p2", *fix)]
    fx, fy = names.index("fx"), names.index("fy")
    dirs = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    target = rho_px + values["cx"]
    lower = np.full(len(free), -np.inf)
    upper = np.full(len(free), np.inf)
    for k, i in enumerate(free):  # the parameters' own domains
        if names[i] in ("fx", "beta"):
            lower[k] = 1e-6
        elif names[i] == "xi":
            lower[k] = 0.0 if name == "omnidir" else -0.99
            upper[k] = np.inf if name == "omnidir" else 0.99
        elif names[i] == "alpha":
            lower[k], upper[k] = 0.0, 1.0

    def with_free(z: np.ndarray) -> CameraModel:
        p = model.params.copy()
        p[free] = z
        p[fy] = p[fx]
        return model.with_params(p)

    def residual(z: np.ndarray) -> np.ndarray:
        try:
            q = with_free(z).project(dirs)[:, 0]
        except InputError:
            return np.full(theta.size, 1e3)
        # a ray the model cannot represent counts as far off, so the fit moves away from it
        return np.where(np.isfinite(q), q - target, 1e3)

    z0 = np.clip(model.params[free], lower + 1e-9, upper - 1e-9)
    fit = least_squares(residual, z0, bounds=(lower, upper), x_scale="jac", max_nfev=400)
    return with_free(fit.x)


def wide_start(
    name: str,
    options: Mapping[str, Any],
    image_size: tuple[int, int],
    dets: Mapping[Hashable, BoardViewLike],
    fix: Sequence[str] = (),
) -> WideStart:
    """The start of model ``name`` and of each view's pose from the views ``dets[view]``
    (``q`` (N, 2) px, ``p_board`` (N, 3) m), as the module text describes. ``fix``: parameters
    the calibration holds at their start, kept at the starting shape's value (a fixed ``k4`` is
    zero, as OpenCV's CALIB_FIX_K4 holds it) rather than fitted to the rays.

    Raises DegenerateInputError when fewer than two views can be started (with the reasons of
    the others): the lens is then not found, and no start is better than a wrong one.
    """
    if name not in WIDE_MODELS:
        raise InputError(f"the wide-angle start serves {', '.join(WIDE_MODELS)}, not {name!r}")
    w, h = image_size
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    s = 2.0 / (w + h)
    skipped: dict[Hashable, str] = {}
    sols: dict[Hashable, _ViewSolution] = {}
    other: list[Hashable] = []
    for v, d in dets.items():
        q = np.asarray(d.q, dtype=float).reshape(-1, 2)
        P = np.asarray(d.p_board, dtype=float).reshape(-1, 3)
        if q.shape[0] < MIN_CORNERS:
            skipped[v] = f"{q.shape[0]} corners, fewer than {MIN_CORNERS}"
            continue
        if np.ptp(P[:, 2]) > 1e-9 * max(np.ptp(P[:, :2]), 1e-12):
            other.append(v)  # a 3-D target: posed through the started model below
            continue
        sol = _solve_view((q - centre) * s, P)
        if isinstance(sol, str):
            skipped[v] = sol
        else:
            sols[v] = sol
    if len(sols) < 2:
        raise DegenerateInputError(
            f"{len(sols)} planar views could start the wide-angle lens (at least 2 are needed)"
            + (f"; left out: {_reasons(skipped)}" if skipped else "")
            + " — capture more views with most of the board's corners found"
        )

    # step 3: each view's own choice of ±(r31, r32), then the joint polynomial, then the
    # choice again against it (a view alone can mistake the mirror pose), and once more
    for sol in sols.values():
        fits = [_fit_view(sol, R, None) for R in sol.R]
        ok = [k for k in (0, 1) if fits[k][1][0] > 0] or [0, 1]
        sol.choice = min(ok, key=lambda k: fits[k][2])
    views = list(sols)
    for _ in range(2):
        a, _ = _joint_polynomial([sols[v] for v in views])
        for v in views:
            fits = [_fit_view(sols[v], R, a) for R in sols[v].R]
            sols[v].choice = int(np.argmin([f[2] for f in fits]))
    # each view against the lens all the others give (leave one out): a view far off it (a wrong
    # detection, another camera's frame) would otherwise bend the shared polynomial towards
    # itself; such views are left out of the joint solve and of the calibration, one at a time,
    # the worst first, since a foreign view also bends the tests of the others
    misfit: dict[Hashable, float] = {}
    outliers: dict[Hashable, tuple[float, float]] = {}
    while len(views) >= 4:
        for v in views:
            a_others, _ = _joint_polynomial([sols[u] for u in views if u != v])
            misfit[v] = min(_fit_view(sols[v], R, a_others)[2] for R in sols[v].R)
        typical = float(np.median([misfit[v] for v in views]))
        worst = max(views, key=lambda v: misfit[v])
        if misfit[worst] <= max(OUTLIER_MISFIT * typical, 1e-12):
            break
        outliers[worst] = (misfit[worst], typical)
        views.remove(worst)
    if outliers:
        a, _ = _joint_polynomial([sols[v] for v in views])
        for v in views:
            fits = [_fit_view(sols[v], R, a) for R in sols[v].R]
            sols[v].choice = int(np.argmin([f[2] for f in fits]))
    a, t3 = _joint_polynomial([sols[v] for v in views])
    for v, (m, typ) in outliers.items():
        skipped[v] = ("its corners do not fit the lens the other views give (relative misfit "
                      f"{m:.2g}, typical {typ:.2g}): a wrong detection or another camera's frame")
    if not a[0] > 0:
        raise DegenerateInputError(
            "the wide-angle start found no lens looking forward (f(0) <= 0): check the target "
            "description (square size, rows and columns) and the image size"
        )

    # step 4: the model fitted to the rays over the radii the corners cover
    rho_max = max(float(sols[v].rho.max()) for v in views)
    rho = np.linspace(rho_max / 40.0, rho_max, 40)
    f_rho = a[0] + a[1] * rho**2 + a[2] * rho**3 + a[3] * rho**4
    theta = np.arctan2(rho, f_rho)
    if np.any(np.diff(theta) <= 0):
        raise DegenerateInputError(
            "the wide-angle start found rays that fold back over the image: capture views that "
            "cover the image from its centre out, with most of the board's corners found"
        )
    model = _ray_start(name, options, image_size, theta, rho / s, fix)

    poses: dict[Hashable, np.ndarray] = {}
    for v, k in zip(views, range(len(views))):
        sol = sols[v]
        R = sol.R[sol.choice]
        t_n = np.r_[sol.t12, t3[k]]
        # undo the board normalisation (X' = (X − m)/L) and the board's own z
        t = sol.L * t_n - R[:, :2] @ sol.mean - R[:, 2] * sol.z0
        poses[v] = make_T(R, t)
    for v in other:
        try:
            poses[v] = pose_from_rays(model, dets[v].q, dets[v].p_board)
        except DegenerateInputError as e:
            skipped[v] = f"its pose could not be started ({e})"

    # views whose corners the started model cannot project, or that disagree with the others
    errors: dict[Hashable, float] = {}
    limit = MAX_START_ERROR_FRACTION * w
    for v in list(poses):
        d = dets[v]
        q = model.project(transform_points(poses[v], np.asarray(d.p_board, dtype=float)))
        lost = ~np.all(np.isfinite(q), axis=1)
        if lost.any():
            skipped[v] = (f"{int(lost.sum())} of {lost.size} corners fall outside the field of view of the "
                          "started lens (behind it or past its rim)")
            del poses[v]
            continue
        err = float(np.median(np.linalg.norm(q - np.asarray(d.q, dtype=float), axis=1)))
        if not err <= limit:
            skipped[v] = (f"its corners are {err:.1f} px (median) from the lens the other views give "
                          f"(limit {limit:.0f} px): a wrong detection or a moved board")
            del poses[v]
            continue
        errors[v] = err
    return WideStart(model=model, poses=poses, skipped=skipped, polynomial=a, pixel_scale=s,
                     start_error_px=errors)


def _reasons(skipped: Mapping[Hashable, str]) -> str:
    return "; ".join(f"view {v}: {why}" for v, why in skipped.items())
