"""Projective bundle adjustment: every position's motion and every track's point, jointly.

The pairwise motions of ``motions.py`` take one position's triangulated points as exact, and a
rig's depth is far noisier than its image positions; that noise goes straight into the infinite
homographies of eq. 22. This refinement is the maximum-likelihood projective estimate instead:
with the canonical cameras P = (I 0) and P′ fixed (eqs. 9–10), it finds a homogeneous point
X_t (4,) per track, in the projective frame of position 0, and a motion H_0j (4, 4) per position
j ≥ 1 (H_00 = I), minimising the left and right reprojection errors of every observation,

    m ≃ P H_0j X_t,   m′ ≃ P′ H_0j X_t                                           (eq. 1 chained)

Then every motion between two positions is H_ij = H_0j H_0i⁻¹. The scales of each X_t and H_0j
are gauge freedoms, held by the damping and re-normalised after the solve.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from ..lsq import block_jacobian, solve_least_squares
from ..trace import NULL_TRACE, Trace


def _proj(P: np.ndarray, H: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q (N, 2) = π(P H_n X_n) for per-row H (N, 4, 4), dq/dvec(H) (N, 2, 16), dq/dX (N, 2, 4)."""
    PH = np.einsum("ij,njk->nik", P, H)
    y = np.einsum("nij,nj->ni", PH, X)
    q = y[:, :2] / y[:, 2:3]
    dy_h = P[None, :, :, None] * X[:, None, None, :]  # dy_m/dH_kl = P_mk X_l
    dq_h = (dy_h[:, :2] - q[:, :, None, None] * dy_h[:, 2:3]) / y[:, 2, None, None, None]
    dq_x = (PH[:, :2] - q[:, :, None] * PH[:, 2:3]) / y[:, 2, None, None]
    return q, dq_h.reshape(-1, 2, 16), dq_x


def projective_bundle(
    P: np.ndarray,
    P2: np.ndarray,
    track: np.ndarray,
    position: np.ndarray,
    q_left: np.ndarray,
    q_right: np.ndarray,
    X0: np.ndarray,
    H0: Sequence[np.ndarray],
    *,
    loss: str = "linear",
    f_scale: float = 1.0,
    max_iterations: int = 50,
    trace: Trace = NULL_TRACE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine points X (T, 4) and motions H_0j (P, 4, 4) (``H0[0]`` = I stays fixed).

    Observation k: track ``track[k]`` at position ``position[k]``, pixels ``q_left[k]``,
    ``q_right[k]`` (in the image units of P, P′). Returns X (T, 4) and H (P, 4, 4), both
    normalised to unit norm, and the residuals (K, 4).
    """
    n_pos = len(H0)
    n_pts = X0.shape[0]
    n_obs = track.size
    o_x = 16 * (n_pos - 1)
    x0 = np.concatenate([np.concatenate([np.asarray(H, float).reshape(-1) / np.linalg.norm(H) for H in H0[1:]])
                         if n_pos > 1 else np.zeros(0), (X0 / np.linalg.norm(X0, axis=1, keepdims=True)).reshape(-1)])
    moving = position > 0
    obs_rows = np.arange(n_obs)
    target = np.column_stack([q_left, q_right]).reshape(-1)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H = np.repeat(np.eye(4)[None], n_pos, axis=0)
        if n_pos > 1:
            H[1:] = x[:o_x].reshape(n_pos - 1, 4, 4)
        return H, x[o_x:].reshape(n_pts, 4)

    def fun(x: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        H, X = unpack(x)
        Hn = H[position]
        Xn = X[track]
        ql, dl_h, dl_x = _proj(P, Hn, Xn)
        qr, dr_h, dr_x = _proj(P2, Hn, Xn)
        r = np.column_stack([ql, qr]).reshape(-1) - target
        m = moving
        hc = (16 * (position[m] - 1))[:, None] + np.arange(16)[None, :]
        xc = (o_x + 4 * track)[:, None] + np.arange(4)[None, :]
        blocks = []
        for off, dh, dx in ((0, dl_h, dl_x), (2, dr_h, dr_x)):
            rr = 4 * obs_rows[:, None] + off + np.arange(2)[None, :]
            blocks += [(rr[m], hc, dh[m]), (rr, xc, dx)]
        J = block_jacobian(blocks, (4 * n_obs, x0.size))
        return r, J

    res = solve_least_squares(fun, x0, loss=loss, f_scale=f_scale, residual_group=2,
                              max_iterations=max_iterations, covariance=False, trace=trace,
                              trace_name="selfcal/projective_bundle")
    H, X = unpack(res.x)
    H = H / np.linalg.norm(H, axis=(1, 2), keepdims=True)
    X = X / np.linalg.norm(X, axis=1, keepdims=True)
    return X, H, res.residuals.reshape(-1, 4)
