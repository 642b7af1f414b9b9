"""Projection uncertainty from the bundle's covariance, against Monte Carlo calibrations."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.compare import PixelGrid, coverage_mask, projection_difference
from rigcal.calib.errors import InputError
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.uncertainty import calibration_uncertainty, camera_covariance
from rigcal.calib.validate import observed_pixels
from rigcal.testing.synthetic_sweeps import PINHOLE, synthetic_sweep

OPTIONS = CalibrationOptions(model=PINHOLE[0], model_options=PINHOLE[1])
STEP = 40.0


def test_predicted_uncertainty_matches_the_scatter_of_repeated_calibrations():
    """20 calibrations of cam0 from the same sweep with fresh 0.1 px noise: the RMS difference
    of each to the true camera (after the implied rotation, over the calibrated area) agrees
    with sqrt(trace Σ_q) predicted from one calibration's covariance, node by node on average."""
    world, _, _, _ = synthetic_sweep(noise_px=0.1, seed=0)
    truth = world.cameras["cam0"][0]
    sq = None
    predicted = None
    for trial in range(20):
        _, dets, sizes, _ = synthetic_sweep(noise_px=0.1, seed=100 + trial, step_deg=10.0)
        cal = calibrate_rig({"cam0": dets["cam0"]}, {"cam0": sizes["cam0"]}, OPTIONS)
        grid = PixelGrid.over(truth.image_size, STEP)
        region = coverage_mask(observed_pixels(dets["cam0"]), grid)
        d = projection_difference(truth, cal.cameras["cam0"].model, grid_step_px=STEP, region=region)
        sq = d.diff_px**2 if sq is None else sq + d.diff_px**2
        if predicted is None:
            predicted = calibration_uncertainty(cal, "cam0", grid_step_px=STEP, region=region)
    observed = np.sqrt(sq / 20)[region]
    pred = predicted.rms_px[region]
    ratio = np.mean(observed) / np.mean(pred)
    assert 0.75 < ratio < 1.33, (ratio, np.mean(observed), np.mean(pred))
    # and where it is larger: the prediction follows the observed pattern over the area
    assert np.corrcoef(observed, pred)[0, 1] > 0.6
    assert np.all(predicted.sigma_px[region] <= predicted.rms_px[region] + 1e-12)


@pytest.fixture(scope="module")
def stereo_cal():
    _, dets, sizes, _ = synthetic_sweep(noise_px=0.1, seed=7, step_deg=10.0)
    return calibrate_rig(dets, sizes, OPTIONS)


def test_rig_mode_grows_as_the_point_comes_closer_and_tends_to_the_rotation_only_figure(stereo_cal):
    near = calibration_uncertainty(stereo_cal, "cam1", mode="rig", distance_m=0.3, grid_step_px=STEP)
    far = calibration_uncertainty(stereo_cal, "cam1", mode="rig", distance_m=1e6, grid_step_px=STEP)
    cov = camera_covariance(stereo_cal, "cam1")
    assert cov.names[-6:] == ["rig/rx", "rig/ry", "rig/rz", "rig/tx", "rig/ty", "rig/tz"]
    # the translation's σ (tenths of a mm) divided by 0.3 m adds to every pixel
    # (in the focus circle: outside the calibrated area the distortion terms extrapolate wildly)
    n, f = near.stats()["median_px"], far.stats()["median_px"]
    added = np.sqrt(n**2 - f**2) if n > f else 0.0
    sx, sy = np.sqrt(np.diag(cov.matrix))[-3:-1]
    expected = stereo_cal.cameras["cam1"].model.param("fx") * np.hypot(sx, sy) / 0.3
    assert 0.3 * expected < added < 3.0 * expected, (n, f, added, expected)
    # cam0 is the rig frame: no rig terms, the same figure at any distance
    a = calibration_uncertainty(stereo_cal, "cam0", mode="rig", distance_m=0.3, grid_step_px=STEP)
    b = calibration_uncertainty(stereo_cal, "cam0", mode="rig", distance_m=3.0, grid_step_px=STEP)
    np.testing.assert_allclose(a.sigma_px, b.sigma_px, rtol=1e-6)
    # compensating the rotation removes most of cam0's principal-point uncertainty
    c = calibration_uncertainty(stereo_cal, "cam0", mode="camera", grid_step_px=STEP)
    assert c.stats()["median_px"] < 0.5 * a.stats()["median_px"], (c.stats(), a.stats())


def test_refusals(stereo_cal):
    with pytest.raises(InputError, match="no camera 'cam9'"):
        calibration_uncertainty(stereo_cal, "cam9")
    with pytest.raises(InputError, match="mode must be"):
        calibration_uncertainty(stereo_cal, "cam0", mode="pixel")
    with pytest.raises(InputError, match="finite distance_m"):
        calibration_uncertainty(stereo_cal, "cam0", mode="rig", distance_m=None)
    from dataclasses import replace

    bare = replace(stereo_cal, extra={})
    with pytest.raises(InputError, match="carries no parameter covariance"):
        calibration_uncertainty(bare, "cam0")


def test_rig_frame_uncertainty_of_the_reference_camera_equals_opencvs_jacobian_propagation(stereo_cal):
    """cam0 is the rig frame: its ``rig`` figure is J Σ Jᵀ with J the intrinsics Jacobian, which
    cv2.projectPoints also returns; both give the same 2×2 covariances."""
    import cv2

    u = calibration_uncertainty(stereo_cal, "cam0", mode="rig", distance_m=2.0, grid_step_px=80.0)
    cov = camera_covariance(stereo_cal, "cam0")
    m = stereo_cal.cameras["cam0"].model
    q = u.grid.points()
    _, d = m.unproject(q)
    ok = np.all(np.isfinite(d), axis=1)
    p = 2.0 * d[ok]
    dist = np.array([m.param(n) for n in ("k1", "k2", "p1", "p2", "k3")])
    _, jac = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), m.K(), dist)
    order = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
    assert cov.names == order
    J = jac[:, 6:15].reshape(-1, 2, 9)
    C = np.einsum("nai,ij,nbj->nab", J, cov.matrix, J)
    ours = u.cov_px.reshape(-1, 2, 2)[ok]
    np.testing.assert_allclose(ours, C, rtol=1e-6, atol=1e-9 * np.abs(C).max())


def test_sigma_at_another_models_rays_is_defined_where_the_model_folds():
    """A five-term model whose k3 folds it inside the image maps no ray to the image corners; at
    the rays a lean calibration of the same camera gives them, its σ is defined there, and at its
    own rays (``rays_from`` the model itself) it is what it always was."""
    from rigcal.calib.models.pinhole import PinholeOpenCV
    from rigcal.calib.uncertainty import ParameterCovariance, projection_uncertainty

    size = (1280, 800)
    base = dict(fx=1050.0, fy=1049.0, cx=642.0, cy=398.0, k1=-0.12, p1=0.0, p2=0.0)
    lean = PinholeOpenCV.from_values(size, base, distortion=["k1", "p1", "p2"])
    rich = PinholeOpenCV.from_values(size, {**base, "k2": 0.10, "k3": -0.67}, distortion=["k1", "k2", "p1", "p2", "k3"])
    names = list(rich.param_names)
    cov = ParameterCovariance(names, np.diag(np.r_[np.full(4, 0.2), np.full(5, 1e-4)] ** 2), {})
    own = projection_uncertainty(rich, cov, grid_step_px=STEP)
    at_lean = projection_uncertainty(rich, cov, grid_step_px=STEP, rays_from=lean)
    same = projection_uncertainty(rich, cov, grid_step_px=STEP, rays_from=rich)
    corners = [(0, 0), (0, -1), (-1, 0), (-1, -1)]
    assert all(np.isnan(own.sigma_px[c]) for c in corners)
    assert all(np.isfinite(at_lean.sigma_px[c]) and at_lean.sigma_px[c] > 0 for c in corners)
    np.testing.assert_array_equal(same.sigma_px, own.sigma_px)
    # in the centre both models give the pixel nearly the same ray, and the same σ
    c = own.sigma_px.shape[0] // 2, own.sigma_px.shape[1] // 2
    assert at_lean.sigma_px[c] == pytest.approx(own.sigma_px[c], rel=0.02)
