"""The spherical mirror's radial compression (``SphericalMirrorCamera.radial_compression``) against
the law of reflection in closed form: a pixel at angle α off the axis meets the sphere at incidence
i, sin i = (D / ρ) sin α; its reflected ray leaves at φ = π + α - 2i from the +z axis, so it turns
dφ/dr = (1 - 2 (D / ρ) cos α / cos i) cos²α / f per pixel across the rim and sin φ / r along it."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.drivers.sim.catadioptric import SphericalMirrorCamera


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.69, 0.77, 0.9])
def test_radial_compression_is_the_law_of_reflection(fraction):
    cam = SphericalMirrorCamera(radius_m=0.05, distance_m=0.1, f=380.0)
    r = fraction * cam.rim_radius_px()
    alpha = np.arctan(r / cam.f)
    k = cam.distance_m / cam.radius_m
    i = np.arcsin(k * np.sin(alpha))
    phi = np.pi + alpha - 2 * i
    radial = abs(1 - 2 * k * np.cos(alpha) / np.cos(i)) * np.cos(alpha) ** 2 / cam.f
    expected = radial / (np.sin(phi) / r)
    q = np.array([[cam.cx + r, cam.cy], [cam.cx, cam.cy - r]])
    # a half-pixel finite difference: within 3 % where the compression grows fastest (0.9)
    np.testing.assert_allclose(cam.radial_compression(q), expected, rtol=0.03)


def test_rim_radius_is_where_rays_stop():
    cam = SphericalMirrorCamera(radius_m=0.05, distance_m=0.1, f=380.0)
    R = cam.rim_radius_px()
    _, d = cam.unproject(np.array([[cam.cx + R - 0.5, cam.cy], [cam.cx + R + 0.5, cam.cy]]))
    assert np.all(np.isfinite(d[0])) and not np.any(np.isfinite(d[1]))
