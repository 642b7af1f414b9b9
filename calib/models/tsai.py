"""Tsai's camera model (Tsai 1987; seed 000 §10.1–10.2), as Willson's implementation writes it.

Parameters ``f`` (in the sensor unit, e.g. mm), ``kappa1`` (sensor unit⁻²), ``sx`` (horizontal
scale, the τx of eq. 10.3), ``cx``, ``cy`` (pixels); structural options the sensor constants
``dx``, ``dy`` (centre-to-centre distance of sensor elements, sensor unit), ``ncx`` (sensor
elements in x) and ``nfx`` (pixels in a frame line). With the effective pixel pitch
``dpx = dx · ncx / nfx`` and ``dpy = dy``, for a point (xc, yc, zc) of the camera frame
(x right, y down, z forward, as every rigcal model):

    Xu = f xc / zc,  Yu = f yc / zc                          (undistorted sensor plane, eq. 10.29–10.30)
    Xu = Xd (1 + κ1 rd²),  Yu = Yd (1 + κ1 rd²),  rd² = Xd² + Yd²     (eq. 10.31–10.33)
    u = sx Xd / dpx + cx,  v = Yd / dpy + cy                 (pixels, eq. 10.3–10.4 inverted)

The distortion maps distorted to undistorted coordinates, so projecting solves the cubic
κ1 rd³ + rd − ru = 0 for rd (Newton, monotone from rd = ru); unprojecting is closed form.
Where κ1 < 0 and ru exceeds the fold of the cubic (ru > 2 / (3 √(−3 κ1))) the point has no
image and projects to NaN, as do points with zc <= 0.

The sensor-plane y axis here points down, like the rows; the y-up image-plane coordinates of
the text (eq. 10.4) are used only inside ``calib/tsai.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ModelInputError
from .base import CameraModel, as_points, exact_values, register_model

_NAMES = ("f", "kappa1", "sx", "cx", "cy")
_OPTIONS = ("dx", "dy", "ncx", "nfx")
_NEWTON_ITERATIONS = 60


def solve_distorted_radius(ru: np.ndarray, kappa1: float) -> np.ndarray:
    """rd (N,) with rd (1 + κ1 rd²) = ru for ru (N,) >= 0; NaN where no root exists before the fold.

    Newton from rd = ru: for κ1 > 0 the cubic is convex on rd > 0 and the iterates fall
    monotonically onto the root; for κ1 < 0 it is concave and they rise monotonically, as long
    as they stay left of the fold at rd = 1/√(−3κ1), so the smallest positive root is found.
    """
    ru = np.asarray(ru, dtype=float)
    if kappa1 == 0.0:
        return ru.copy()
    rd = ru.copy()
    bad = np.zeros(ru.shape, dtype=bool)
    if kappa1 < 0:
        bad = ru > 2.0 / (3.0 * np.sqrt(-3.0 * kappa1))
    for _ in range(_NEWTON_ITERATIONS):
        g = rd + kappa1 * rd**3 - ru
        dg = 1.0 + 3.0 * kappa1 * rd**2
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(bad, 0.0, g / dg)
        rd = rd - step
        if np.all(np.abs(step) <= 1e-16 * np.maximum(rd, 1e-300)):
            break
    rd = np.where(bad, np.nan, rd)
    return rd


def sensor_constants(model: str, width: int, dx: float, dy: float, ncx: float | None,
                     nfx: float | None) -> tuple[float, float, float, float]:
    """Tsai's sensor constants ``(dx, dy, ncx, nfx)`` checked, ``ncx`` and ``nfx`` defaulting to
    the image ``width`` (pixels); a constant that is not a positive number raises
    ModelInputError naming ``model``. The effective pitch is ``dx · ncx / nfx`` by ``dy``."""
    ncx = float(width if ncx is None else ncx)
    nfx = float(width if nfx is None else nfx)
    for key, v in (("dx", dx), ("dy", dy), ("ncx", ncx), ("nfx", nfx)):
        if not np.isfinite(v) or v <= 0:
            raise ModelInputError(f"{model} sensor constant {key} must be a positive number, got {v}")
    return float(dx), float(dy), ncx, nfx


def check_options(model: str, options: dict[str, Any], allowed: tuple[str, ...]) -> None:
    """Raise ModelInputError when ``options`` names one that ``model`` does not take."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ModelInputError(f"{model} has no option(s) {unknown}; it takes {' '.join(allowed)}")


def perspective(f: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The undistorted sensor-plane point ``f (xc, yc) / zc`` (N, 2), 1/zc (N,) (NaN for points
    with zc <= 0) and its Jacobian d(f xc/zc, f yc/zc) / d(xc, yc, zc) (N, 2, 3), for points
    ``p`` (N, 3) of the camera frame (eqs. 10.29–10.30)."""
    z = p[:, 2]
    front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = np.where(front, 1.0 / np.where(front, z, 1.0), np.nan)
    xu = f * p[:, :2] * iz[:, None]
    d = np.zeros((p.shape[0], 2, 3))
    d[:, 0, 0] = f * iz
    d[:, 1, 1] = f * iz
    d[:, 0, 2] = -xu[:, 0] * iz
    d[:, 1, 2] = -xu[:, 1] * iz
    return xu, iz, d


@dataclass(frozen=True)
class PinholeConversion:
    """An equivalent OpenCV pinhole model and how far it is from the Tsai model.

    ``max_diff_px`` is the largest distance (pixels) between the two models' projections of the
    same rays over a grid covering the whole image; ``rms_diff_px`` its RMS over the grid.
    """

    model: CameraModel
    max_diff_px: float
    rms_diff_px: float


@register_model
class TsaiModel(CameraModel):
    """Tsai's model: ``f kappa1 sx cx cy`` with sensor options ``dx dy ncx nfx`` (see the module)."""

    name = "tsai"

    def __init__(
        self,
        image_size: tuple[int, int],
        params: np.ndarray,
        *,
        dx: float = 1.0,
        dy: float = 1.0,
        ncx: float | None = None,
        nfx: float | None = None,
    ) -> None:
        super().__init__(image_size, params)
        self.dx, self.dy, self.ncx, self.nfx = sensor_constants("tsai", self.image_size[0], dx, dy, ncx, nfx)
        if self._params[0] <= 0:
            raise ModelInputError(f"tsai focal length f must be positive (sensor unit), got {self._params[0]}")
        if self._params[2] <= 0:
            raise ModelInputError(f"tsai horizontal scale sx must be positive, got {self._params[2]}")
        self.dpx = self.dx * self.ncx / self.nfx
        self.dpy = self.dy

    # --- parameters -------------------------------------------------------------------
    @property
    def param_names(self) -> tuple[str, ...]:
        return _NAMES

    def _replace(self, params: np.ndarray) -> TsaiModel:
        return TsaiModel(self.image_size, params, **self.options())

    options_key = "sensor"

    def options(self) -> dict[str, Any]:
        return {"dx": self.dx, "dy": self.dy, "ncx": self.ncx, "nfx": self.nfx}

    def equivalents(self) -> dict[str, dict[str, float]]:
        """The pinhole focal lengths in pixels: ``fx = f / dpx``, ``fy = f / dy``."""
        f = self.param("f")
        return {"pinhole": {"fx": f * self.param("sx") / self.dpx, "fy": f / self.dy}}

    @classmethod
    def from_values(cls, image_size: tuple[int, int], values: dict[str, float], **options: Any) -> TsaiModel:
        """Build from ``{f, kappa1, sx, cx, cy}`` and the sensor options ``dx dy ncx nfx``."""
        check_options("tsai", options, _OPTIONS)
        return cls(image_size, exact_values("tsai", _NAMES, values, extra="unexpected"), **options)

    @classmethod
    def example(cls) -> TsaiModel:
        """Willson's Photometrics Star I camera with his generator's f and κ1 (sensor unit mm)."""
        return cls(
            (576, 384), np.array([70.0, -6.0e-4, 1.0, 262.0, 212.0]), dx=0.023, dy=0.023, ncx=576, nfx=576
        )

    def K(self) -> np.ndarray:
        """The linear part: fx = f sx / dpx, fy = f / dpy (pixels)."""
        f, _, sx, cx, cy = self._params
        return np.array([[f * sx / self.dpx, 0.0, cx], [0.0, f / self.dpy, cy], [0.0, 0.0, 1.0]])

    # --- sensor plane <-> pixels --------------------------------------------------------
    def pixels_to_sensor(self, q: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> distorted sensor coordinates (Xd, Yd) (N, 2), y down, sensor unit."""
        q = as_points(q, 2, "q")
        _, _, sx, cx, cy = self._params
        return np.stack([(q[:, 0] - cx) * self.dpx / sx, (q[:, 1] - cy) * self.dpy], axis=1)

    def sensor_to_pixels(self, xd: np.ndarray) -> np.ndarray:
        """Distorted sensor coordinates (N, 2) -> pixels (N, 2)."""
        _, _, sx, cx, cy = self._params
        return np.stack([sx * xd[:, 0] / self.dpx + cx, xd[:, 1] / self.dpy + cy], axis=1)

    # --- geometry ---------------------------------------------------------------------
    def _distorted(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Undistorted (N, 2), distorted (N, 2) sensor coordinates and 1/zc (N,) (NaN behind)."""
        f, k1 = self._params[0], self._params[1]
        xu, iz, _ = perspective(f, p)
        ru = np.hypot(xu[:, 0], xu[:, 1])
        rd = solve_distorted_radius(np.where(np.isfinite(ru), ru, 0.0), k1)
        rd = np.where(np.isfinite(ru), rd, np.nan)
        # xd = xu / (1 + κ1 rd²): exact also at ru = 0
        xd = xu / (1.0 + k1 * rd * rd)[:, None]
        return xu, xd, iz

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Points (N, 3) in the camera frame -> pixels (N, 2); NaN behind or beyond the fold."""
        p = as_points(p_cam, 3, "p_cam")
        _, xd, _ = self._distorted(p)
        return self.sensor_to_pixels(xd)

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, 5) in ``f kappa1 sx cx cy`` order.

        The distorted coordinates are implicit in F(xd) = xd (1 + κ1 |xd|²) − xu = 0, so
        d xd = M⁻¹ (d xu − |xd|² xd dκ1) with M = a I + 2 κ1 xd xdᵀ, a = 1 + κ1 |xd|²,
        M⁻¹ = (I − 2 κ1 xd xdᵀ / (a + 2 κ1 |xd|²)) / a.
        """
        p = as_points(p_cam, 3, "p_cam")
        n = p.shape[0]
        f, k1, sx, _, _ = self._params
        xu, xd, iz = self._distorted(p)
        q = self.sensor_to_pixels(xd)
        rd2 = np.sum(xd * xd, axis=1)
        a = 1.0 + k1 * rd2
        outer = xd[:, :, None] * xd[:, None, :]
        Minv = (np.eye(2)[None] - (2.0 * k1 / (a + 2.0 * k1 * rd2))[:, None, None] * outer) / a[:, None, None]
        dxu_dp = perspective(f, p)[2]
        S = np.array([sx / self.dpx, 1.0 / self.dpy])  # dq / dxd, diagonal
        dq_dp = S[None, :, None] * (Minv @ dxu_dp)
        dq_dk = np.zeros((n, 2, 5))
        dxd_df = Minv @ (xu / f)[:, :, None]
        dxd_dk1 = -Minv @ (rd2[:, None] * xd)[:, :, None]
        dq_dk[:, :, 0] = S * dxd_df[:, :, 0]
        dq_dk[:, :, 1] = S * dxd_dk1[:, :, 0]
        dq_dk[:, 0, 2] = xd[:, 0] / self.dpx
        dq_dk[:, 0, 3] = 1.0
        dq_dk[:, 1, 4] = 1.0
        dq_dk[~np.isfinite(q).all(axis=1)] = np.nan
        return q, dq_dp, dq_dk

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> zero origins (N, 3) and unit directions (N, 3), closed form (eq. 10.31–10.32)."""
        xd = self.pixels_to_sensor(q)
        f, k1 = self._params[0], self._params[1]
        xu = xd * (1.0 + k1 * np.sum(xd * xd, axis=1))[:, None]
        d = np.concatenate([xu / f, np.ones((xd.shape[0], 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.zeros_like(d), d

    # --- export -----------------------------------------------------------------------
    def to_pinhole(self, radial_terms: int = 3, grid: int = 41) -> PinholeConversion:
        """The OpenCV pinhole model closest to this one, and its largest projection difference (px).

        fx = f sx / dpx, fy = f / dpy, cx, cy carry over exactly. Tsai's radial model maps
        distorted to undistorted coordinates while OpenCV's maps undistorted to distorted, so
        k1..k{radial_terms} are fitted by linear least squares, xd = xu (1 + k1 r² + k2 r⁴ + …)
        in normalised coordinates, on the rays of a ``grid`` x ``grid`` pixel lattice over the
        whole image; the difference is then measured by projecting those rays with both models.
        """
        from .pinhole import PinholeOpenCV

        if radial_terms not in (1, 2, 3):
            raise ModelInputError(f"radial_terms must be 1, 2 or 3, got {radial_terms}")
        w, h = self.image_size
        uu, vv = np.meshgrid(np.linspace(0.0, w - 1.0, grid), np.linspace(0.0, h - 1.0, grid))
        q = np.stack([uu.ravel(), vv.ravel()], axis=1)
        _, d = self.unproject(q)
        K = self.K()
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        xn = d[:, :2] / d[:, 2:3]
        xdn = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], axis=1)
        r2 = np.sum(xn * xn, axis=1)
        cols = [(xn * (r2**k)[:, None]).reshape(-1) for k in range(1, radial_terms + 1)]
        A = np.stack(cols, axis=1)
        b = (xdn - xn).reshape(-1)
        k = np.linalg.lstsq(A, b, rcond=None)[0]
        terms = ("k1", "k2", "k3")[:radial_terms]
        pin = PinholeOpenCV(self.image_size, np.r_[fx, fy, cx, cy, k], distortion=terms)
        diff = np.linalg.norm(pin.project(d) - q, axis=1)
        return PinholeConversion(pin, float(np.max(diff)), float(np.sqrt(np.mean(diff**2))))
