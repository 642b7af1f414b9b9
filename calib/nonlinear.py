"""The nonlinear method of camera calibration (seed 000 §10.4, eqs. 10.54–10.57).

Unknowns, as the text lists them: the rotation angles ω, φ, κ and the translation p = (p_x, p_y,
p_z) of each view, the camera constant f, the principal-point correction (x_p, y_p) and the
radial coefficients κ1, κ2, κ3 (optionally the horizontal scale sx, the inverse of the τx of
eq. 10.3, which several views or non-coplanar points determine). The residuals are eqs. 10.56–10.57
written as differences in the corrected image plane,

    e_x = (x̃ − x_p)(1 + κ1 r² + κ2 r⁴ + κ3 r⁶) − f x_c / z_c
    e_y = (ỹ − y_p)(1 + κ1 r² + κ2 r⁴ + κ3 r⁶) − f y_c / z_c,   r² = (x̃ − x_p)² + (ỹ − y_p)²,

divided by the pixel pitch so that they are in pixels, minimised by
:func:`rigcal.calib.lsq.solve_least_squares` with the analytic Jacobian. With several views the
intrinsics are shared and each view has its own ω, φ, κ, p.

The rotation in terms of the angles is the photogrammetric one (Jain et al., eq. 12.13),
R = R_κ R_φ R_ω with the passive elementary rotations, so that r_zx = sin φ,
r_zy = −sin ω cos φ, r_zz = cos ω cos φ, r_xx = cos φ cos κ, r_yx = −cos φ sin κ. Frames are the
text's (ỹ up, the world mirrored in y; see ``calib/tsai.py``).

Starting points: the text's initial conditions (ω = φ = κ = 0, p from the target's position and
the distance, f the lens' focal length, x_p = y_p = 0, κ1..κ3 = 0), valid when the camera looks
roughly straight at the target with its axes parallel to the target's; or Tsai's result.

The result is the method's own camera model, :class:`rigcal.calib.models.jks_nonlinear.JKSNonlinear`
(``jks-nonlinear``), with one standard deviation per free parameter from the fit's covariance;
an OpenCV model of it is made only on export (``calib/io/convert.py``), with its loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .errors import DegenerateInputError, InputError
from .lsq import solve_least_squares
from .models.jks_nonlinear import JKSNonlinear
from .models.tsai import TsaiModel
from .trace import NULL_TRACE, Trace
from .tsai import COPLANAR_RATIO, F_MIRROR, Sensor, check_correspondences, image_plane, planarity, pose_from_J

INTRINSIC_NAMES = ("f", "xp", "yp", "kappa1", "kappa2", "kappa3", "sx")
POSE_NAMES = ("omega", "phi", "kappa", "px", "py", "pz")


def rotation_opk(omega: float, phi: float, kappa: float) -> np.ndarray:
    """R (3, 3) = R_κ R_φ R_ω from the angles ω, φ, κ (radians), see the module."""
    return _rotation_and_derivatives(omega, phi, kappa)[0]


def _rotation_and_derivatives(omega: float, phi: float, kappa: float) -> tuple[np.ndarray, ...]:
    """R and dR/dω, dR/dφ, dR/dκ (each (3, 3))."""
    co, so, cp, s_p, ck, sk = np.cos(omega), np.sin(omega), np.cos(phi), np.sin(phi), np.cos(kappa), np.sin(kappa)
    R1 = np.array([[1, 0, 0], [0, co, so], [0, -so, co]])
    R2 = np.array([[cp, 0, -s_p], [0, 1, 0], [s_p, 0, cp]])
    R3 = np.array([[ck, sk, 0], [-sk, ck, 0], [0, 0, 1]])
    dR1 = np.array([[0, 0, 0], [0, -so, co], [0, -co, -so]])
    dR2 = np.array([[-s_p, 0, -cp], [0, 0, 0], [cp, 0, -s_p]])
    dR3 = np.array([[-sk, ck, 0], [-ck, -sk, 0], [0, 0, 0]])
    return R3 @ R2 @ R1, R3 @ R2 @ dR1, R3 @ dR2 @ R1, dR3 @ R2 @ R1


def angles_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """(ω, φ, κ) of a rotation (3, 3) in the convention of :func:`rotation_opk` (|φ| < 90°)."""
    R = np.asarray(R, dtype=float)
    phi = float(np.arcsin(np.clip(R[2, 0], -1.0, 1.0)))
    omega = float(np.arctan2(-R[2, 1], R[2, 2]))
    kappa = float(np.arctan2(-R[1, 0], R[0, 0]))
    return omega, phi, kappa


@dataclass
class NonlinearResult:
    """The optimum of §10.4.

    ``intrinsics`` {f (sensor unit), xp, yp (sensor unit, J frame: yp up), kappa1..3 (sensor unit⁻²ⁿ),
    sx}; ``poses`` per view {omega, phi, kappa (radians), px, py, pz (world unit, J frame)};
    ``T_cam_world`` per view (4, 4) in rigcal's frames; ``sigma`` one standard deviation per free
    intrinsic (same names as the model's parameters) and ``covariance`` their (nk, nk) block;
    ``rms_px`` the RMS of the method's residuals
    (eqs. 10.56–10.57 in the corrected image plane, over the pixel pitch) and ``reprojection_rms_px``
    the RMS of measured minus projected pixels through ``model``, the §10.4 camera model
    (``jks-nonlinear``); ``principal_point_px`` (cx, cy); ``start`` ``initial-conditions`` or ``given``.
    """

    intrinsics: dict[str, float]
    poses: list[dict[str, float]]
    T_cam_world: list[np.ndarray]
    sigma: dict[str, float]
    rms_px: float
    residuals: list[np.ndarray]
    model: JKSNonlinear
    reprojection_rms_px: float
    principal_point_px: tuple[float, float]
    iterations: int
    free: tuple[str, ...]
    start: str
    extra: dict[str, Any] = field(default_factory=dict)
    #: (nk, nk) covariance of the free intrinsics (``free`` order), the views' poses marginalised
    covariance: np.ndarray | None = None


def initial_from_text(
    p_world: np.ndarray, q: np.ndarray, image_size: tuple[int, int], sensor: Sensor, focal_length: float
) -> tuple[dict[str, float], dict[str, float]]:
    """The text's initial conditions for one view: ω = φ = κ = 0, x_p = y_p = 0, κ's = 0, f the
    lens' focal length (sensor unit); p_x, p_y put the target's centre on the optical axis and
    p_z is the distance at which the target's extent in the image matches (pinhole scale)."""
    w, h = image_size
    dpx, dpy = sensor.pitch((w, h))
    cx, cy = sensor.centre((w, h))
    P = p_world @ F_MIRROR
    xt = image_plane(q, dpx, dpy, cx, cy)
    c = P.mean(axis=0)
    ext_w = np.sqrt(np.mean(np.sum((P[:, :2] - c[:2]) ** 2, axis=1)))
    ext_i = np.sqrt(np.mean(np.sum((xt - xt.mean(axis=0)) ** 2, axis=1)))
    if ext_i <= 0 or ext_w <= 0:
        raise DegenerateInputError("the points of a view coincide; the initial distance is undefined")
    dist = focal_length * ext_w / ext_i
    intr = {"f": focal_length, "xp": 0.0, "yp": 0.0, "kappa1": 0.0, "kappa2": 0.0, "kappa3": 0.0, "sx": 1.0}
    pose = {"omega": 0.0, "phi": 0.0, "kappa": 0.0, "px": -c[0], "py": -c[1], "pz": dist - c[2]}
    return intr, pose


def initial_from_tsai(
    model: TsaiModel, T_cam_world: list[np.ndarray], sensor: Sensor
) -> tuple[dict[str, float], list[dict[str, float]]]:
    """Start values from a Tsai result: same f, κ1 and sx, the principal point as (x_p, y_p)
    relative to the nominal centre, κ2 = κ3 = 0, and each view's pose as ω, φ, κ, p."""
    cx0, cy0 = sensor.centre(model.image_size)
    f, k1, sx, cx, cy = model.params
    intr = {
        "f": float(f), "xp": float(model.dpx * (cx - cx0) / sx), "yp": float(-model.dpy * (cy - cy0)),
        "kappa1": float(k1), "kappa2": 0.0, "kappa3": 0.0, "sx": float(sx),
    }
    poses = []
    for T in T_cam_world:
        R_J = F_MIRROR @ T[:3, :3] @ F_MIRROR
        t_J = F_MIRROR @ T[:3, 3]
        om, ph, ka = angles_from_rotation(R_J)
        poses.append({"omega": om, "phi": ph, "kappa": ka, "px": t_J[0], "py": t_J[1], "pz": t_J[2]})
    return intr, poses


def calibrate_nonlinear(
    views: list[tuple[Any, Any]], image_size: tuple[int, int], sensor: Sensor | None = None, *,
    start: tuple[dict[str, float], list[dict[str, float]]] | None = None,
    focal_length: float | None = None, fix_center: bool = False, estimate_sx: bool | None = None,
    radial_terms: int = 3, trace: Trace = NULL_TRACE,
) -> NonlinearResult:
    """§10.4 on one or more views ``[(p_world (N, 3), q (N, 2)), ...]``.

    ``start`` (intrinsics, poses) e.g. from :func:`initial_from_tsai`; otherwise the text's initial
    conditions with ``focal_length`` (sensor unit; required then). ``fix_center`` holds x_p = y_p = 0
    (the nominal centre); ``estimate_sx`` frees sx (default: when the data can determine it, i.e.
    several views or non-coplanar points); ``radial_terms`` how many of κ1..κ3 are free (0–3).
    A single coplanar view cannot determine the principal point: it is then held at the nominal centre.
    """
    sensor = sensor or Sensor()
    if not views:
        raise InputError("no views given; pass at least one (world points, pixels) pair")
    if radial_terms not in (0, 1, 2, 3):
        raise InputError(f"radial_terms must be 0, 1, 2 or 3, got {radial_terms}")
    w, h = (int(v) for v in image_size)
    dpx, dpy = sensor.pitch((w, h))
    cx0, cy0 = sensor.centre((w, h))
    data = []
    coplanar_all = True
    for i, (p, q) in enumerate(views):
        pp, qq = check_correspondences(p, q, f"view {i}")
        if pp.shape[0] < 6:
            raise DegenerateInputError(f"view {i}: the nonlinear method needs at least 6 points per view")
        coplanar_all &= planarity(pp)[0] < COPLANAR_RATIO
        data.append((pp @ F_MIRROR, image_plane(qq, dpx, dpy, cx0, cy0), qq, pp))
    if start is None:
        if focal_length is None or not focal_length > 0:
            raise InputError(
                "the initial conditions of the nonlinear method (§10.4) need the lens' focal length: give "
                "--focal-length F in the sensor unit (pixels without a sensor file), or start from Tsai's "
                "result with --start tsai"
            )
        inits = [initial_from_text(pp, qq, (w, h), sensor, focal_length) for _, _, qq, pp in data]
        intr0 = inits[0][0]
        poses0 = [pz for _, pz in inits]
        start_name = "initial-conditions"
    else:
        intr0, poses0 = dict(start[0]), [dict(p) for p in start[1]]
        if len(poses0) != len(views):
            raise InputError(f"the start has {len(poses0)} poses for {len(views)} views")
        start_name = "given"
    if estimate_sx is None:
        estimate_sx = len(views) > 1 or not coplanar_all
    free = ["f"]
    if not fix_center and not (len(views) == 1 and coplanar_all):
        free += ["xp", "yp"]
    free += ["kappa1", "kappa2", "kappa3"][:radial_terms]
    if estimate_sx:
        free.append("sx")
    defaults = {"sx": 1.0}
    fixed = {n: float(intr0.get(n, defaults.get(n, 0.0))) for n in INTRINSIC_NAMES}
    if fix_center:
        fixed["xp"] = fixed["yp"] = 0.0
    for n in ("kappa1", "kappa2", "kappa3"):
        if n not in free:
            fixed[n] = 0.0  # a term that is not estimated is absent, not frozen at its start
    nk = len(free)
    x0 = np.r_[[fixed[n] for n in free], np.concatenate([[p[k] for k in POSE_NAMES] for p in poses0])]
    rows_per = [2 * d[0].shape[0] for d in data]
    M = sum(rows_per)
    K = nk + 6 * len(views)

    def intrinsics(x: np.ndarray) -> dict[str, float]:
        v = dict(fixed)
        v.update({n: float(x[i]) for i, n in enumerate(free)})
        return v

    def fun(x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        v = intrinsics(x)
        f, xp, yp, k1, k2, k3, sx = (v[n] for n in INTRINSIC_NAMES)
        res = []
        J = np.zeros((M, K))
        row = 0
        for j, (P, xt, _, _) in enumerate(data):
            pose = x[nk + 6 * j:nk + 6 * j + 6]
            R, dRo, dRp, dRk = _rotation_and_derivatives(*pose[:3])
            pc = P @ R.T + pose[3:]
            X0 = xt[:, 0] * 1.0
            a = X0 / sx - xp
            b = xt[:, 1] - yp
            r2 = a * a + b * b
            D = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
            Dp = k1 + 2 * k2 * r2 + 3 * k3 * r2**2
            iz = 1.0 / pc[:, 2]
            ex = (a * D - f * pc[:, 0] * iz) / dpx
            ey = (b * D - f * pc[:, 1] * iz) / dpy
            n = P.shape[0]
            res.append(np.stack([ex, ey], axis=1).reshape(-1))
            Ji = np.zeros((n, 2, K))
            col = {nm: i for i, nm in enumerate(free)}
            derivs = {
                "f": (-pc[:, 0] * iz, -pc[:, 1] * iz),
                "xp": (-D - 2 * a * a * Dp, -2 * a * b * Dp),
                "yp": (-2 * a * b * Dp, -D - 2 * b * b * Dp),
                "kappa1": (a * r2, b * r2),
                "kappa2": (a * r2**2, b * r2**2),
                "kappa3": (a * r2**3, b * r2**3),
                "sx": ((-X0 / sx**2) * (D + 2 * a * a * Dp), (-X0 / sx**2) * 2 * a * b * Dp),
            }
            for nm, (dx_, dy_) in derivs.items():
                if nm in col:
                    Ji[:, 0, col[nm]] = dx_ / dpx
                    Ji[:, 1, col[nm]] = dy_ / dpy
            de_dpc = np.zeros((n, 2, 3))
            de_dpc[:, 0, 0] = -f * iz / dpx
            de_dpc[:, 0, 2] = f * pc[:, 0] * iz**2 / dpx
            de_dpc[:, 1, 1] = -f * iz / dpy
            de_dpc[:, 1, 2] = f * pc[:, 1] * iz**2 / dpy
            c0 = nk + 6 * j
            for k, dR in enumerate((dRo, dRp, dRk)):
                Ji[:, :, c0 + k] = np.einsum("nij,nj->ni", de_dpc, P @ dR.T)
            Ji[:, :, c0 + 3:c0 + 6] = de_dpc
            J[row:row + 2 * n] = Ji.reshape(2 * n, K)
            row += 2 * n
        return np.concatenate(res), sp.csr_matrix(J)

    trace.stage("nonlinear/start", start=start_name, free=free, **{k: v for k, v in intrinsics(x0).items()})
    sol = solve_least_squares(fun, x0, trace=trace, trace_name="nonlinear")
    v = intrinsics(sol.x)
    poses = [dict(zip(POSE_NAMES, sol.x[nk + 6 * j:nk + 6 * j + 6].tolist())) for j in range(len(views))]
    Ts = [pose_from_J(rotation_opk(p["omega"], p["phi"], p["kappa"]), np.array([p["px"], p["py"], p["pz"]]))
          for p in poses]
    res = []
    start_i = 0
    for n2 in rows_per:
        res.append(sol.residuals[start_i:start_i + n2].reshape(-1, 2))
        start_i += n2
    rms = float(np.sqrt(np.mean(np.sum(np.concatenate(res) ** 2, axis=1))))
    sigma = {n: float(sol.sigma[i]) for i, n in enumerate(free)}
    cx = cx0 + v["sx"] * v["xp"] / dpx
    cy = cy0 - v["yp"] / dpy
    model = JKSNonlinear((w, h), np.array([v[n] for n in INTRINSIC_NAMES]), **sensor.constants((w, h)),
                         cx_nominal=cx0, cy_nominal=cy0)
    rep = np.concatenate([model.project(pp @ T[:3, :3].T + T[:3, 3]) - qq for (_, _, qq, pp), T in zip(data, Ts)])
    rep_rms = float(np.sqrt(np.mean(np.sum(rep**2, axis=1))))
    trace.stage("nonlinear/done", rms_px=rms, reprojection_rms_px=rep_rms, iterations=sol.iterations, **v)
    return NonlinearResult(
        intrinsics=v, poses=poses, T_cam_world=Ts, sigma=sigma, rms_px=rms, residuals=res, model=model,
        reprojection_rms_px=rep_rms, principal_point_px=(float(cx), float(cy)),
        iterations=sol.iterations, free=tuple(free), start=start_name,
        covariance=None if sol.covariance is None else np.array(sol.covariance[:nk, :nk], dtype=float),
    )

