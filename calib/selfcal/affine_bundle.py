"""Affine bundle adjustment: the plane at infinity, every position's affine motion and every point.

Eq. 20 finds the plane at infinity ``A = (aᵀ 1)ᵀ`` as the common null vector of the stacked
``Hᵀ − I``: an algebraic residual of motions that are themselves estimates, so every motion
weighs by its magnitude and not by the image evidence behind it. This refinement is the
maximum-likelihood affine reconstruction instead. In the affine frame of A,

    H_PA = (I 0; aᵀ 1),   H_0j = H_PA⁻¹ (M_j t_j; 0ᵀ 1) H_PA                        (eqs. 12, 15)

every motion keeps A fixed with eigenvalue 1 (Proposition 1) and ``det M_j = 1`` (eq. 11), and
the cameras become P H_PA⁻¹ = (I 0) and P′ H_PA⁻¹ = (P̄′ − p′aᵀ, p′). With y_t (3,) the
affine point of track t at position 0, it minimises the left and right reprojection errors of
every observation,

    m ≃ M_j y_t + t_j,   m′ ≃ (P̄′ − p′aᵀ)(M_j y_t + t_j) + p′                    (eq. 1 chained)

over a (3), M_j and t_j (j ≥ 1; M_0 = I, t_0 = 0) and every y_t. M_j is ``M̃_j / ∛det M̃_j``
(its scale is a gauge, held by the damping: dM = dM̃/c − M tr(M̃⁻¹dM̃)/3). Then ``M_j M_i⁻¹`` is the left camera's infinite
homography of the motion i → j (eq. 22, ``K R_ij K⁻¹``) with no further division by A.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..lsq import block_jacobian, solve_least_squares
from ..trace import NULL_TRACE, Trace


@dataclass
class AffineReconstruction:
    """The refined plane at infinity ``A`` (4,) with A[3] = 1, the affine motions ``M`` (P, 3, 3)
    (det 1, M[0] = I) and ``t`` (P, 3) of every position from position 0, the affine points
    ``y`` (T, 3) at position 0, and the residuals (K, 4) (left u v, right u v)."""

    A: np.ndarray
    M: np.ndarray
    t: np.ndarray
    y: np.ndarray
    residuals: np.ndarray

    def infinite_homography(self, i: int, j: int) -> np.ndarray:
        """G∞ (3, 3) of the motion from position i to j: M_j M_i⁻¹ (eq. 22), det 1."""
        return self.M[j] @ np.linalg.inv(self.M[i])


def affine_start(A: np.ndarray, H0: Sequence[np.ndarray], X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The affine motions M̃_j (P, 3, 3), t_j (P, 3) and points y (T, 3) of projective motions
    H_0j (P, 4, 4) and points X (T, 4) in the affine frame of the plane A (4,), A[3] ≠ 0."""
    A = np.asarray(A, float) / A[3]
    H_PA = np.eye(4)
    H_PA[3, :3] = A[:3]
    H_AP = np.linalg.inv(H_PA)
    n = len(H0)
    M = np.zeros((n, 3, 3))
    t = np.zeros((n, 3))
    for j, H in enumerate(H0):
        Aj = H_PA @ np.asarray(H, float) @ H_AP
        if abs(Aj[3, 3]) < 1e-12 * np.linalg.norm(Aj):
            raise SolverError(f"the motion to position {j} moves the plane at infinity; the affine start fails")
        Aj = Aj / Aj[3, 3]
        M[j], t[j] = Aj[:3, :3], Aj[:3, 3]
    Y = np.asarray(X, float) @ H_PA.T
    if np.any(np.abs(Y[:, 3]) < 1e-12 * np.linalg.norm(Y, axis=1)):
        raise SolverError("a reconstructed point lies on the plane at infinity; the affine start fails")
    return M, t, Y[:, :3] / Y[:, 3:4]


def _unit_det(Mt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M = M̃/∛det M̃ (P, 3, 3), c = ∛det M̃ (P,) and M̃⁻ᵀ (P, 3, 3). A step of the solver that
    makes some det M̃ zero gives non-finite values, which the solver rejects."""
    c = np.cbrt(np.linalg.det(Mt))
    with np.errstate(divide="ignore", invalid="ignore"):
        return Mt / c[:, None, None], c, np.transpose(np.linalg.pinv(Mt), (0, 2, 1))


def _pixel_jacobian(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q (N, 2) = (w₀/w₂, w₁/w₂) and dq/dw (N, 2, 3)."""
    q = w[:, :2] / w[:, 2:3]
    J = np.zeros((w.shape[0], 2, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1.0 / w[:, 2]
    J[:, :, 2] = -q / w[:, 2:3]
    return q, J


def affine_bundle(
    P2: np.ndarray,
    track: np.ndarray,
    position: np.ndarray,
    q_left: np.ndarray,
    q_right: np.ndarray,
    A0: np.ndarray,
    H0: Sequence[np.ndarray],
    X0: np.ndarray,
    *,
    loss: str = "linear",
    f_scale: float = 1.0,
    max_iterations: int = 50,
    trace: Trace = NULL_TRACE,
) -> AffineReconstruction:
    """Refine the plane at infinity from its eq. 20 start ``A0`` (4,), the projective motions
    ``H0`` (P, 4, 4) (H0[0] = I) and the points ``X0`` (T, 4) (position-0 frame), with the left
    camera (I 0) and the right camera ``P2`` (3, 4) fixed (eqs. 9–10).

    Observation k: track ``track[k]`` at position ``position[k]``, pixels ``q_left[k]``,
    ``q_right[k]`` in the image units of P, P′. Raises SolverError when the start is unusable.
    """
    n_pos = len(H0)
    Mt0, t0, y0 = affine_start(A0, H0, X0)
    n_pts = y0.shape[0]
    n_obs = track.size
    o_m = 3
    o_y = 3 + 12 * (n_pos - 1)
    x0 = np.concatenate([np.asarray(A0, float)[:3] / A0[3],
                         np.concatenate([Mt0[1:].reshape(n_pos - 1, 9), t0[1:]], axis=1).reshape(-1),
                         y0.reshape(-1)])
    B, p = np.asarray(P2, float)[:, :3], np.asarray(P2, float)[:, 3]
    target = np.column_stack([q_left, q_right]).reshape(-1)
    moving = position > 0
    rows4 = 4 * np.arange(n_obs)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        Mt = np.repeat(np.eye(3)[None], n_pos, axis=0)
        t = np.zeros((n_pos, 3))
        if n_pos > 1:
            mt = x[o_m:o_y].reshape(n_pos - 1, 12)
            Mt[1:] = mt[:, :9].reshape(-1, 3, 3)
            t[1:] = mt[:, 9:]
        return x[:3], Mt, t, x[o_y:].reshape(n_pts, 3)

    def fun(x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        a, Mt, t, y = unpack(x)
        M, c, Minv_T = _unit_det(Mt)
        Mo, yo = M[position], y[track]
        My = np.einsum("nij,nj->ni", Mo, yo)
        Z = My + t[position]
        Ba = B - np.outer(p, a)
        W = Z @ Ba.T + p
        ql, Jl = _pixel_jacobian(Z)
        qr, Jr = _pixel_jacobian(W)
        r = np.column_stack([ql, qr]).reshape(-1) - target
        # dZ/dM̃ (N, 3, 9): e_k y_l / c − (M y) M̃⁻ᵀ_kl / 3, the unit-determinant chain rule
        dZ_m = (np.einsum("ik,nl->nikl", np.eye(3), yo).reshape(n_obs, 3, 9) / c[position, None, None]
                - My[:, :, None] * Minv_T[position].reshape(n_obs, 1, 9) / 3.0)
        dZ = np.concatenate([dZ_m, np.broadcast_to(np.eye(3), (n_obs, 3, 3)), Mo], axis=2)  # (N, 3, 15)
        Dl = np.einsum("nij,njk->nik", Jl, dZ)
        Dr = np.einsum("nij,jk,nkl->nil", Jr, Ba, dZ)
        Da = -np.einsum("nij,j,nk->nik", Jr, p, Z)  # right pixels against a
        cols_m = (o_m + 12 * (position - 1))[:, None] + np.arange(12)[None, :]
        cols_y = (o_y + 3 * track)[:, None] + np.arange(3)[None, :]
        m = moving
        blocks = []
        for off, D in ((0, Dl), (2, Dr)):
            rr = (rows4 + off)[:, None] + np.arange(2)[None, :]  # (N, 2)
            blocks += [(rr[m], cols_m[m], D[m][:, :, :12]), (rr, cols_y, D[:, :, 12:])]
        blocks.append(((rows4 + 2)[:, None] + np.arange(2)[None, :], np.broadcast_to(np.arange(3), (n_obs, 3)), Da))
        J = block_jacobian(blocks, (4 * n_obs, x0.size))
        return r, J

    res = solve_least_squares(fun, x0, loss=loss, f_scale=f_scale, residual_group=2,
                              max_iterations=max_iterations, covariance=False, trace=trace,
                              trace_name="selfcal/affine_bundle")
    a, Mt, t, y = unpack(res.x)
    if np.any(np.linalg.det(Mt) <= 0):
        raise SolverError("an affine motion lost its orientation (det M ≤ 0) in the affine bundle; "
                          "the projective motions are wrong (check the matches)")
    M, _, _ = _unit_det(Mt)
    return AffineReconstruction(np.concatenate([a, [1.0]]), M, t, y, res.residuals.reshape(-1, 4))
