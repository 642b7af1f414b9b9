"""Kannala–Brandt fisheye camera, numerically identical to ``cv2.fisheye.projectPoints`` (alpha 0).

Kannala & Brandt, "A generic camera model and calibration method for conventional, wide-angle,
and fish-eye lenses", IEEE PAMI 28(8), 2006, eq. (6), in the form of OpenCV's fisheye module:
with θ the angle between the ray and the optical axis and φ its azimuth,

    θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)                               (KB1)
    x' = θ_d cos φ,   y' = θ_d sin φ                                           (KB2)
    u = fx x' + cx,   v = fy y' + cy                                           (KB3)

θ = atan2(√(x² + y²), z) also covers points behind the image plane (z < 0), so fields of view
beyond 180° are modelled. The model is defined for θ < θ_max, the first angle where θ_d stops
increasing (or π); beyond it the projection is not injective and this class returns NaN.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelInputError
from .base import FocalModel, as_points, register_model

_NEWTON_ITERATIONS = 100


def theta_max(k: np.ndarray) -> float:
    """The largest θ (radians, ≤ π) up to which θ_d of eq. (KB1) increases, for k = (k1..k4).

    dθ_d/dθ = 1 + 3k1 θ² + 5k2 θ⁴ + 7k3 θ⁶ + 9k4 θ⁸ is a quartic in u = θ²; its smallest
    positive real root bounds the monotonic range.
    """
    k1, k2, k3, k4 = (float(v) for v in k)
    roots = np.roots([9 * k4, 7 * k3, 5 * k2, 3 * k1, 1.0]) if any((k1, k2, k3, k4)) else np.array([])
    u = [r.real for r in np.atleast_1d(roots) if abs(r.imag) <= 1e-12 * max(1.0, abs(r)) and r.real > 0]
    return float(min([np.pi] + [np.sqrt(v) for v in u]))


@register_model
class KannalaBrandt(FocalModel):
    """Fisheye camera of eqs. (KB1–KB3): parameters ``fx fy cx cy`` (pixels) and ``k1..k4``.

    :meth:`project` returns NaN for rays at θ >= :attr:`theta_max` (including the backward
    axis); :meth:`unproject` returns NaN directions for pixels with θ_d >= θ_d(θ_max), and
    directions with z < 0 for pixels beyond 90°.
    """

    name = "kannala-brandt"
    NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")

    def __init__(self, image_size: tuple[int, int], params: np.ndarray) -> None:
        super().__init__(image_size, params)
        self._k = self._params[4:8].copy()
        #: Largest angle from the optical axis (radians) the model can represent, ≤ π.
        self.theta_max: float = theta_max(self._k)
        self._theta_d_max = float(self._theta_d(np.array([self.theta_max]))[0])

    @classmethod
    def from_opencv(cls, image_size: tuple[int, int], K: np.ndarray, D: np.ndarray) -> KannalaBrandt:
        """From a cv2.fisheye camera matrix (3, 3) without skew and D = (k1, k2, k3, k4)."""
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ModelInputError(f"camera matrix K must be a finite 3x3 array, got shape {K.shape}")
        if K[0, 1] != 0 or K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise ModelInputError(
                f"camera matrix K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (alpha 0), got {K.tolist()}"
            )
        D = np.asarray(D, dtype=float).reshape(-1)
        if D.shape[0] != 4:
            raise ModelInputError(f"cv2.fisheye distortion D has 4 coefficients k1..k4, got {D.shape[0]}")
        return cls(image_size, np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], D]))

    @classmethod
    def example(cls) -> KannalaBrandt:
        """A 1024x1024 fisheye whose image corners see about 100° off axis (a 200° diagonal)."""
        return cls((1024, 1024), np.array([397.1, 396.5, 513.2, 509.8, 0.021, -0.0043, 0.0011, -0.00012]))

    def dist_coeffs(self) -> np.ndarray:
        """cv2.fisheye's D = (k1, k2, k3, k4), shape (4,)."""
        return self._k.copy()

    # --- geometry ---------------------------------------------------------------------
    def _theta_d(self, theta: np.ndarray) -> np.ndarray:
        """Eq. (KB1), in OpenCV's order of operations."""
        k1, k2, k3, k4 = self._k
        t2 = theta * theta
        t4 = t2 * t2
        t6 = t4 * t2
        t8 = t4 * t4
        return theta * (1 + k1 * t2 + k2 * t4 + k3 * t6 + k4 * t8)

    def _dtheta_d(self, theta: np.ndarray) -> np.ndarray:
        k1, k2, k3, k4 = self._k
        t2 = theta * theta
        return 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))

    def _angles(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """rho = √(x²+y²), θ, (cos φ, sin φ) (0 on the axis), and the valid mask (θ < θ_max)."""
        rho = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(rho, p[:, 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.where(rho > 0, p[:, 0] / rho, 0.0)
            s = np.where(rho > 0, p[:, 1] / rho, 0.0)
        valid = (theta < self.theta_max) & ((rho > 0) | (p[:, 2] > 0))
        return rho, theta, c, s, valid

    def _normalised(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Eq. (KB2): (x', y') (N, 2), θ (N,), valid (N,).

        In front of the camera the arithmetic is OpenCV's (a = x/z, r = |a|, θ = atan r,
        x' = a θ_d / r) so that both agree to the last bits; elsewhere θ = atan2(ρ, z).
        """
        rho, theta, c, s, valid = self._angles(p)
        front = p[:, 2] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            a = p[:, :2] / np.where(front, p[:, 2], 1.0)[:, None]
            r = np.hypot(a[:, 0], a[:, 1])
            theta_front = np.arctan(r)
            theta = np.where(front, theta_front, theta)
            td = self._theta_d(theta)
            cdist = np.where(r > 1e-8, td / r, 1.0)
            xy_front = a * cdist[:, None]
            xy_back = td[:, None] * np.stack([c, s], axis=1)
        xy = np.where(front[:, None], xy_front, xy_back)
        xy[~valid] = np.nan
        return xy, theta, valid

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Eqs. (KB1–KB3): points (N, 3), metres -> pixels (N, 2); NaN at θ >= θ_max."""
        p = as_points(p_cam, 3, "p_cam")
        xy, _, _ = self._normalised(p)
        fx, fy, cx, cy = self._params[:4]
        return np.stack([xy[:, 0] * fx + cx, xy[:, 1] * fy + cy], axis=1)

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, 8); NaN rows at θ >= θ_max.

        With (c, s) = (cos φ, sin φ): x' = θ_d c, and
        dx'/dp = θ_d/ρ (e_x − c ∇ρ) + c θ_d'(θ) ∇θ, ∇ρ = (c, s, 0), ∇θ = (z c, z s, −ρ)/|p|²,
        in which θ_d/ρ stays finite on the axis (its limit is 1/z), so no term blows up there.
        """
        p = as_points(p_cam, 3, "p_cam")
        n = p.shape[0]
        xy, _, valid = self._normalised(p)
        rho, theta, c, s, _ = self._angles(p)
        z = p[:, 2]
        n2 = np.einsum("ij,ij->i", p, p)
        td = self._theta_d(theta)
        dtd = self._dtheta_d(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(rho > 0, td / rho, 1.0 / z)  # θ_d / ρ
            inv_n2 = 1.0 / n2
        grad_theta = np.stack([z * c, z * s, -rho], axis=1) * inv_n2[:, None]
        e = np.eye(3)[None, :2, :]  # e_x, e_y
        cs = np.stack([c, s], axis=1)  # (N, 2)
        grad_rho = np.stack([c, s, np.zeros(n)], axis=1)
        dxy_dp = ratio[:, None, None] * (e - cs[:, :, None] * grad_rho[:, None, :]) + (
            cs[:, :, None] * (dtd[:, None] * grad_theta)[:, None, :]
        )
        fx, fy, cx, cy = self._params[:4]
        f = np.array([fx, fy])
        q = xy * f + np.array([cx, cy])
        dq_dp = f[None, :, None] * dxy_dp

        dq_dparams = np.zeros((n, 2, 8))
        dq_dparams[:, 0, 0] = xy[:, 0]
        dq_dparams[:, 1, 1] = xy[:, 1]
        dq_dparams[:, 0, 2] = 1.0
        dq_dparams[:, 1, 3] = 1.0
        t = theta.copy()
        t2 = theta * theta
        for i in range(4):
            t = t * t2  # θ^(2i+3)
            dq_dparams[:, :, 4 + i] = f[None, :] * cs * t[:, None]
        dq_dp[~valid] = np.nan
        dq_dparams[~valid] = np.nan
        return q, dq_dp, dq_dparams

    def unproject_theta(self, theta_d: np.ndarray) -> np.ndarray:
        """Invert eq. (KB1) on [0, θ_max): θ_d (N,) -> θ (N,), NaN where θ_d >= θ_d(θ_max).

        Newton's method safeguarded by bisection on the bracket [lo, hi] that always holds the
        root (θ_d increases on it), run until the bracket or step reaches machine precision.
        """
        theta_d = np.asarray(theta_d, dtype=float)
        ok = (theta_d >= 0) & (theta_d < self._theta_d_max)
        target = np.where(ok, theta_d, 0.0)
        lo = np.zeros_like(target)
        hi = np.full_like(target, self.theta_max)
        t = np.minimum(target, 0.5 * (lo + hi))
        for _ in range(_NEWTON_ITERATIONS):
            f = self._theta_d(t) - target
            lo = np.where(f <= 0, t, lo)
            hi = np.where(f >= 0, t, hi)
            df = self._dtheta_d(t)
            with np.errstate(divide="ignore", invalid="ignore"):
                t_new = t - f / df
            outside = ~((t_new > lo) & (t_new < hi))
            t_new = np.where(outside, 0.5 * (lo + hi), t_new)
            done = (np.abs(t_new - t) <= 4e-16 * np.maximum(t, 1e-300)) | (f == 0)
            t = np.where(f == 0, t, t_new)
            if np.all(done):
                break
        t[~ok] = np.nan
        return t

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> zero origins (N, 3), unit directions (N, 3); z < 0 beyond 90°.

        Directions are NaN for pixels outside the image of θ < θ_max.
        """
        q = as_points(q, 2, "q")
        fx, fy, cx, cy = self._params[:4]
        xy = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], axis=1)
        td = np.hypot(xy[:, 0], xy[:, 1])
        theta = self.unproject_theta(td)
        with np.errstate(divide="ignore", invalid="ignore"):
            cs = np.where(td[:, None] > 0, xy / td[:, None], 0.0)
        st = np.sin(theta)
        d = np.stack([st * cs[:, 0], st * cs[:, 1], np.cos(theta)], axis=1)
        return np.zeros((q.shape[0], 3)), d
