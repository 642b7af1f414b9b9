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

from typing import Any

import numpy as np

from ..errors import ModelInputError
from .base import CameraModel, as_points, register_model

_NAMES = ("fx", "fy", "cx", "cy", "alpha", "beta")


def valid_bound(alpha: float) -> float:
    """w of eq. (E3): a point is valid when z > −w d."""
    return float(alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha)


@register_model
class EUCM(CameraModel):
    """Extended unified camera of eqs. (E1–E5): ``fx fy cx cy`` (pixels), ``alpha``, ``beta``.

    :meth:`project` returns NaN outside the valid set (E3); :meth:`unproject` returns NaN
    directions for pixels outside its image.
    """

    name = "eucm"

    def __init__(self, image_size: tuple[int, int], params: np.ndarray) -> None:
        super().__init__(image_size, params)
        fx, fy, _, _, alpha, beta = self._params
        if not (fx > 0 and fy > 0):
            raise ModelInputError(f"eucm focal lengths must be positive pixels, got fx={fx}, fy={fy}")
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

    # --- parameters -------------------------------------------------------------------
    @property
    def param_names(self) -> tuple[str, ...]:
        return _NAMES

    @property
    def distortion_names(self) -> tuple[str, ...]:
        return _NAMES[4:]

    def _replace(self, params: np.ndarray) -> EUCM:
        return EUCM(self.image_size, params)

    @classmethod
    def from_values(cls, image_size: tuple[int, int], values: dict[str, float], **options: Any) -> EUCM:
        """Build from ``fx fy cx cy alpha beta`` by name."""
        if options:
            raise ModelInputError(f"eucm takes no options, got {sorted(options)}")
        missing = [n for n in _NAMES if n not in values]
        unknown = sorted(set(values) - set(_NAMES))
        if missing or unknown:
            raise ModelInputError(f"eucm needs exactly {' '.join(_NAMES)}; missing {missing}, unknown {unknown}")
        return cls(image_size, np.array([float(values[n]) for n in _NAMES]))

    @classmethod
    def example(cls) -> EUCM:
        """A 1024x1024 fisheye (α = 0.63, β = 1.04) whose image corners see about 100° off axis."""
        return cls((1024, 1024), np.array([424.6, 423.9, 511.3, 509.2, 0.63, 1.04]))

    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self._params[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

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
        fx, fy, cx, cy = self._params[:4]
        with np.errstate(divide="ignore", invalid="ignore"):
            m = p[:, :2] / np.where(valid, den, np.nan)[:, None]
        return np.stack([fx * m[:, 0] + cx, fy * m[:, 1] + cy], axis=1)

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, 6); NaN rows outside the valid set.

        With D the denominator of (E2) and m = (x, y)/D: dm/dθ = (∂(x, y)/∂θ − m ∂D/∂θ)/D, where
        ∇d = (β x, β y, z)/d, ∇D = α ∇d + (1 − α) e_z, ∂D/∂α = d − z, ∂D/∂β = α r²/(2d).
        """
        p = as_points(p_cam, 3, "p_cam")
        n = p.shape[0]
        r2, d, den, valid = self._terms(p)
        fx, fy, cx, cy, alpha, beta = self._params
        f = np.array([fx, fy])
        with np.errstate(divide="ignore", invalid="ignore"):
            den = np.where(valid, den, np.nan)
            m = p[:, :2] / den[:, None]  # as in project(), to the last bit
            iden = 1.0 / den
            g_D = alpha * np.stack([beta * p[:, 0], beta * p[:, 1], p[:, 2]], axis=1) / d[:, None]
            g_D[:, 2] += 1.0 - alpha
            dm_dp = (np.eye(3)[None, :2, :] - m[:, :, None] * g_D[:, None, :]) * iden[:, None, None]
            dD_dalpha = d - p[:, 2]
            dD_dbeta = alpha * r2 / (2.0 * d)
        q = m * f + np.array([cx, cy])
        dq_dp = f[None, :, None] * dm_dp
        dq_dk = np.zeros((n, 2, 6))
        dq_dk[:, 0, 0] = m[:, 0]
        dq_dk[:, 1, 1] = m[:, 1]
        dq_dk[:, 0, 2] = 1.0
        dq_dk[:, 1, 3] = 1.0
        fm_D = -f[None, :] * m * iden[:, None]  # dq/dD
        dq_dk[:, :, 4] = fm_D * dD_dalpha[:, None]
        dq_dk[:, :, 5] = fm_D * dD_dbeta[:, None]
        dq_dp[~valid] = np.nan
        dq_dk[~valid] = np.nan
        return q, dq_dp, dq_dk

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. (E4, E5): pixels (N, 2) -> zero origins (N, 3), unit directions (N, 3); z < 0 past 90°.

        Directions are NaN for pixels with r² > 1/(β (2α − 1)) (α > 0.5) or whose ray leaves (E3).
        """
        q = as_points(q, 2, "q")
        fx, fy, cx, cy, alpha, beta = self._params
        mx = (q[:, 0] - cx) / fx
        my = (q[:, 1] - cy) / fy
        r2 = mx * mx + my * my
        with np.errstate(invalid="ignore", divide="ignore"):
            s = 1.0 - (2.0 * alpha - 1.0) * beta * r2
            inside = s >= 0 if alpha > 0.5 else np.ones(r2.shape, dtype=bool)
            mz = (1.0 - beta * alpha * alpha * r2) / (alpha * np.sqrt(np.where(inside, s, np.nan)) + 1.0 - alpha)
            d = np.stack([mx, my, mz], axis=1)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            dd = np.sqrt(beta * (d[:, 0] ** 2 + d[:, 1] ** 2) + d[:, 2] ** 2)
            ok = inside & np.all(np.isfinite(d), axis=1) & (d[:, 2] > -self.w * dd)
        d[~ok] = np.nan
        return np.zeros((q.shape[0], 3)), d
