"""Projection through one denominator, q = (fx x / D + cx, fy y / D + cy), and its Jacobians.

The form shared by the unified models (EUCM, double sphere): each model says what its denominator
D of a point p = (x, y, z) is, where it is valid and how it changes; these functions do the rest.
"""

from __future__ import annotations

import numpy as np

from .base import as_points


def project_over(params: np.ndarray, p: np.ndarray, den: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Points (N, 3) with denominators D (N,) -> pixels (N, 2); NaN where not ``valid``.

    ``params`` starts with ``fx fy cx cy``.
    """
    fx, fy, cx, cy = params[:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        m = p[:, :2] / np.where(valid, den, np.nan)[:, None]
    return np.stack([fx * m[:, 0] + cx, fy * m[:, 1] + cy], axis=1)


def jacobians_over(
    params: np.ndarray,
    p: np.ndarray,
    den: np.ndarray,
    valid: np.ndarray,
    grad_den: np.ndarray,
    dden_dterms: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (N, 2), dq/dp (N, 2, 3), dq/dparams (N, 2, 4 + K); NaN rows where not ``valid``.

    ``params`` is ``fx fy cx cy`` and the model's K terms; ``grad_den`` (N, 3) is ∇D with respect
    to p and ``dden_dterms`` (N, K) the derivatives of D with respect to the K terms. With
    m = (x, y)/D: dm/dθ = (∂(x, y)/∂θ − m ∂D/∂θ)/D.
    """
    n = p.shape[0]
    fx, fy, cx, cy = params[:4]
    f = np.array([fx, fy])
    with np.errstate(divide="ignore", invalid="ignore"):
        den = np.where(valid, den, np.nan)
        m = p[:, :2] / den[:, None]  # as in project_over(), to the last bit
        iden = 1.0 / den
        dm_dp = (np.eye(3)[None, :2, :] - m[:, :, None] * grad_den[:, None, :]) * iden[:, None, None]
    q = m * f + np.array([cx, cy])
    dq_dp = f[None, :, None] * dm_dp
    dq_dk = np.zeros((n, 2, len(params)))
    dq_dk[:, 0, 0] = m[:, 0]
    dq_dk[:, 1, 1] = m[:, 1]
    dq_dk[:, 0, 2] = 1.0
    dq_dk[:, 1, 3] = 1.0
    fm_D = -f[None, :] * m * iden[:, None]  # dq/dD
    for i in range(dden_dterms.shape[1]):
        dq_dk[:, :, 4 + i] = fm_D * dden_dterms[:, i, None]
    dq_dp[~valid] = np.nan
    dq_dk[~valid] = np.nan
    return q, dq_dp, dq_dk


def normalised_pixels(params: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (N, 2) -> m_x = (u − cx)/fx, m_y = (v − cy)/fy and r² = m_x² + m_y², each (N,)."""
    q = as_points(q, 2, "q")
    fx, fy, cx, cy = params[:4]
    mx = (q[:, 0] - cx) / fx
    my = (q[:, 1] - cy) / fy
    return mx, my, mx * mx + my * my
