"""Dense matching from detected corners (§4), the --method entries, and turntable validation
by circle fits (§5, Table 4)."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.detect import Detection
from rigcal.calib.generic.calibrate import calibrate_central, relax_to_noncentral
from rigcal.calib.generic.dense import dense_matches
from rigcal.calib.generic.matches import Lattice
from rigcal.calib.generic.validation import turntable_circles
from rigcal.calib.geometry import rotation_about_axis
from rigcal.calib.trace import NULL_TRACE
from rigcal.drivers.sim.generic_cameras import equidistant_fisheye
from rigcal.drivers.sim.generic_scenes import exact_matches, turntable_scene

SQUARE = 0.03
CORNERS = np.array([(i * SQUARE, j * SQUARE, 0.0) for j in range(11) for i in range(15)])


def _truth_on_plane(cam, q, R, t):
    o, d = cam.unproject(q)
    og, dg = (o - t) @ R, d @ R
    lam = -og[:, 2] / dg[:, 2]
    return og[:, :2] + lam[:, None] * dg[:, :2]


def test_dense_matching_by_local_homographies_on_a_fisheye():
    cam = equidistant_fisheye()
    R = rotation_about_axis(np.array([0.0, 1.0, 0.0]), 0.4) @ rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi)
    t = np.array([-0.2, -0.15, 0.35])
    q = cam.model.project(CORNERS @ R.T + t)
    g = dense_matches("v", q, CORNERS, Lattice.covering(cam.image_size, 8))
    assert g.pixel.size > 100
    err = np.linalg.norm(_truth_on_plane(cam, Lattice.covering(cam.image_size, 8).pixels()[g.pixel], R, t) - g.points,
                         axis=1)
    # interpolated inside cells of four corners: a small fraction of a square even on a fisheye
    assert np.median(err) < 0.01 * SQUARE and err.max() < 0.03 * SQUARE
    # every matched pixel lies inside the detected grid
    assert np.all((g.points >= -1e-12) & (g.points <= CORNERS[:, :2].max(0) + 1e-12))


def test_dense_matching_is_exact_for_a_pinhole():
    from rigcal.calib.models import PinholeOpenCV

    cam = PinholeOpenCV.from_values((640, 480), {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0,
                                                 "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0})
    R = rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi + 0.3)
    t = np.array([-0.2, 0.1, 0.6])
    q = cam.project(CORNERS @ R.T + t)
    lat = Lattice.covering(cam.image_size, 10)
    g = dense_matches("v", q, CORNERS, lat)
    o, d = cam.unproject(lat.pixels()[g.pixel])
    og, dg = (o - t) @ R, d @ R
    p = og[:, :2] + (-og[:, 2] / dg[:, 2])[:, None] * dg[:, :2]
    np.testing.assert_allclose(g.points, p, atol=1e-9)  # a homography is exact for a pinhole


def test_generic_method_from_detections():
    """``rigcal calibrate --method generic-central`` on detections of a chessboard in 4 views."""
    from rigcal.app.methods.registry import MethodInput, run_method
    from rigcal.calib.models import PinholeOpenCV

    cam = PinholeOpenCV.example()
    rng = np.random.default_rng(0)
    dets = {}
    for v in range(4):
        R = rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi + rng.uniform(-0.5, 0.5)) @ rotation_about_axis(
            np.array([0.0, 1.0, 0.0]), rng.uniform(-0.5, 0.5))
        t = np.array([-0.21, -0.15, 0.0]) @ R.T + np.array([0.0, 0.0, 0.45 + 0.05 * v])
        q = cam.project(CORNERS @ R.T + t)
        keep = np.all((q > 0) & (q < np.array(cam.image_size) - 1), axis=1)
        dets[f"{v:03d}"] = Detection(np.flatnonzero(keep), q[keep], CORNERS[keep])
    inp = MethodInput(None, None, {"cam0": dets}, {"cam0": cam.image_size}, NULL_TRACE)  # the spec's defaults
    cal = run_method("generic-central", inp)
    assert cal.method == "generic-central" and cal.cameras["cam0"].model.name == "generic-central"
    g = cal.extra["generic"]
    assert g["images"] == 4 and g["rms_percent"] < 0.01  # interpolation error of the cells only
    assert cal.residuals.rms_px < 0.05


@pytest.fixture(scope="module")
def fisheye_pair(case):
    cam, scene, m = case("fisheye", seed=21, noise_px=0.1)
    c = calibrate_central(m)
    return cam, m, c, relax_to_noncentral(m, c)


P_GRID = np.array([(x, y, 0.0) for x in np.linspace(0, 0.3, 4) for y in np.linspace(0, 0.225, 3)])


def test_turntable_circle_fits_are_exact_without_noise(case):
    cam, scene, m = case("fisheye", seed=22)
    c = calibrate_central(m)
    sc, ang = turntable_scene(cam, 14, 8.0, start_deg=-52)
    tm = exact_matches(cam, m.lattice, sc, min_pixels=0)
    v = turntable_circles(c, tm.grids, ang, P_GRID)
    assert v.rms_percent < 1e-6 and len(v.poses) == 14


@pytest.fixture(scope="module")
def exact_fisheye(case):
    """The central calibration of the same 14 grids without noise: exact rays (1e-7 rad)."""
    return calibrate_central(case("fisheye", seed=21)[2])


def test_table4_fisheye_circle_fits_are_what_the_noise_gives(fisheye_pair, exact_fisheye):
    """Table 4 on the simulated fisheye, bounded by the noise instead of the report's real lens.

    Two noises make the circle fits' error: the turntable images' own (what exact rays give on
    them: ``ref``) and the calibration's (what the calibrated rays give on noise-free turntable
    images: ``cal_only``); independent, they add in quadrature, so the central calibration's
    figure must be sqrt(ref² + cal_only²) within 15 % (seed 21: 0.0692 % against
    sqrt(0.0703² + 0.0117²) = 0.0712 %, 0.97 of it).

    The order: the simulated fisheye is exactly central, and the relaxed non-central calibration
    is worse (0.221 %; 0.190 % on noise-free turntable images, 16 times the central's 0.0117 %):
    each of its lines is fitted to the few noisy points of its pixel and poses new grids less
    well, the overfitting §5 names for the hyperbolic camera ("although the bundle adjustment's
    residual is lower ... predictions ... unreliable"). The report's fisheye, a real lens, was
    slightly non-central, which is why its non-central figure came out lower (0.49 against 0.64).
    """
    cam, m, c, nc = fisheye_pair
    sc, ang = turntable_scene(cam, 14, 8.0, start_deg=-52)
    noisy = exact_matches(cam, m.lattice, sc, noise_px=0.1, rng=np.random.default_rng(3), min_pixels=0)
    clean = exact_matches(cam, m.lattice, sc, min_pixels=0)
    ref = turntable_circles(exact_fisheye, noisy.grids, ang, P_GRID).rms_percent
    cal_only = turntable_circles(c, clean.grids, ang, P_GRID).rms_percent
    vc = turntable_circles(c, noisy.grids, ang, P_GRID).rms_percent
    assert abs(vc / np.hypot(ref, cal_only) - 1) < 0.15
    vn = turntable_circles(nc, noisy.grids, ang, P_GRID).rms_percent
    vn_cal_only = turntable_circles(nc, clean.grids, ang, P_GRID).rms_percent
    assert vc < vn and vn_cal_only > 5 * cal_only
