"""DoubleSphere and EUCM: hand-computed pixels, the models they reduce to, the closed-form inverse
over the whole valid set, and the boundary of that set.

Random parameters of realistic fisheye magnitude (fixed seeds), α either side of 0.5, 10,000
random rays each over the whole valid field of view (past 90° included).
"""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.errors import ModelInputError
from rigcal.calib.models import EUCM, DoubleSphere, Omnidir, PinholeOpenCV

N = 10_000
SIZE = (1024, 1024)
ALPHAS = (0.3, 0.5, 0.59, 0.8)


def double_sphere(seed: int, alpha: float) -> DoubleSphere:
    rng = np.random.default_rng(seed)
    f = rng.uniform(250, 450)
    lin = [f, f * rng.uniform(0.99, 1.01), rng.uniform(490, 530), rng.uniform(490, 530)]
    return DoubleSphere(SIZE, np.array(lin + [rng.uniform(-0.4, 0.6), alpha]))


def eucm(seed: int, alpha: float) -> EUCM:
    rng = np.random.default_rng(seed)
    f = rng.uniform(250, 450)
    lin = [f, f * rng.uniform(0.99, 1.01), rng.uniform(490, 530), rng.uniform(490, 530)]
    return EUCM(SIZE, np.array(lin + [alpha, rng.uniform(0.6, 2.0)]))


def rays(n: int, theta_hi: float, seed: int) -> np.ndarray:
    """Unit directions (n, 3) uniform in azimuth and in θ ∈ [0, theta_hi)."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0.0, theta_hi, n)
    ph = rng.uniform(0.0, 2 * np.pi, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)


def at_angle(theta: float, phi: float = 0.3) -> np.ndarray:
    return np.array([[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]])


# --- hand-computed pixels -------------------------------------------------------------------
def test_double_sphere_at_90_degrees_by_hand():
    # ξ = α = 0.5, ray (1, 0, 0): d1 = 1, ξ d1 + z = 0.5, d2 = √1.25, D = (1 + √5)/4 = φ/2
    m = DoubleSphere(SIZE, np.array([300.0, 280.0, 500.0, 510.0, 0.5, 0.5]))
    q = m.project(np.array([[2.0, 0.0, 0.0], [0.0, 3.0, 0.0]]))
    phi = (1 + np.sqrt(5)) / 2
    np.testing.assert_allclose(q, [[500.0 + 600.0 / phi, 510.0], [500.0, 510.0 + 560.0 / phi]], rtol=0, atol=1e-12)
    assert q[0, 0] == pytest.approx(870.820393, abs=1e-6)


def test_eucm_at_90_degrees_by_hand():
    # α = 0.5, β = 1, ray (1, 0, 0): d = 1, D = 0.5, so u = cx + 2 fx; β = 4 doubles d and halves it
    m = EUCM(SIZE, np.array([300.0, 280.0, 500.0, 510.0, 0.5, 1.0]))
    np.testing.assert_allclose(m.project(np.array([[1.0, 0.0, 0.0]])), [[1100.0, 510.0]], rtol=0, atol=1e-12)
    m = EUCM(SIZE, np.array([300.0, 280.0, 500.0, 510.0, 0.5, 4.0]))
    np.testing.assert_allclose(m.project(np.array([[0.0, -1.0, 0.0]])), [[500.0, 230.0]], rtol=0, atol=1e-12)


# --- the models they reduce to ----------------------------------------------------------------
@pytest.mark.parametrize("alpha", [0.2, 0.5, 0.7])
def test_double_sphere_with_xi_0_is_eucm_with_beta_1_is_the_unified_model(alpha):
    """DS(ξ = 0, α) = EUCM(α, β = 1) = Mei's model with ξ' = α/(1 − α), f' = f/(1 − α)."""
    f, c = (351.0, 349.5), (511.0, 508.0)
    ds = DoubleSphere(SIZE, np.array([*f, *c, 0.0, alpha]))
    eu = EUCM(SIZE, np.array([*f, *c, alpha, 1.0]))
    om = Omnidir(SIZE, np.array([alpha / (1 - alpha), f[0] / (1 - alpha), f[1] / (1 - alpha), *c, 0, 0, 0, 0]))
    assert ds.theta_max == pytest.approx(eu.theta_max, abs=1e-12)
    assert ds.theta_max == pytest.approx(om.theta_max, abs=1e-12)
    p = rays(N, ds.theta_max - 0.05, seed=1) * 3.0
    q = ds.project(p)
    assert np.max(np.abs(eu.project(p) - q)) <= 1e-9
    assert np.max(np.abs(om.project(p) - q)) <= 1e-9


def test_double_sphere_with_alpha_0_is_the_unified_model_with_the_same_xi():
    ds = DoubleSphere(SIZE, np.array([351.0, 349.5, 511.0, 508.0, 0.45, 0.0]))
    om = Omnidir(SIZE, np.array([0.45, 351.0, 349.5, 511.0, 508.0, 0, 0, 0, 0]))
    # the published valid set, eq. (44) with w1 = 0: z > -ξ/√(1 + ξ²) |p|, inside the unified
    # model's z > -ξ |p|
    assert np.degrees(ds.theta_max) == pytest.approx(np.degrees(np.arccos(-0.45 / np.sqrt(1 + 0.45**2))), abs=1e-9)
    assert np.degrees(ds.theta_max) == pytest.approx(114.228, abs=1e-3)
    assert np.degrees(om.theta_max) == pytest.approx(116.744, abs=1e-3)
    p = rays(N, ds.theta_max - 1e-3, seed=2) * 2.0
    q = ds.project(p)
    near = np.all(np.abs(q - 511.0) <= 1536.0, axis=1)  # within one image size around the image
    assert np.sum(near) > 0.9 * N
    assert np.max(np.abs(q[near] - om.project(p[near]))) <= 1e-9
    assert np.max(np.linalg.norm(ds.unproject(q)[1] - om.unproject(q)[1], axis=1)) <= 1e-12


def test_eucm_with_alpha_0_is_the_pinhole():
    eu = EUCM(SIZE, np.array([351.0, 349.5, 511.0, 508.0, 0.0, 1.7]))
    pin = PinholeOpenCV(SIZE, np.array([351.0, 349.5, 511.0, 508.0]), ())
    assert eu.theta_max == pytest.approx(np.pi / 2)
    p = rays(N, np.radians(75), seed=3) * 2.0
    assert np.max(np.abs(eu.project(p) - pin.project(p))) <= 1e-9
    assert np.all(np.isnan(eu.project(at_angle(np.radians(90.5)))))


# --- closed-form inverse over the whole valid set ---------------------------------------------
@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("make", [double_sphere, eucm], ids=["double-sphere", "eucm"])
def test_unproject_inverts_project_over_the_whole_valid_set(make, alpha):
    model = make(seed=int(100 * alpha), alpha=alpha)
    d_true = rays(N, model.theta_max - 1e-3, seed=4)
    p = d_true * np.random.default_rng(5).uniform(0.2, 10.0, (N, 1))
    q = model.project(p)
    assert np.all(np.isfinite(q))
    o, d = model.unproject(q)
    assert np.all(o == 0)
    assert np.max(np.linalg.norm(d - d_true, axis=1)) <= 1e-11
    # pixels: where they lie within one image size around the image (for α <= 0.5 they grow
    # without bound towards θ_max, to where 1e-9 px is below double precision)
    near = np.all(np.abs(q - 511.5) <= 1536.0, axis=1)
    assert np.sum(near) > 0.5 * N
    assert np.max(np.abs(model.project(d[near]) - q[near])) <= 1e-9
    assert np.sum(d[:, 2] < 0) > 0.1 * N  # well past 90°
    assert np.degrees(model.theta_max) > 100.0


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("make", [double_sphere, eucm], ids=["double-sphere", "eucm"])
def test_the_image_radius_grows_with_the_angle_up_to_theta_max(make, alpha):
    """Projection is injective on the valid set: along an azimuth, |q - c| increases with θ."""
    model = make(seed=int(100 * alpha) + 1, alpha=alpha)
    th = np.linspace(0.0, model.theta_max - 1e-6, 20_001)
    q = model.project(np.stack([np.sin(th) * np.cos(0.7), np.sin(th) * np.sin(0.7), np.cos(th)], axis=1))
    fx, fy, cx, cy = model.params[:4]
    radius = np.hypot((q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy)
    assert np.all(np.diff(radius) > 0)


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("make", [double_sphere, eucm], ids=["double-sphere", "eucm"])
def test_valid_set_boundary(make, alpha):
    model = make(seed=int(100 * alpha) + 2, alpha=alpha)
    inside, outside = at_angle(model.theta_max - 1e-6), at_angle(min(model.theta_max + 1e-6, np.pi))
    assert np.all(np.isfinite(model.project(inside)))
    assert np.all(np.isnan(model.project(outside)))
    _, dq_dp, dq_dk = model.project_jacobians(np.concatenate([inside, outside]))
    assert np.all(np.isfinite(dq_dp[0])) and np.all(np.isfinite(dq_dk[0]))
    assert np.all(np.isnan(dq_dp[1])) and np.all(np.isnan(dq_dk[1]))
    assert np.all(np.isnan(model.project(np.zeros((1, 3)))))


def test_theta_max_of_the_examples():
    # DS: w1 = 0.41/0.59, w2 = (w1 - 0.18)/√(2 w1 (-0.18) + 0.0324 + 1) = 0.58219, acos(-w2)
    assert np.degrees(DoubleSphere.example().theta_max) == pytest.approx(125.605, abs=1e-3)
    # EUCM: w = 0.37/0.63; cos θ = -w √(β sin²θ + cos²θ) at θ = 180° - atan √((1 - w²)/(w² β))
    assert np.degrees(EUCM.example().theta_max) == pytest.approx(126.501, abs=1e-3)


def test_pixels_outside_the_image_of_the_valid_set_unproject_to_nan():
    # α > 0.5: eq. (51) keeps r² <= 1/(2α - 1) for the double sphere, 1/(β (2α - 1)) for EUCM
    ds = DoubleSphere(SIZE, np.array([300.0, 300.0, 512.0, 512.0, 0.1, 0.8]))
    r = 1 / np.sqrt(2 * 0.8 - 1)
    _, d = ds.unproject(np.array([[512.0 + 300.0 * 1.01 * r, 512.0], [512.0 + 300.0 * 0.9 * r, 512.0]]))
    assert np.all(np.isnan(d[0])) and np.all(np.isfinite(d[1]))
    eu = EUCM(SIZE, np.array([300.0, 300.0, 512.0, 512.0, 0.8, 1.5]))
    r = 1 / np.sqrt(1.5 * (2 * 0.8 - 1))
    _, d = eu.unproject(np.array([[512.0, 512.0 + 300.0 * 1.01 * r], [512.0, 512.0 + 300.0 * 0.9 * r]]))
    assert np.all(np.isnan(d[0])) and np.all(np.isfinite(d[1]))
    # every finite direction is one that projects back to its pixel
    q = np.stack(np.meshgrid(np.linspace(-300, 1324, 81), np.linspace(-300, 1324, 81)), axis=-1).reshape(-1, 2)
    for m in (ds, eu, DoubleSphere.example(), EUCM.example()):
        _, d = m.unproject(q)
        ok = np.all(np.isfinite(d), axis=1)
        assert 0 < ok.sum() < len(q)
        assert np.max(np.abs(m.project(d[ok]) - q[ok])) <= 1e-9


@pytest.mark.parametrize(
    "cls, index, value, match",
    [
        (DoubleSphere, 5, 1.2, "alpha"),
        (DoubleSphere, 5, -0.1, "alpha"),
        (DoubleSphere, 4, -1.0, "xi"),
        (DoubleSphere, 4, 1.5, "xi"),
        (DoubleSphere, 0, 0.0, "positive"),
        (EUCM, 4, 1.01, "alpha"),
        (EUCM, 5, 0.0, "beta"),
        (EUCM, 1, -300.0, "positive"),
    ],
)
def test_bad_parameters_raise(cls, index, value, match):
    k = cls.example().params.copy()
    k[index] = value
    with pytest.raises(ModelInputError, match=match):
        cls(SIZE, k)


def test_names_and_options():
    assert DoubleSphere.example().param_names == ("fx", "fy", "cx", "cy", "xi", "alpha")
    assert DoubleSphere.example().distortion_names == ("xi", "alpha")
    assert EUCM.example().param_names == ("fx", "fy", "cx", "cy", "alpha", "beta")
    assert EUCM.example().distortion_names == ("alpha", "beta")
    for cls in (DoubleSphere, EUCM):
        m = cls.example()
        assert m.options() == {}
        np.testing.assert_array_equal(m.K(), [[m.params[0], 0, m.params[2]], [0, m.params[1], m.params[3]], [0, 0, 1]])
        with pytest.raises(ModelInputError, match="no options"):
            cls.from_values(SIZE, m.params_dict(), skew=True)
        with pytest.raises(ModelInputError, match="unknown"):
            cls.from_values(SIZE, m.params_dict() | {"k1": 0.0})
