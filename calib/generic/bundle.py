"""Bundle adjustment of grid poses and projection rays, central and non-central (seed 002 §2.3).

Central (§2.3.1): E = Σ_i Σ_j |C + λ_ij D_i - [R_j T_j] P_ij|², rays through the common centre
C with two-parameter directions D_i = U_i e3, U_i ← U_i R_x(θ1) R_y(θ2) (Bartoli's orthonormal
representation). λ_ij is eliminated: the residual is the 2-vector of the point's offset from
the ray in the ray's own frame, ``(Wᵀ (X - C))[0:2]``, W = U R_x R_y, whose norm is the
ray-point distance.

Non-central (§2.3.2): a line is its closest point to the origin C_i = s V e1 and direction
D_i = U e3 with V = U R_x(θ1) R_y(θ2) R_z(θ3): four parameters (θ1, θ2, θ3, s). In the ray's
frame W = U R_x R_y, C_i = s W (cos θ3, sin θ3, 0), so the residual is
``(Wᵀ X)[0:2] - s (cos θ3, sin θ3)``.

Poses are T_ref_grid (rotation vector and translation) of every grid but the reference,
which fixes the frame; the grids' metric size fixes the scale. Every observation depends on one
grid's pose (and the centre) and on one ray's 2 or 4 parameters, so the normal equations have
the bundle's arrow shape with the rays as the small blocks: ``solver="schur"`` (default)
eliminates them by the batched Schur complement of :func:`rigcal.calib.schur.solve_least_squares_schur`
(the poses and centre dense, thousands of 2×2 or 4×4 ray blocks), ``solver="sparse"`` factors
the whole sparse system (``calib/lsq.py``); both take the same Levenberg–Marquardt steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..geometry import rotation_from_rvec, rvec_from_rotation, transform_points_jacobians
from ..lsq import solve_least_squares
from ..schur import Linearization, ResidualFamily, SchurLayout, solve_least_squares_schur
from ..trace import NULL_TRACE, Trace
from .matches import GenericInputError, Observations
from .rays import ray_basis


@dataclass
class GenericBundleResult:
    """Refined poses (4x4 T_ref_grid by grid index), centre (3,) or None (non-central), rays
    per lattice pixel (origins, unit directions, (n_pixels, 3), NaN where no ray), the
    ray-point distance of every observation (M,) in metres, and their RMS."""

    poses: dict[int, np.ndarray]
    centre: np.ndarray | None
    origins: np.ndarray
    directions: np.ndarray
    distances: np.ndarray
    rms_m: float
    iterations: int
    converged: bool
    used: np.ndarray


def _rx(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    R = np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)
    dR = np.stack([np.stack([z, z, z], -1), np.stack([z, -s, -c], -1), np.stack([z, c, -s], -1)], -2)
    return R, dR


def _ry(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(b), np.sin(b)
    o, z = np.ones_like(b), np.zeros_like(b)
    R = np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)
    dR = np.stack([np.stack([-s, z, c], -1), np.stack([z, z, z], -1), np.stack([-c, z, -s], -1)], -2)
    return R, dR


def bundle_adjust_generic(
    obs: Observations,
    poses: dict[int, np.ndarray],
    reference: int,
    n_pixels: int,
    *,
    centre: np.ndarray | None = None,
    origins: np.ndarray | None = None,
    directions: np.ndarray,
    max_iterations: int = 50,
    min_points: int | None = None,
    loss: str = "linear",
    f_scale: float = 1.0,
    solver: str = "schur",
    trace: Trace = NULL_TRACE,
    trace_name: str = "generic/bundle",
) -> GenericBundleResult:
    """Refine ``poses`` and the rays of the observed pixels.

    Central when ``centre`` (3,) is given (rays through it, ``directions`` (n_pixels, 3) the
    start), non-central otherwise (``origins`` and ``directions`` the start lines). Only
    observations of posed grids and pixels with a start ray take part, at pixels with at least
    ``min_points`` of them (default 1 central, 2 non-central; a non-central line through two
    points fits them exactly and says nothing about the poses, so 3 leaves the problem
    smaller and as well determined). ``solver``: ``schur`` or ``sparse`` (see the module text).
    """
    if solver not in ("schur", "sparse"):
        raise GenericInputError(f"solver must be 'schur' or 'sparse', got {solver!r}")
    central = centre is not None
    if not central and origins is None:
        raise GenericInputError("the non-central bundle needs start lines: origins and directions")
    if reference not in poses:
        raise GenericInputError(f"the reference grid {reference} has no pose")
    keep = np.isin(obs.grid, list(poses)) & np.all(np.isfinite(directions[obs.pixel]), axis=1)
    if not central:
        keep &= np.all(np.isfinite(origins[obs.pixel]), axis=1)
    need = (1 if central else 2) if min_points is None else int(min_points)
    if need > 1:
        cnt = np.bincount(obs.pixel[keep], minlength=n_pixels)
        keep &= cnt[obs.pixel] >= need
    o = obs.select(keep)
    rays = np.unique(o.pixel)
    ray_of = np.full(n_pixels, -1, dtype=np.int64)
    ray_of[rays] = np.arange(rays.size)
    free = [k for k in sorted(poses) if k != reference]
    slot = {k: i for i, k in enumerate(free)}
    n_pose = 6 * len(free)
    n_c = 3 if central else 0
    n_r = 2 if central else 4
    M = len(o)
    if M == 0:
        raise GenericInputError(
            f"no pixel is seen by {need} or more posed grids with a start ray; capture grids that overlap more"
        )

    U0 = ray_basis(directions[rays])
    x0 = np.zeros(n_pose + n_c + n_r * rays.size)
    for k in free:
        i = 6 * slot[k]
        x0[i:i + 3] = rvec_from_rotation(poses[k][:3, :3])
        x0[i + 3:i + 6] = poses[k][:3, 3]
    if central:
        x0[n_pose:n_pose + 3] = centre
    else:
        # line start: U0 e1 along the closest point to the origin, s = its distance
        org = origins[rays]
        d = U0[:, :, 2]
        cp = org - np.einsum("ij,ij->i", org, d)[:, None] * d
        s0 = np.linalg.norm(cp, axis=1)
        e1 = np.where(s0[:, None] > 1e-12, cp / np.maximum(s0, 1e-300)[:, None], U0[:, :, 0])
        e2 = np.cross(d, e1)
        U0 = np.stack([e1, e2, d], axis=2)
        xr = np.zeros((rays.size, 4))
        xr[:, 3] = s0
        x0[n_pose:] = xr.ravel()

    r_idx = ray_of[o.pixel]
    g_slot = np.array([slot.get(int(k), -1) for k in o.grid])
    rows = np.arange(2 * M).reshape(M, 2)

    def points_and_jac(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.empty((M, 3))
        J = np.zeros((M, 3, 3))
        for k in np.unique(o.grid):
            m = o.grid == k
            if int(k) == reference:
                T = poses[reference]
                X[m] = o.point[m] @ T[:3, :3].T + T[:3, 3]
                continue
            i = 6 * slot[int(k)]
            Xk, Jk, _ = transform_points_jacobians(x[i:i + 3], x[i + 3:i + 6], o.point[m])
            X[m] = Xk
            J[m] = Jk
        return X, J

    def parts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Residuals r (M, 2) and their derivatives: by the grid point dr_dX (M, 2, 3), by the
        pose's rotation vector dr_drot (M, 2, 3) (zero for the reference grid), by the ray's
        parameters dr_ray (M, 2, n_r); the centre's are −dr_dX."""
        X, JX = points_and_jac(x)
        xr = x[n_pose + n_c:].reshape(-1, n_r)[r_idx]
        Rx, dRx = _rx(xr[:, 0])
        Ry, dRy = _ry(xr[:, 1])
        U = U0[r_idx]
        Wt = np.einsum("mba,mcb,mdc->mad", Ry, Rx, U)  # Ryᵀ Rxᵀ Uᵀ
        dWt_a = np.einsum("mba,mcb,mdc->mad", Ry, dRx, U)
        dWt_b = np.einsum("mba,mcb,mdc->mad", dRy, Rx, U)
        w = X - x[n_pose:n_pose + 3] if central else X
        r = np.einsum("mij,mj->mi", Wt, w)[:, :2]
        dr_ray = np.empty((M, 2, n_r))
        dr_ray[:, :, 0] = np.einsum("mij,mj->mi", dWt_a, w)[:, :2]
        dr_ray[:, :, 1] = np.einsum("mij,mj->mi", dWt_b, w)[:, :2]
        dr_dX = Wt[:, :2, :]
        if not central:
            th, s = xr[:, 2], xr[:, 3]
            cs = np.stack([np.cos(th), np.sin(th)], axis=1)
            r = r - s[:, None] * cs
            dr_ray[:, :, 2] = s[:, None] * np.stack([np.sin(th), -np.cos(th)], axis=1)
            dr_ray[:, :, 3] = -cs
        dr_drot = np.einsum("mij,mjk->mik", dr_dX, JX)  # JX is zero for the reference grid
        return r, dr_dX, dr_drot, dr_ray

    # the Schur solver's families: one per grid, its observations one group each (one ray)
    fam_idx: list[np.ndarray] = []
    families: list[ResidualFamily] = []
    for k in np.unique(o.grid):
        idx = np.flatnonzero(o.grid == k)
        cols = np.arange(6 * slot[int(k)], 6 * slot[int(k)] + 6) if int(k) != reference else np.zeros(0, int)
        if central:
            cols = np.r_[cols, np.arange(n_pose, n_pose + 3)]
        fam_idx.append(idx)
        families.append(ResidualFamily(cols=cols.astype(int), blocks=r_idx[idx], active=np.ones((idx.size, 1), bool)))

    def schur_residuals(x: np.ndarray) -> list[np.ndarray]:
        r = parts(x)[0]
        return [r[idx].reshape(-1, 1, 2) for idx in fam_idx]

    def schur_linearize(x: np.ndarray) -> list[Linearization]:
        r, dr_dX, dr_drot, dr_ray = parts(x)
        out = []
        for idx, fam in zip(fam_idx, families):
            blocks = [dr_drot[idx], dr_dX[idx]] if fam.cols.size > n_c else []
            if central:
                blocks.append(-dr_dX[idx])
            blocks.append(dr_ray[idx])
            J = np.concatenate(blocks, axis=2)
            out.append(Linearization(r=r[idx].reshape(-1, 1, 2), J=J.reshape(idx.size, 1, 2, J.shape[2])))
        return out

    def fun(x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        """The residuals and their sparse Jacobian (the general solver's form of :func:`parts`)."""
        r, dr_dX, dr_drot, dr_ray = parts(x)
        ri, ci, vi = [], [], []

        def add(r_rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> None:
            ri.append(r_rows)
            ci.append(np.broadcast_to(cols, r_rows.shape))
            vi.append(vals)

        # pose columns
        has_pose = g_slot >= 0
        if np.any(has_pose):
            base = 6 * g_slot[has_pose]
            for j in range(3):
                for c in range(2):
                    add(rows[has_pose, c], base + j, dr_drot[has_pose, c, j])
                    add(rows[has_pose, c], base + 3 + j, dr_dX[has_pose, c, j])
        if central:
            for j in range(3):
                for c in range(2):
                    add(rows[:, c], np.full(M, n_pose + j), -dr_dX[:, c, j])
        rb0 = n_pose + n_c + n_r * r_idx
        for k in range(n_r):
            for c in range(2):
                add(rows[:, c], rb0 + k, dr_ray[:, c, k])
        J = sp.csr_matrix((np.concatenate(vi), (np.concatenate(ri), np.concatenate(ci))), shape=(2 * M, x.size))
        return r.ravel(), J

    if solver == "schur":
        res = solve_least_squares_schur(
            schur_residuals, schur_linearize, x0, SchurLayout(n_pose + n_c, rays.size, n_r, families),
            loss=loss, f_scale=f_scale, max_iterations=max_iterations, covariance=False, trace=trace,
            trace_name=trace_name)
        r_final = parts(res.x)[0].ravel()  # in observation order (the solver's is grid by grid)
    else:
        res = solve_least_squares(fun, x0, loss=loss, f_scale=f_scale, max_iterations=max_iterations,
                                  covariance=False, trace=trace, trace_name=trace_name)
        r_final = res.residuals
    x = res.x
    new_poses = {reference: poses[reference].copy()}
    for k in free:
        i = 6 * slot[k]
        T = np.eye(4)
        T[:3, :3] = rotation_from_rvec(x[i:i + 3])
        T[:3, 3] = x[i + 3:i + 6]
        new_poses[k] = T
    xr = x[n_pose + n_c:].reshape(-1, n_r)
    Rx, _ = _rx(xr[:, 0])
    Ry, _ = _ry(xr[:, 1])
    W = np.einsum("mab,mbc,mcd->mad", U0, Rx, Ry)
    D = W[:, :, 2]
    org = np.full((n_pixels, 3), np.nan)
    dirs = np.full((n_pixels, 3), np.nan)
    dirs[rays] = D
    if central:
        C = x[n_pose:n_pose + 3].copy()
        org[rays] = C
    else:
        C = None
        th, s = xr[:, 2], xr[:, 3]
        org[rays] = s[:, None] * (np.cos(th)[:, None] * W[:, :, 0] + np.sin(th)[:, None] * W[:, :, 1])
    dist = np.linalg.norm(r_final.reshape(M, 2), axis=1)
    return GenericBundleResult(new_poses, C, org, dirs, dist, float(np.sqrt(np.mean(dist**2))),
                               res.iterations, res.converged, keep)
