"""The complete procedure on simulated cameras: exact recovery without noise, Table 3's RMS
at 0.1 px against what that noise leaves after the fit, the relaxed non-central route and the rig."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.generic.calibrate import calibrate_central, calibrate_noncentral, relax_to_noncentral
from rigcal.calib.generic.matches import Observations


def _ray_angle_error(cam, cal, align_rotation):
    """Largest angle (rad) between calibrated and true rays, after the best rotation."""
    o, d = cal.rays_in_camera()
    ok = np.all(np.isfinite(d), axis=1)
    _, dt = cam.unproject(cal.lattice.pixels()[ok])
    R = align_rotation(d[ok], dt)
    return float(np.max(np.arccos(np.clip(np.sum((d[ok] @ R.T) * dt, axis=1), -1, 1))))


@pytest.mark.parametrize("kind", ["pinhole", "fisheye", "hyperbolic"])
def test_noise_free_central_calibration_is_exact(case, align, truth_of, kind):
    cam, scene, m = case(kind, seed=1)
    cal = calibrate_central(m)
    assert cal.rms_percent < 1e-6
    assert cal.n_images >= 5
    truth = truth_of(scene, m, cal)
    for name, T in cal.poses.items():
        np.testing.assert_allclose(T, truth[name], atol=1e-8)
    assert _ray_angle_error(cam, cal, align) < 1e-7
    if kind == "fisheye":  # rays beyond 90 degrees from the axis were calibrated
        _, d = cal.rays_in_camera()
        _, dt = cam.unproject(cal.lattice.pixels())
        assert np.nanmax(np.degrees(np.arccos(np.clip(dt[np.isfinite(d[:, 0]), 2], -1, 1)))) > 95


def _injected(case, kind: str, seed: int) -> dict[tuple[str, int], float]:
    """The squared distance (m²) by which the image noise moved each grid point, by (grid,
    lattice pixel): noisy against exact matches, the error the calibration's residuals are made of."""
    _, _, exact = case(kind, seed=seed)
    _, _, noisy = case(kind, seed=seed, noise_px=0.1)
    ref = {g.name: g for g in exact.grids}
    out = {}
    for g in noisy.grids:
        e = ref[g.name]
        where = {int(p): i for i, p in enumerate(e.pixel)}
        for i, p in enumerate(g.pixel):
            if int(p) in where:
                out[(g.name, int(p))] = float(np.sum((g.points[i] - e.points[where[int(p)]]) ** 2))
    return out


def _expected_rms(m, cal, injected: dict[tuple[str, int], float]) -> float:
    """The bundle's RMS ray-point distance (m) that the injected noise leaves: of the 2 N residual
    components of the observations the bundle fits, K are spent on the parameters (central: 2
    per ray, the centre, 6 per grid but the reference; non-central: 4 per ray seen three times or
    more, on those observations only), so E[SS] = (2N - K) s² with s² the noise per component
    (half the mean injected square over those observations): RMS = sqrt(2 s² (2N - K) / 2N)."""
    names = [g.name for g in m.grids]
    obs = Observations.from_matches(m)
    obs = obs.select(np.isin(obs.grid, [names.index(n) for n in cal.poses]))
    cnt = np.bincount(obs.pixel, minlength=m.lattice.size)
    G = cal.n_images
    if cal.central:
        K = 2 * int(np.sum(cnt > 0)) + 3 + 6 * (G - 1)
    else:
        obs = obs.select(cnt[obs.pixel] >= 3)
        K = 4 * int(np.sum(cnt >= 3)) + 6 * (G - 1)
    N = len(obs)
    d2 = [injected[(names[k], int(p))] for k, p in zip(obs.grid, obs.pixel) if (names[k], int(p)) in injected]
    return float(np.sqrt(np.mean(d2) * (2 * N - K) / (2 * N)))


#: measured RMS over expected: the noise is not the same at every point (it grows with the
#: distance and obliquity of the grid), and least squares absorbs more of the larger errors, so
#: the ratio sits below 1 (0.79-0.90 on these scenes); above 1.05 the estimator leaves error a
#: correct fit would remove, below 0.7 it fits the noise
RATIO_BOUNDS = (0.7, 1.05)


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_rms_at_a_tenth_of_a_pixel_is_what_the_noise_leaves(case, align, kind):
    """Table 3's RMS at 0.1 px of image noise, against what that noise leaves after the fit
    (pinhole 0.0153 %, 0.90 of the expected; fisheye 0.0210 %, 0.79), for the central fit and the
    relaxed non-central one (0.90, 0.82)."""
    cam, scene, m = case(kind, seed=2, noise_px=0.1)
    injected = _injected(case, kind, 2)
    cal = calibrate_central(m)
    lo, hi = RATIO_BOUNDS
    assert lo < cal.rms_m / _expected_rms(m, cal, injected) < hi
    nc = relax_to_noncentral(m, cal)
    assert lo < nc.rms_m / _expected_rms(m, nc, injected) < hi
    assert nc.rms_m < cal.rms_m  # the non-central model contains the central one
    # rays stay close to the truth: well under a pixel's angle
    assert _ray_angle_error(cam, cal, align) < 0.01


def test_spherical_mirror_relaxed_to_noncentral_is_exact_and_central_is_not(case):
    cam, scene, m = case("spherical", seed=1)
    central = calibrate_central(m)
    nc = relax_to_noncentral(m, central)
    assert central.rms_percent > 1e-3  # a central model cannot explain a spherical mirror
    assert nc.rms_percent < 1e-6
    # The grid poses themselves are not checked: the spherical mirror is an axial camera, and
    # the non-central bundle's Jacobian at the true solution has a 6-dimensional null space
    # for it (none for the rig below): collinearity alone does not fix the poses of an axial
    # camera. The mirror also reverses the image, so the right-handed solution kept is the
    # reflection of the physical one.
    assert nc.n_rays > 100 and nc.n_images == central.n_images


def test_spherical_mirror_at_a_tenth_of_a_pixel(case):
    """At 0.1 px the central fit of the spherical mirror leaves what the noise leaves (0.0394 %,
    0.87 of the expected): the mirror's departure from a centre hides in the noise, which is why
    the model selection keeps it central when its non-central rays predict worse
    (test_selection.py). The relaxed non-central fit (0.0232 %) stays below the upper bound; no
    lower bound holds for it: the mirror is axial, and collinearity does not fix an axial
    camera's grid poses (see above), so its bundle absorbs more noise than its parameter count
    says (0.58 of the expected)."""
    _, _, m = case("spherical", seed=2, noise_px=0.1)
    injected = _injected(case, "spherical", 2)
    central = calibrate_central(m)
    nc = relax_to_noncentral(m, central)
    lo, hi = RATIO_BOUNDS
    assert lo < central.rms_m / _expected_rms(m, central, injected) < hi
    assert nc.rms_m / _expected_rms(m, nc, injected) < hi
    assert nc.rms_m < central.rms_m


def test_three_camera_rig_as_one_noncentral_camera(case):
    cam, scene, m = case("multicam", seed=3)
    cal = calibrate_noncentral(m)
    assert cal.rms_percent < 1e-6 and cal.n_images == 3
    # lines through the true centres: every calibrated ray passes within 1e-9 m of one
    o, d = cal.rays_in_camera()
    ok = np.all(np.isfinite(d), axis=1)
    T_cam_rig = cal.T_cam_ref @ np.linalg.inv(scene.T_cam_grid[int(cal.reference[4:])])
    C = cam.centres() @ T_cam_rig[:3, :3].T + T_cam_rig[:3, 3]
    v = C[:, None, :] - o[ok][None]
    dist = np.linalg.norm(v - np.einsum("knj,nj->kn", v, d[ok])[..., None] * d[ok][None], axis=2)
    assert dist.min(axis=0).max() < 1e-9
