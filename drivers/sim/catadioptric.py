"""Simulated catadioptric cameras as ray providers: central hyperbolic, non-central spherical.

A ray provider has ``name``, ``image_size``, ``central`` and ``unproject(q (N, 2)) ->
(origins (N, 3), unit directions (N, 3))`` in the camera frame (NaN where no ray), which is
all ``drivers/sim/render.py`` (``RayTable.for_model(..., method="unproject")``) and
``drivers/sim/generic_scenes.py`` need. Both mirrors are modelled exactly:

- :class:`HyperbolicCatadioptric`: a perspective camera at the far focus of a hyperboloidal
  mirror is central, with its viewpoint at the near focus (Baker & Nayar 1998). Its
  pixel-to-ray map is the unified sphere model (Geyer & Daniilidis 2000): with
  m = (q - c) / γ and r² = |m|², the unit ray is
  η (m_x, m_y, 1) - (0, 0, ξ),  η = (ξ + √(1 + (1 - ξ²) r²)) / (1 + r²)              (U1)
  for the mirror parameter 0 < ξ < 1.
- :class:`SphericalMirrorCamera`: a pinhole at the origin looking along +z at a mirror
  sphere (radius ρ, centre at distance D on the axis). The pixel's ray meets the sphere at
  S; the projection ray leaves S along the reflection v - 2 (v·n) n of the pixel's direction
  v about the normal n. Non-central and axial: every ray meets the z axis (seed 002 §3.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigcal.calib.models.base import as_points


@dataclass(frozen=True)
class HyperbolicCatadioptric:
    """Central catadioptric camera of eq. (U1): ξ, generalised focal length γ (px), centre
    (cx, cy) px; rays beyond ``max_angle_rad`` from the axis (the mirror's rim) and within
    ``min_angle_rad`` of the backward axis (the camera's own image) give no ray."""

    image_size: tuple[int, int] = (480, 480)
    xi: float = 0.8
    gamma: float = 62.0
    cx: float = 239.5
    cy: float = 239.5
    max_angle_rad: float = np.radians(125.0)
    name: str = "hyperbolic-catadioptric"
    central: bool = True

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = as_points(q, 2, "pixels")
        m = (q - [self.cx, self.cy]) / self.gamma
        r2 = np.sum(m * m, axis=1)
        eta = (self.xi + np.sqrt(1.0 + (1.0 - self.xi**2) * r2)) / (1.0 + r2)
        d = np.column_stack([eta * m[:, 0], eta * m[:, 1], eta - self.xi])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d[np.arccos(np.clip(d[:, 2], -1, 1)) > self.max_angle_rad] = np.nan
        return np.zeros_like(d), d

    def project(self, p: np.ndarray) -> np.ndarray:
        """Points (N, 3) -> pixels (N, 2) (the inverse of (U1)); NaN outside the field."""
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        s = p / np.linalg.norm(p, axis=1, keepdims=True)
        q = self.gamma * s[:, :2] / (s[:, 2:3] + self.xi) + [self.cx, self.cy]
        q[np.arccos(np.clip(s[:, 2], -1, 1)) > self.max_angle_rad] = np.nan
        return q


@dataclass(frozen=True)
class SphericalMirrorCamera:
    """A pinhole (focal ``f`` px, centre (cx, cy)) at the origin facing a mirror sphere of radius
    ``radius_m`` centred at (0, 0, ``distance_m``). Pixels whose ray misses the sphere, or whose
    reflected ray leaves within ``min_back_angle_rad`` of the backward axis (towards the camera
    itself), give no ray."""

    image_size: tuple[int, int] = (480, 480)
    f: float = 900.0
    cx: float = 239.5
    cy: float = 239.5
    radius_m: float = 0.03
    distance_m: float = 0.12
    min_back_angle_rad: float = np.radians(20.0)
    name: str = "spherical-mirror"
    central: bool = False
    #: its image is the mirror image of the scene (what a calibration keeps right-handed is reflected)
    mirrored: bool = True

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = as_points(q, 2, "pixels")
        v = np.column_stack([(q[:, 0] - self.cx) / self.f, (q[:, 1] - self.cy) / self.f, np.ones(q.shape[0])])
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        c = np.array([0.0, 0.0, self.distance_m])
        # |λ v - c|² = ρ²: λ² - 2 λ (v·c) + |c|² - ρ² = 0, nearest root
        b = v @ c
        disc = b * b - (c @ c - self.radius_m**2)
        with np.errstate(invalid="ignore"):
            lam = b - np.sqrt(disc)
        S = lam[:, None] * v
        n = (S - c) / self.radius_m
        r = v - 2.0 * np.einsum("ij,ij->i", v, n)[:, None] * n
        bad = ~(disc > 0) | (np.arccos(np.clip(-r[:, 2], -1, 1)) < self.min_back_angle_rad)
        S[bad] = np.nan
        r[bad] = np.nan
        return S, r / np.linalg.norm(r, axis=1, keepdims=True)

    def rim_radius_px(self) -> float:
        """Radius (px) of the mirror's image about (cx, cy): where the pixel's ray grazes the sphere."""
        return float(self.f * np.tan(np.arcsin(self.radius_m / self.distance_m)))

    def radial_compression(self, q: np.ndarray, step_px: float = 0.5) -> np.ndarray:
        """How much more the mirror squeezes the view across its rim than along it, at pixels
        ``q`` (N, 2): the angle the ray turns per pixel radially (away from (cx, cy)) over the
        angle it turns per pixel tangentially (N,); NaN where a pixel has no ray. 1 near the
        centre of the mirror's image, 2 at 0.77 of its rim radius, 3.5 at 0.9, 18 at 0.99: a board seen
        near the rim is a sliver, its squares (and a marker's bits) compressed radially by
        this factor."""
        from .generic_scenes import radial_over_tangential

        return radial_over_tangential(self, as_points(q, 2, "pixels"), (self.cx, self.cy), step_px)
