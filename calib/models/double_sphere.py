"""The double sphere camera: two unit spheres ξ apart, then a pinhole shifted by α.

V. Usenko, N. Demmel and D. Cremers, "The Double Sphere Camera Model", 3DV 2018 (Kalibr's
``ds``, Basalt's ``ds``). With p = (x, y, z) a point in the camera frame:

    u = fx x / (α d2 + (1 − α)(ξ d1 + z)) + cx,   v likewise with fy, y, cy          eq. (40)
    d1 = √(x² + y² + z²),   d2 = √(x² + y² + (ξ d1 + z)²)                       eqs. (41, 42)

defined on the valid set eqs. (43–45):

    z > −w2 d1,   w2 = (w1 + ξ) / √(2 w1 ξ + ξ² + 1),
    w1 = α / (1 − α) if α ≤ 0.5 else (1 − α) / α.

This is the published condition (Basalt's and Kalibr's too), kept so that the same points are
valid here as there. It lies a little inside the fold of the projection: the exact fold is where
the second sphere's point has z = −w1, i.e. z + ξ d1 = −w1 d2; for :meth:`DoubleSphere.example`
the published limit is 125.61° from the axis and the fold 126.58°; for α = 0 (the unified model,
valid to z > −ξ d1) the published w2 is ξ/√(1 + ξ²) instead of ξ.

The closed-form back-projection, eqs. (46–51): with m = ((u − cx)/fx, (v − cy)/fy), r² = |m|²,

    m_z = (1 − α² r²) / (α √(1 − (2α − 1) r²) + 1 − α)                             eq. (50)
    p = (m_z ξ + √(m_z² + (1 − ξ²) r²)) / (m_z² + r²) · (m_x, m_y, m_z) − (0, 0, ξ)   eq. (46)

defined for r² ≤ 1/(2α − 1) when α > 0.5, eq. (51). Parameters: α ∈ [0, 1] and ξ ∈ [−1, 1] as
in the paper, less ξ = −1, where w2 = −1 and no point is valid. Rays past 90° (z < 0) are
inside the valid set whenever w2 > 0.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelInputError
from .base import FocalModel, as_points, register_model
from .unified import jacobians_over, normalised_pixels, project_over


def valid_bound(xi: float, alpha: float) -> float:
    """w2 of eqs. (44, 45): a point is valid when z > −w2 |p|."""
    w1 = alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha
    return float((w1 + xi) / np.sqrt(2.0 * w1 * xi + xi * xi + 1.0))


@register_model
class DoubleSphere(FocalModel):
    """Double sphere camera of eqs. (40–51): ``fx fy cx cy`` (pixels), ``xi``, ``alpha``.

    :meth:`project` returns NaN outside the valid set of eq. (43); :meth:`unproject` returns
    NaN directions outside the image of it (eq. 51 and the valid set).
    """

    name = "double-sphere"
    NAMES = ("fx", "fy", "cx", "cy", "xi", "alpha")

    def __init__(self, image_size: tuple[int, int], params: np.ndarray) -> None:
        super().__init__(image_size, params)
        xi, alpha = self._params[4:]
        if not (0.0 <= alpha <= 1.0):
            raise ModelInputError(f"double-sphere alpha must lie in [0, 1], got {alpha}")
        if not (-1.0 < xi <= 1.0):
            raise ModelInputError(f"double-sphere xi must lie in (-1, 1], got {xi}")
        #: w2 of eq. (44): valid points have z > -w2 |p|.
        self.w2: float = valid_bound(float(xi), float(alpha))
        #: Largest angle from the optical axis (radians) inside the valid set.
        self.theta_max: float = float(np.arccos(np.clip(-self.w2, -1.0, 1.0)))

    @classmethod
    def example(cls) -> DoubleSphere:
        """A 1024x1024 fisheye (ξ = −0.18, α = 0.59) whose image corners see about 100° off axis."""
        return cls((1024, 1024), np.array([351.8, 350.9, 510.7, 513.4, -0.18, 0.59]))

    # --- geometry ---------------------------------------------------------------------
    def _terms(self, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """d1, w = ξ d1 + z, d2, the denominator of eq. (40), and the valid mask of eq. (43)."""
        xi, alpha = self._params[4:]
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        d1 = np.sqrt(r2 + p[:, 2] ** 2)
        w = xi * d1 + p[:, 2]
        d2 = np.sqrt(r2 + w * w)
        den = alpha * d2 + (1.0 - alpha) * w
        valid = (d1 > 0) & (p[:, 2] > -self.w2 * d1) & (den > 0)
        return d1, w, d2, den, valid

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Eq. (40): points (N, 3), metres -> pixels (N, 2); NaN outside the valid set."""
        p = as_points(p_cam, 3, "p_cam")
        _, _, _, den, valid = self._terms(p)
        return project_over(self._params, p, den, valid)

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, 6); NaN rows outside the valid set.

        With D the denominator of eq. (40) and m = (x, y)/D: dm/dθ = (∂(x, y)/∂θ − m ∂D/∂θ)/D, where
        ∇d1 = p/d1, ∇w = ξ ∇d1 + e_z, ∇d2 = ((x, y, 0) + w ∇w)/d2, ∇D = α ∇d2 + (1 − α) ∇w,
        ∂D/∂ξ = (α w/d2 + 1 − α) d1 and ∂D/∂α = d2 − w.
        """
        p = as_points(p_cam, 3, "p_cam")
        n = p.shape[0]
        d1, w, d2, den, valid = self._terms(p)
        xi, alpha = self._params[4:]
        with np.errstate(divide="ignore", invalid="ignore"):
            g_d1 = p / d1[:, None]
            g_w = xi * g_d1
            g_w[:, 2] += 1.0
            xy0 = np.concatenate([p[:, :2], np.zeros((n, 1))], axis=1)
            g_d2 = (xy0 + w[:, None] * g_w) / d2[:, None]
            g_D = alpha * g_d2 + (1.0 - alpha) * g_w
            dD_dxi = (alpha * w / d2 + 1.0 - alpha) * d1
            dD_dalpha = d2 - w
        return jacobians_over(self._params, p, den, valid, g_D, np.stack([dD_dxi, dD_dalpha], axis=1))

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (46–51): pixels (N, 2) -> zero origins (N, 3), unit directions (N, 3); z < 0 past 90°.

        Directions are NaN for pixels outside Θ of eq. (51) or whose ray leaves the valid set.
        """
        xi, alpha = self._params[4:]
        mx, my, r2 = normalised_pixels(self._params, q)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = 1.0 - (2.0 * alpha - 1.0) * r2
            inside = s >= 0 if alpha > 0.5 else np.ones(r2.shape, dtype=bool)
            mz = (1.0 - alpha * alpha * r2) / (alpha * np.sqrt(np.where(inside, s, np.nan)) + 1.0 - alpha)
            mz2 = mz * mz
            k = (mz * xi + np.sqrt(mz2 + (1.0 - xi * xi) * r2)) / (mz2 + r2)
            d = np.stack([k * mx, k * my, k * mz - xi], axis=1)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            ok = inside & np.all(np.isfinite(d), axis=1) & (d[:, 2] > -self.w2)
        d[~ok] = np.nan
        return np.zeros((r2.shape[0], 3)), d
