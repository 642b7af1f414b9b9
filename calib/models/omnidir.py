"""Mei's unified omnidirectional camera, numerically identical to ``cv2.omnidir.projectPoints``.

C. Mei and P. Rives, "Single View Point Omnidirectional Camera Calibration from Planar Grids",
ICRA 2007, the five steps of its projection model (to the unit sphere, to the frame centred at
(0, 0, ξ), to the normalised plane, distortion, generalised camera matrix), in the
parameterisation of OpenCV's omnidir module: with p = (x, y, z) a point in the camera frame,

    p_s = p / |p|                                          (point on the unit sphere)   (U1)
    m = (x_s, y_s) / (z_s + ξ)                             (centre moved by ξ, to plane) (U2)
    m_d = radtan(m; k1, k2, p1, p2)                        (eqs. D1, D2 of pinhole.py)   (U3)
    u = fx m_d,x + s m_d,y + cx,   v = fy m_d,y + cy       (generalised camera matrix)   (U4)

Back-projection inverts (U4) and (U3) (Newton's method, :func:`~.pinhole.undistort`) and lifts
m onto the sphere in closed form (the inverse of steps 1-3): with r² = |m|²,

    η = (ξ + √(1 + (1 − ξ²) r²)) / (1 + r²),   p_s = (η m_x, η m_y, η − ξ).             (U5)

Valid field of view: (U2) is singular at z_s = −ξ and folds at z_s = −1/ξ (where 1 + ξ z_s = 0,
rays beyond land on pixels of rays inside), so the model is defined for z_s > −w with w = ξ for
ξ ≤ 1 and w = 1/ξ for ξ > 1 (the unified model's valid set, as Usenko et al. 2018 state it), and
for radii where the radial part of (U3) increases, r < r_max (first positive root of
1 + 3 k1 r² + 5 k2 r⁴). Beyond it :meth:`Omnidir.project` returns NaN. For ξ > 0 the field of
view reaches past 90° (z < 0) unless the distortion limit r_max comes first.

Skew: OpenCV's K has a skew ``s``. It is a structural option (``skew=False`` by default: s is
fixed at zero and is no parameter, as in most calibrations); with ``skew=True`` the parameter
``s`` follows ``fy`` and is estimated like the others.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ModelInputError
from .base import CameraModel, as_points, exact_values, register_model
from .pinhole import OPENCV_TERMS, distort, distort_jacobians, undistort

_DISTORTION = ("k1", "k2", "p1", "p2")
_PLAIN = ("xi", "fx", "fy", "cx", "cy") + _DISTORTION
_SKEWED = ("xi", "fx", "fy", "s", "cx", "cy") + _DISTORTION


def radial_limit(k1: float, k2: float) -> float:
    """The smallest r > 0 where r (1 + k1 r² + k2 r⁴) stops increasing, or infinity.

    d/dr = 1 + 3 k1 r² + 5 k2 r⁴ is a quadratic in t = r²; its smallest positive real root
    bounds the range where the radial distortion is invertible.
    """
    a, b = 5.0 * k2, 3.0 * k1
    if a == 0.0:
        return float(np.sqrt(-1.0 / b)) if b < 0 else float("inf")
    disc = b * b - 4.0 * a
    if disc < 0:
        return float("inf")
    roots = [(-b - np.sqrt(disc)) / (2 * a), (-b + np.sqrt(disc)) / (2 * a)]
    pos = [t for t in roots if t > 0]
    return float(np.sqrt(min(pos))) if pos else float("inf")


@register_model
class Omnidir(CameraModel):
    """Unified (Mei) camera of eqs. (U1–U5): ``xi fx fy [s] cx cy`` and ``k1 k2 p1 p2``.

    ``xi`` (ξ ≥ 0) is the distance from the sphere's centre to the projection centre, in sphere
    radii; ``fx fy cx cy`` (and ``s``) are pixels; k1 k2 p1 p2 are OpenCV's radial and
    tangential terms on the plane of (U2). :meth:`project` returns NaN outside the valid field
    of view (module text); :meth:`unproject` returns NaN directions for pixels outside its image.
    """

    name = "omnidir"

    def __init__(self, image_size: tuple[int, int], params: np.ndarray, skew: bool = False) -> None:
        self._skew = bool(skew)
        super().__init__(image_size, params)
        v = dict(zip(self.param_names, self._params))
        if not (v["fx"] > 0 and v["fy"] > 0):
            raise ModelInputError(
                f"omnidir focal lengths must be positive pixels, got fx={v['fx']}, fy={v['fy']}"
            )
        if not v["xi"] >= 0:
            raise ModelInputError(f"omnidir xi must be >= 0 (sphere radii), got {v['xi']}")
        self._xi = float(v["xi"])
        self._lin = np.array([v["fx"], v["fy"], v.get("s", 0.0), v["cx"], v["cy"]])
        self._c = np.zeros(len(OPENCV_TERMS))
        self._c[:4] = [v[n] for n in _DISTORTION]
        #: -z_s bound of the valid field of view: z_s > -w.
        self.w: float = self._xi if self._xi <= 1.0 else 1.0 / self._xi
        #: Largest radius on the plane of (U2) the model represents (radial monotonicity and,
        #: for ξ > 1, the fold at z_s = -1/ξ, where r = 1/√(ξ² − 1)).
        r_fold = 1.0 / np.sqrt(self._xi**2 - 1.0) if self._xi > 1.0 else float("inf")
        self.r_max: float = min(radial_limit(v["k1"], v["k2"]), float(r_fold))
        #: Largest angle from the optical axis (radians) inside the valid field of view.
        self.theta_max: float = self._theta_of_radius(self.r_max)

    def _theta_of_radius(self, r: float) -> float:
        """The angle from the axis whose ray reaches radius r on the plane of (U2), with (U5)."""
        if not np.isfinite(r):
            return float(np.arccos(-self.w))
        eta = (self._xi + np.sqrt(max(1.0 + (1.0 - self._xi**2) * r * r, 0.0))) / (1.0 + r * r)
        return float(np.arctan2(eta * r, eta - self._xi))

    # --- parameters -------------------------------------------------------------------
    @property
    def param_names(self) -> tuple[str, ...]:
        return _SKEWED if self._skew else _PLAIN

    @property
    def distortion_names(self) -> tuple[str, ...]:
        return _DISTORTION

    def _replace(self, params: np.ndarray) -> Omnidir:
        return Omnidir(self.image_size, params, self._skew)

    def options(self) -> dict[str, Any]:
        return {"skew": self._skew}

    @classmethod
    def from_values(
        cls, image_size: tuple[int, int], values: dict[str, float], skew: bool | None = None, **options: Any
    ) -> Omnidir:
        """Build from ``xi fx fy [s] cx cy k1 k2 p1 p2`` by name; ``skew`` defaults to whether ``s`` is given."""
        if options:
            raise ModelInputError(f"omnidir has no option(s) {sorted(options)}; it takes 'skew'")
        if skew is None:
            skew = "s" in values
        names = _SKEWED if skew else _PLAIN
        return cls(image_size, exact_values(f"omnidir (skew={bool(skew)})", names, values), bool(skew))

    @classmethod
    def from_opencv(
        cls, image_size: tuple[int, int], K: np.ndarray, xi: float, D: np.ndarray, skew: bool | None = None
    ) -> Omnidir:
        """From cv2.omnidir's camera matrix K (3, 3), ξ and D = (k1, k2, p1, p2).

        ``skew`` defaults to whether K[0, 1] is non-zero; ``skew=False`` refuses a skewed K.
        """
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ModelInputError(f"camera matrix K must be a finite 3x3 array, got shape {K.shape}")
        if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise ModelInputError(f"camera matrix K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
        if skew is None:
            skew = K[0, 1] != 0
        if not skew and K[0, 1] != 0:
            raise ModelInputError(f"K has skew s = {K[0, 1]}; build the model with skew=True to keep it")
        D = np.asarray(D, dtype=float).reshape(-1)
        if D.shape[0] != 4:
            raise ModelInputError(f"cv2.omnidir distortion D has 4 coefficients k1 k2 p1 p2, got {D.shape[0]}")
        values = {"xi": float(xi), "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
        if skew:
            values["s"] = K[0, 1]
        values |= dict(zip(_DISTORTION, D))
        return cls.from_values(image_size, values, skew=bool(skew))

    @classmethod
    def example(cls) -> Omnidir:
        """A 1024x1024 fisheye (ξ = 1.3) whose image corners see about 100° off axis."""
        return cls(
            (1024, 1024),
            np.array([1.3, 861.2, 859.4, 511.6, 512.9, -0.052, 0.0097, 2.1e-4, -1.4e-4]),
        )

    def K(self) -> np.ndarray:
        """cv2.omnidir's camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]."""
        fx, fy, s, cx, cy = self._lin
        return np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def xi(self) -> float:
        """ξ, as cv2.omnidir takes it."""
        return self._xi

    def dist_coeffs(self) -> np.ndarray:
        """cv2.omnidir's D = (k1, k2, p1, p2), shape (4,)."""
        return self._c[:4].copy()

    # --- geometry ---------------------------------------------------------------------
    def _plane(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Eqs. (U1, U2): m (N, 2) (NaN outside the field of view), |p| (N,), z_s + ξ (N,), valid (N,)."""
        norm = np.linalg.norm(p, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ps = p / norm[:, None]
            den = ps[:, 2] + self._xi
            m = ps[:, :2] / den[:, None]
            r = np.hypot(m[:, 0], m[:, 1])
            valid = (norm > 0) & (ps[:, 2] > -self.w) & (den > 0) & (r < self.r_max)
        m[~valid] = np.nan
        return m, norm, den, valid

    def _pixels(self, md: np.ndarray) -> np.ndarray:
        fx, fy, s, cx, cy = self._lin
        return np.stack([fx * md[:, 0] + s * md[:, 1] + cx, fy * md[:, 1] + cy], axis=1)

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Eqs. (U1–U4): points (N, 3), metres -> pixels (N, 2); NaN outside the field of view."""
        p = as_points(p_cam, 3, "p_cam")
        m, _, _, _ = self._plane(p)
        return self._pixels(distort(m, self._c))

    def project_jacobians(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, P); NaN rows outside the field of view.

        With D = z + ξ|p| (so m = (x, y)/D): dm/dp = (e_xy − m ∇D)/D, ∇D = e_z + ξ p/|p|, and
        dm/dξ = −m |p|/D; then the radtan Jacobians of (U3) and the matrix of (U4).
        """
        p = as_points(p_cam, 3, "p_cam")
        n = p.shape[0]
        m, norm, _, valid = self._plane(p)
        md, Jd, Jc = distort_jacobians(m, self._c)
        fx, fy, s, cx, cy = self._lin
        q = self._pixels(distort(m, self._c))  # as in project(), to the last bit
        with np.errstate(divide="ignore", invalid="ignore"):
            D = p[:, 2] + self._xi * norm
            grad_D = self._xi * p / norm[:, None]
            grad_D[:, 2] += 1.0
            dm_dp = (np.eye(3)[None, :2, :] - m[:, :, None] * grad_D[:, None, :]) / D[:, None, None]
            dm_dxi = -m * (norm / D)[:, None]
        A = np.array([[fx, s], [0.0, fy]])
        dq_dm = A[None] @ Jd  # (N, 2, 2)
        dq_dp = dq_dm @ dm_dp

        names = self.param_names
        dq_dk = np.zeros((n, 2, len(names)))
        dq_dk[:, :, names.index("xi")] = np.einsum("nij,nj->ni", dq_dm, dm_dxi)
        dq_dk[:, 0, names.index("fx")] = md[:, 0]
        dq_dk[:, 1, names.index("fy")] = md[:, 1]
        if self._skew:
            dq_dk[:, 0, names.index("s")] = md[:, 1]
        dq_dk[:, 0, names.index("cx")] = 1.0
        dq_dk[:, 1, names.index("cy")] = 1.0
        dq_dk[:, :, names.index("k1"):] = A[None] @ Jc[:, :, :4]
        dq_dp[~valid] = np.nan
        dq_dk[~valid] = np.nan
        return q, dq_dp, dq_dk

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> zero origins (N, 3), unit directions (N, 3); z < 0 past 90°.

        Inverts (U4), then (U3) by Newton's method to a residual of 1e-12 on the plane, then
        lifts with (U5). Directions are NaN for pixels outside the image of the field of view.
        """
        q = as_points(q, 2, "q")
        fx, fy, s, cx, cy = self._lin
        yd = (q[:, 1] - cy) / fy
        xd = (q[:, 0] - cx - s * yd) / fx
        m, ok = undistort(np.stack([xd, yd], axis=1), self._c)
        xi = self._xi
        with np.errstate(invalid="ignore"):
            r2 = m[:, 0] ** 2 + m[:, 1] ** 2
            eta = (xi + np.sqrt(1.0 + (1.0 - xi * xi) * r2)) / (1.0 + r2)
            d = np.stack([eta * m[:, 0], eta * m[:, 1], eta - xi], axis=1)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            ok &= (np.sqrt(r2) < self.r_max) & (d[:, 2] > -self.w)
        d[~ok] = np.nan
        return np.zeros((q.shape[0], 3)), d
