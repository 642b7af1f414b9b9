"""The extended unified camera model (EUCM): the unified model with an ellipsoid for the sphere.

B. Khomutenko, G. Garcia and P. Martinet, "An Enhanced Unified Camera Model", IEEE Robotics and
Automation Letters 1(1), 2016, in the form of Usenko, Demmel and Cremers, "The Double Sphere
Camera Model" (3DV 2018), and of Basalt's ``eucm``. With p = (x, y, z) a point in the camera
frame:

    d = √(β (x² + y²) + z²)                                                        (E1)
    u = fx x / (α d + (1 − α) z) + cx,   v = fy y / (α d + (1 − α) z) + cy          (E2)

defined on the valid set

    z > −w d,   w = α / (1 − α) if α ≤ 0.5 else (1 − α) / α.                         (E3)

The closed-form back-projection: with m = ((u − cx)/fx, (v − cy)/fy) and r² = |m|²,

    m_z = (1 − β α² r²) / (α √(1 − (2α − 1) β r²) + 1 − α),                            (E4)
    direction = (m_x, m_y, m_z) / |(m_x, m_y, m_z)|,                                   (E5)

defined for r² ≤ 1/(β (2α − 1)) when α > 0.5. Parameters: α ∈ [0, 1], β > 0; α = 0 is the
pinhole camera, β = 1 the unified model of Mei (in α form, ξ = α/(1 − α)). Rays past 90°
(z < 0) are inside the valid set whenever α > 0.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelInputError
from .base import FocalModel, as_points, register_model
from .unified import jacobians_over, normalised_pixels, project_over


def valid_bound(alpha: float) -> float:
    """w of eq. (E3): a point is valid when z > −w d."""
    return float(alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha)


@register_model
class EUCM(FocalModel):
    """Extended unified camera of eqs. (E1–E5): ``fx fy cx cy`` (pixels), ``alpha``, ``beta``.

    :meth:`project` returns NaN outside the valid set (E3); :meth:`unproject` returns NaN
    directions for pixels outside its image.
    """

    name = "eucm"
    NAMES = ("fx", "fy", "cx", "cy", "alpha", "beta")

    def __init__(self, image_size: tuple[int, int], params: np.ndarray) -> None:
        super().__init__(image_size, params)
        alpha, beta = self._params[4:]
        if not (0.0 <= alpha <= 1.0):
            raise ModelInputError(f"eucm alpha must lie in [0, 1], got {alpha}")
        if not beta > 0:
            raise ModelInputError(f"eucm beta must be positive, got {beta}")
        #: w of eq. (E3): valid points have z > -w d.
        self.w: float = valid_bound(float(alpha))
        #: Largest angle from the optical axis (radians) inside the valid set: where
        #: cos θ = −w √(β sin²θ + cos²θ).
        if self.w >= 1.0:
            self.theta_max: float = float(np.pi)
        elif self.w == 0.0:
            self.theta_max = float(np.pi / 2)
        else:
            self.theta_max = float(np.pi - np.arctan(np.sqrt((1.0 - self.w**2) / (self.w**2 * beta))))

    @classmethod
    def example(cls) -> EUCM:
        """A 1024x1024 fisheye (α = 0.63, β = 1.04) whose image corners see about 100° off axis."""
        return cls((1024, 1024), np.array([424.6, 423.9, 511.3, 509.2, 0.63, 1.04]))

    # --- geometry ---------------------------------------------------------------------
    def _terms(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """r² = x² + y², d of (E1), the denominator of (E2), and the valid mask of (E3)."""
        alpha, beta = self._params[4:]
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        d = np.sqrt(beta * r2 + p[:, 2] ** 2)
        den = alpha * d + (1.0 - alpha) * p[:, 2]
        valid = (p[:, 2] > -self.w * d) & (den > 0)
        return r2, d, den, valid

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Eqs. (E1, E2): points (N, 3), metres -> pixels (N, 2); NaN outside the valid set."""
        p = as_points(p_cam, 3, "p_cam")
        _, _, den, valid = self._terms(p)
        return project_over(self._params, p, den, valid)

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, 6); NaN rows outside the valid set.

        With D the denominator of (E2) and m = (x, y)/D: dm/dθ = (∂(x, y)/∂θ − m ∂D/∂θ)/D, where
        ∇d = (β x, β y, z)/d, ∇D = α ∇d + (1 − α) e_z, ∂D/∂α = d − z, ∂D/∂β = α r²/(2d).
        """
        p = as_points(p_cam, 3, "p_cam")
        r2, d, den, valid = self._terms(p)
        alpha, beta = self._params[4:]
        with np.errstate(divide="ignore", invalid="ignore"):
            g_D = alpha * np.stack([beta * p[:, 0], beta * p[:, 1], p[:, 2]], axis=1) / d[:, None]
            g_D[:, 2] += 1.0 - alpha
            dD_dalpha = d - p[:, 2]
            dD_dbeta = alpha * r2 / (2.0 * d)
        return jacobians_over(self._params, p, den, valid, g_D, np.stack([dD_dalpha, dD_dbeta], axis=1))

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (E4, E5): pixels (N, 2) -> zero origins (N, 3), unit directions (N, 3); z < 0 past 90°.

        Directions are NaN for pixels with r² > 1/(β (2α − 1)) (α > 0.5) or whose ray leaves (E3).
        """
        alpha, beta = self._params[4:]
        mx, my, r2 = normalised_pixels(self._params, q)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = 1.0 - (2.0 * alpha - 1.0) * beta * r2
            inside = s >= 0 if alpha > 0.5 else np.ones(r2.shape, dtype=bool)
            mz = (1.0 - beta * alpha * alpha * r2) / (alpha * np.sqrt(np.where(inside, s, np.nan)) + 1.0 - alpha)
            d = np.stack([mx, my, mz], axis=1)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            dd = np.sqrt(beta * (d[:, 0] ** 2 + d[:, 1] ** 2) + d[:, 2] ** 2)
            ok = inside & np.all(np.isfinite(d), axis=1) & (d[:, 2] > -self.w * dd)
        d[~ok] = np.nan
        return np.zeros((r2.shape[0], 3)), d
