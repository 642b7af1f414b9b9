"""The nonlinear method (Jain, Kasturi & Schunck 1995, §10.4) stores its own camera model,
``jks-nonlinear``, with the σ of its fit: on synthetic truth of that model, through
calibration.yaml, from both starts, and where the polynomial folds."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.geometry import make_T, rotation_from_rvec
from rigcal.calib.io.calibration_yaml import calibration_to_dict, read_calibration, write_calibration
from rigcal.calib.models.jks_nonlinear import JKSNonlinear
from rigcal.calib.point_methods import calibrate_points, model_coverage
from rigcal.calib.tsai import Sensor

IMAGE = (640, 480)
#: 10 µm pixels (mm), the nominal centre the middle of the array (eqs. 10.1–10.2)
SENSOR = Sensor(dx=0.01, dy=0.01)
NOISE_PX = 0.1


def truth() -> JKSNonlinear:
    """f = 8 mm, a principal point 0.6 px / 0.4 px off the nominal centre, κ1..κ3 of a barrel lens
    (6 px at the corners), sx = 1.004."""
    return JKSNonlinear(IMAGE, np.array([8.0, 0.006, -0.004, 3.0e-3, -2.0e-5, 1.0e-6, 1.004]), dx=0.01, dy=0.01)


def board() -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(11) * 0.02, np.arange(8) * 0.02)
    return np.stack([gx.ravel() - 0.1, gy.ravel() - 0.07, np.zeros(gx.size)], axis=1)


#: four views tilted 10–22° with the board's axes near the camera's: both Tsai's method (which
#: needs a tilt) and the text's initial conditions (camera roughly normal to the board) hold
POSES = (([0.3, -0.1, 0.03], [0.01, 0.0, 0.45]), ([-0.25, 0.28, -0.04], [-0.02, 0.01, 0.5]),
         ([0.1, 0.32, 0.02], [0.0, -0.015, 0.42]), ([-0.3, -0.2, 0.05], [0.015, 0.01, 0.48]))


def views(model: JKSNonlinear, noise_px: float, seed: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    p = board()
    out = []
    for rv, t in POSES:
        T = make_T(rotation_from_rvec(rv), np.array(t))
        q = model.project(p @ T[:3, :3].T + T[:3, 3])
        out.append((p, q + rng.normal(0.0, noise_px, q.shape) if noise_px else q))
    return out


@pytest.fixture(scope="module")
def noisy():
    return calibrate_points("nonlinear", views(truth(), NOISE_PX), IMAGE, SENSOR)


def test_noise_free_views_of_the_model_give_back_the_model():
    cal = calibrate_points("nonlinear", views(truth(), 0.0), IMAGE, SENSOR)
    m = cal.cameras["cam0"].model
    assert isinstance(m, JKSNonlinear) and cal.method == "nonlinear"
    # the method's residuals (eqs. 10.56–10.57) and the model's projection are the same camera
    assert cal.residuals.rms_px < 1e-7 and cal.extra["corrected_plane_rms_px"] < 1e-7
    np.testing.assert_allclose(m.params, truth().params, rtol=1e-6, atol=1e-9)
    assert m.options() == truth().options()


def test_the_stored_model_is_the_truth_within_its_own_sigma(noisy):
    cam = noisy.cameras["cam0"]
    assert set(cam.sigma) == set(truth().param_names)  # every parameter is free with several views
    for name, s in cam.sigma.items():
        # σ from the fit's covariance s² (JᵀJ)⁻¹; 4σ: a false alarm on one of 7 parameters < 0.05 %
        assert abs(cam.model.param(name) - truth().param(name)) < 4.0 * s, (name, cam.model.param(name), s)
    # the noise: the RMS of the 2-D residual is √2 σ √((704 − 31) / 704) = 0.98 √2 σ (704 coordinates,
    # 31 parameters), with a spread of 1/√(2·704) = 2.7 %: 8 % is three spreads
    assert abs(noisy.residuals.rms_px / (np.sqrt(2) * NOISE_PX) - 1) < 0.08
    cov = noisy.extra["covariance"]
    assert cov["names"] == [f"cam0/{n}" for n in noisy.extra["free"]]
    np.testing.assert_allclose(np.sqrt(np.diag(cov["matrix"])), [cam.sigma[n] for n in noisy.extra["free"]],
                               rtol=1e-12)


def test_calibration_yaml_holds_the_model_and_its_sigma(noisy, tmp_path):
    path = tmp_path / "calibration.yaml"
    write_calibration(noisy, path)
    d = calibration_to_dict(noisy)["cameras"]["cam0"]
    assert d["model"] == "jks-nonlinear"
    assert set(d["intrinsics"]) == {"f", "xp", "yp", "sx"} and set(d["distortion"]) == {"kappa1", "kappa2", "kappa3"}
    assert d["sensor"]["cx_nominal"] == 319.5 and d["sensor"]["dx"] == 0.01
    assert "native" not in noisy.extra
    back = read_calibration(path)
    cam = back.cameras["cam0"]
    assert isinstance(cam.model, JKSNonlinear)
    np.testing.assert_array_equal(cam.model.params, noisy.cameras["cam0"].model.params)
    assert cam.sigma == noisy.cameras["cam0"].sigma


def test_the_texts_initial_conditions_reach_the_same_optimum_as_tsai(noisy):
    vs = views(truth(), NOISE_PX)
    chapter = calibrate_points("nonlinear", vs, IMAGE, SENSOR, start="initial-conditions", focal_length=7.0)
    assert chapter.extra["start"] == "initial-conditions" and noisy.extra["start"] == "tsai"
    a, b = noisy.cameras["cam0"], chapter.cameras["cam0"]
    for name, s in a.sigma.items():
        assert abs(a.model.param(name) - b.model.param(name)) < 1e-4 * s, name


def test_the_model_ends_at_the_first_fold_of_its_polynomial():
    # κ1 < 0 folds g(r) = r (1 + κ1 r²) at r = 1/√(−3κ1) = 2.89 mm, inside the 4 mm image corners
    m = JKSNonlinear(IMAGE, np.array([8.0, 0.0, 0.0, -0.04, 0.0, 0.0, 1.0]), dx=0.01, dy=0.01)
    assert m.r_fold == pytest.approx(1.0 / np.sqrt(0.12), rel=1e-12)
    _, d = m.unproject(np.array([[319.5 + 280.0, 239.5], [319.5 + 300.0, 239.5]]))
    assert np.all(np.isfinite(d[0])) and np.all(np.isnan(d[1]))
    g_fold = m.r_fold * (1 - 0.04 * m.r_fold**2)
    assert np.all(np.isnan(m.project(np.array([[1.01 * g_fold / 8.0, 0.0, 1.0]]))))
    # the fraction of the image inside the fold: pixels within 288.7 px of the centre
    uu, vv = np.meshgrid(np.linspace(0, 639, 41), np.linspace(0, 479, 41))
    inside = np.hypot(uu - 319.5, vv - 239.5) * 0.01 <= m.r_fold
    assert model_coverage(m) == pytest.approx(inside.mean(), abs=1e-12)
