"""The camera model of the nonlinear method (Jain, Kasturi & Schunck, Machine Vision 1995, §10.4).

Parameters, as the text lists them: the camera constant ``f`` (sensor unit, e.g. mm), the
corrections ``xp``, ``yp`` to the location of the principal point (sensor unit, the text's y-up
image plane), the radial coefficients ``kappa1``, ``kappa2``, ``kappa3`` (sensor unit⁻², ⁻⁴,
⁻⁶) and the horizontal scale ``sx`` (the inverse of the τx of eq. 10.3). Structural options
(``sensor:`` in calibration.yaml): the sensor constants ``dx dy ncx nfx`` (effective pitch
``dpx = dx ncx / nfx``, ``dpy = dy``, as Tsai's model) and the nominal image centre
``cx_nominal``, ``cy_nominal`` (pixels; eqs. 10.1–10.2, the middle of the array, by default).

A pixel (u, v) gives the uncorrected image-plane coordinates of eqs. 10.3–10.4 relative to the
principal point, written here with y down like rigcal's camera frame (the text's ỹ points up):

    a = dpx (u − cx_nominal) / sx − xp,   b = dpy (v − cy_nominal) + yp        (= x̃ − x_p, −(ỹ − y_p))
    D = 1 + κ1 r² + κ2 r⁴ + κ3 r⁶,   r² = a² + b²
    a D = f xc / zc,   b D = f yc / zc                                   (eqs. 10.56–10.57)

The polynomial maps measured to corrected coordinates, so unprojecting is closed form and
projecting solves g(r) = r D(r) = r_u for the radius (safeguarded Newton on the bracket [0, fold]).
The model is a camera only up to the first fold of g (g′ = 0), where κ2, κ3 extrapolate beyond
the data: pixels past it unproject to NaN and points whose r_u exceeds g(fold) project to NaN,
as do points with zc <= 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ModelInputError
from .base import CameraModel, as_points, exact_values, register_model
from .tsai import check_options, perspective, sensor_constants

_NAMES = ("f", "xp", "yp", "kappa1", "kappa2", "kappa3", "sx")
_OPTIONS = ("dx", "dy", "ncx", "nfx", "cx_nominal", "cy_nominal")
_NEWTON_ITERATIONS = 80


def fold_radius(k1: float, k2: float, k3: float) -> float:
    """The smallest r > 0 where g(r) = r (1 + κ1 r² + κ2 r⁴ + κ3 r⁶) stops growing (g′ = 0); inf if never.

    g′ = 1 + 3κ1 s + 5κ2 s² + 7κ3 s³ with s = r²: the smallest positive real root in s.
    """
    coeffs = np.trim_zeros(np.array([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]), "f")
    if coeffs.size <= 1:
        return float("inf")
    roots = np.roots(coeffs)
    real = roots[(np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)].real
    return float(np.sqrt(real.min())) if real.size else float("inf")


def solve_corrected_radius(ru: np.ndarray, k1: float, k2: float, k3: float, r_fold: float) -> np.ndarray:
    """r (N,) with r D(r) = ru for ru (N,) >= 0 on [0, r_fold]; NaN where ru is beyond g(r_fold).

    g is increasing on the bracket, so Newton steps that leave it are replaced by bisection.
    """
    ru = np.asarray(ru, dtype=float)

    def g(r: np.ndarray) -> np.ndarray:
        s = r * r
        return r * (1.0 + s * (k1 + s * (k2 + s * k3)))

    lo = np.zeros_like(ru)
    if np.isfinite(r_fold):
        hi = np.full_like(ru, r_fold)
        bad = ru > g(np.array(r_fold))
    else:
        hi = np.maximum(ru, 1e-300)
        bad = np.zeros(ru.shape, dtype=bool)
        for _ in range(200):  # g grows without bound here: widen until g(hi) >= ru
            short = g(hi) < ru
            if not np.any(short):
                break
            hi = np.where(short, 2.0 * hi, hi)
    r = np.clip(ru, lo, hi)
    for _ in range(_NEWTON_ITERATIONS):
        s = r * r
        val = r * (1.0 + s * (k1 + s * (k2 + s * k3))) - ru
        lo = np.where(val < 0, r, lo)
        hi = np.where(val > 0, r, hi)
        dg = 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3))
        with np.errstate(divide="ignore", invalid="ignore"):
            nxt = r - val / dg
        outside = ~np.isfinite(nxt) | (nxt <= lo) | (nxt >= hi)
        nxt = np.where(outside, 0.5 * (lo + hi), nxt)
        done = np.abs(nxt - r) <= 1e-15 * np.maximum(r, 1e-300)
        r = nxt
        if np.all(done | bad):
            break
    return np.where(bad, np.nan, r)


@register_model
class JKSNonlinear(CameraModel):
    """The §10.4 model: ``f xp yp kappa1 kappa2 kappa3 sx`` with sensor options (see the module)."""

    name = "jks-nonlinear"
    options_key = "sensor"

    def __init__(
        self,
        image_size: tuple[int, int],
        params: np.ndarray,
        *,
        dx: float = 1.0,
        dy: float = 1.0,
        ncx: float | None = None,
        nfx: float | None = None,
        cx_nominal: float | None = None,
        cy_nominal: float | None = None,
    ) -> None:
        super().__init__(image_size, params)
        w, h = self.image_size
        self.dx, self.dy, self.ncx, self.nfx = sensor_constants("jks-nonlinear", w, dx, dy, ncx, nfx)
        cxn = float((w - 1) / 2.0 if cx_nominal is None else cx_nominal)
        cyn = float((h - 1) / 2.0 if cy_nominal is None else cy_nominal)
        if not (np.isfinite(cxn) and np.isfinite(cyn)):
            raise ModelInputError(f"jks-nonlinear nominal centre must be finite pixels, got ({cxn}, {cyn})")
        if self._params[0] <= 0:
            raise ModelInputError(f"jks-nonlinear camera constant f must be positive, got {self._params[0]}")
        if self._params[6] <= 0:
            raise ModelInputError(f"jks-nonlinear horizontal scale sx must be positive, got {self._params[6]}")
        self.cx_nominal, self.cy_nominal = cxn, cyn
        self.dpx = self.dx * self.ncx / self.nfx
        self.dpy = self.dy
        self.r_fold = fold_radius(*self._params[3:6])

    # --- parameters -------------------------------------------------------------------
    @property
    def param_names(self) -> tuple[str, ...]:
        return _NAMES

    @property
    def distortion_names(self) -> tuple[str, ...]:
        return ("kappa1", "kappa2", "kappa3")

    def _replace(self, params: np.ndarray) -> JKSNonlinear:
        return JKSNonlinear(self.image_size, params, **self.options())

    def options(self) -> dict[str, Any]:
        return {"dx": self.dx, "dy": self.dy, "ncx": self.ncx, "nfx": self.nfx,
                "cx_nominal": self.cx_nominal, "cy_nominal": self.cy_nominal}

    def equivalents(self) -> dict[str, dict[str, float]]:
        """The pinhole part in pixels (fx = f sx / dpx, fy = f / dpy, cx, cy), for readers of the file."""
        K = self.K()
        return {"pinhole": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}}

    @classmethod
    def from_values(cls, image_size: tuple[int, int], values: dict[str, float], **options: Any) -> JKSNonlinear:
        """Build from ``{f, xp, yp, kappa1, kappa2, kappa3, sx}`` and the sensor options."""
        check_options("jks-nonlinear", options, _OPTIONS)
        return cls(image_size, exact_values("jks-nonlinear", _NAMES, values, extra="unexpected"), **options)

    @classmethod
    def example(cls) -> JKSNonlinear:
        """A 640 x 480 camera of 10 µm pixels, f = 8 mm, barrel distortion of about 6 px in the corners."""
        return cls((640, 480), np.array([8.0, 0.02, -0.015, 1.5e-3, -4.0e-5, 1.0e-6, 1.002]), dx=0.01, dy=0.01)

    def K(self) -> np.ndarray:
        """The linear part (pixels): fx = f sx / dpx, fy = f / dpy, cx = cx_nominal + sx xp / dpx,
        cy = cy_nominal − yp / dpy."""
        f, xp, yp, _, _, _, sx = self._params
        return np.array([[f * sx / self.dpx, 0.0, self.cx_nominal + sx * xp / self.dpx],
                         [0.0, f / self.dpy, self.cy_nominal - yp / self.dpy], [0.0, 0.0, 1.0]])

    # --- image plane <-> pixels -------------------------------------------------------
    def pixels_to_plane(self, q: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> (a, b) (N, 2): uncorrected image-plane coordinates about the principal
        point, y down, sensor unit."""
        q = as_points(q, 2, "q")
        _, xp, yp, _, _, _, sx = self._params
        return np.stack([self.dpx * (q[:, 0] - self.cx_nominal) / sx - xp,
                         self.dpy * (q[:, 1] - self.cy_nominal) + yp], axis=1)

    def plane_to_pixels(self, w: np.ndarray) -> np.ndarray:
        """(a, b) (N, 2) -> pixels (N, 2)."""
        _, xp, yp, _, _, _, sx = self._params
        return np.stack([self.cx_nominal + sx * (w[:, 0] + xp) / self.dpx,
                         self.cy_nominal + (w[:, 1] - yp) / self.dpy], axis=1)

    # --- geometry ---------------------------------------------------------------------
    def _plane(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Corrected (xu, N×2), uncorrected (w, N×2) coordinates, D (N,) and 1/zc (N,); NaN behind
        the camera or beyond the fold."""
        f, _, _, k1, k2, k3, _ = self._params
        xu, iz, _ = perspective(f, p)
        ru = np.hypot(xu[:, 0], xu[:, 1])
        ok = np.isfinite(ru)
        r = solve_corrected_radius(np.where(ok, ru, 0.0), k1, k2, k3, self.r_fold)
        r = np.where(ok, r, np.nan)
        s = r * r
        D = 1.0 + s * (k1 + s * (k2 + s * k3))
        return xu, xu / D[:, None], D, iz

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the camera frame -> pixels (N, 2); NaN behind or beyond the fold."""
        p = as_points(p_cam, 3, "p_cam")
        _, w, _, _ = self._plane(p)
        return self.plane_to_pixels(w)

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, 7) in ``f xp yp kappa1 kappa2 kappa3 sx`` order.

        w = (a, b) is implicit in F(w) = w D(|w|²) − xu = 0: dw = M⁻¹ (dxu − w dD) with
        M = D I + 2 D′ w wᵀ, D′ = dD/ds = κ1 + 2κ2 s + 3κ3 s², M⁻¹ = (I − 2 D′ w wᵀ / (D + 2 D′ s)) / D,
        and dD/dκn = sⁿ.
        """
        p = as_points(p_cam, 3, "p_cam")
        n = p.shape[0]
        f, xp, _, k1, k2, k3, sx = self._params
        xu, w, D, iz = self._plane(p)
        q = self.plane_to_pixels(w)
        s = np.sum(w * w, axis=1)
        Dp = k1 + s * (2.0 * k2 + 3.0 * k3 * s)
        outer = w[:, :, None] * w[:, None, :]
        Minv = (np.eye(2)[None] - (2.0 * Dp / (D + 2.0 * Dp * s))[:, None, None] * outer) / D[:, None, None]
        dxu_dp = perspective(f, p)[2]
        S = np.array([sx / self.dpx, 1.0 / self.dpy])  # dq / dw, diagonal
        dq_dp = S[None, :, None] * (Minv @ dxu_dp)
        dq_dk = np.zeros((n, 2, 7))
        dq_dk[:, :, 0] = S * (Minv @ (xu / f)[:, :, None])[:, :, 0]
        for j, power in ((3, 1), (4, 2), (5, 3)):
            dq_dk[:, :, j] = S * (-Minv @ ((s**power)[:, None] * w)[:, :, None])[:, :, 0]
        dq_dk[:, 0, 1] = sx / self.dpx
        dq_dk[:, 1, 2] = -1.0 / self.dpy
        dq_dk[:, 0, 6] = (w[:, 0] + xp) / self.dpx
        bad = ~np.isfinite(q).all(axis=1)
        dq_dp[bad] = np.nan
        dq_dk[bad] = np.nan
        return q, dq_dp, dq_dk

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> zero origins (N, 3) and unit directions (N, 3), closed form (eqs. 10.56–10.57);
        NaN directions for pixels beyond the fold."""
        w = self.pixels_to_plane(q)
        f, _, _, k1, k2, k3, _ = self._params
        s = np.sum(w * w, axis=1)
        D = 1.0 + s * (k1 + s * (k2 + s * k3))
        d = np.concatenate([w * D[:, None] / f, np.ones((w.shape[0], 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d[s > self.r_fold**2] = np.nan
        return np.zeros_like(d), d
