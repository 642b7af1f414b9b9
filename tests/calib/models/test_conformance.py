"""Conformance suite run over every registered camera model, on the model's ``example()``.

A model joins by registering itself and implementing ``example()``: the suite checks the
unproject/project identity, shapes and batching, analytic Jacobians against central
differences (points, parameters, and board pose through ``calib/projection.py``), the
parameter round trips, and the errors on bad input.
"""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.errors import ModelInputError
from rigcal.calib.geometry import rotation_from_rvec
from rigcal.calib.models import known_models, model_class
from rigcal.calib.projection import project_board, project_board_jacobians

N_POINTS = 400
PIXEL_TOL = 1e-9
JACOBIAN_TOL = 1e-6


@pytest.fixture(params=known_models())
def model(request):
    return model_class(request.param).example()


def image_pixels(model, n: int, seed: int) -> np.ndarray:
    """n random pixels covering the whole image, (n, 2)."""
    rng = np.random.default_rng(seed)
    w, h = model.image_size
    return np.stack([rng.uniform(-0.5, w - 0.5, n), rng.uniform(-0.5, h - 0.5, n)], axis=1)


def scene_points(model, n: int, seed: int) -> np.ndarray:
    """Points (n, 3) in the camera frame, 0.3-4 m along the rays of random image pixels."""
    rng = np.random.default_rng(seed + 1)
    o, d = model.unproject(image_pixels(model, n, seed))
    assert np.all(np.isfinite(d)), f"{model.name}: example() must unproject every pixel of its image"
    return o + d * rng.uniform(0.3, 4.0, (n, 1))


def test_example_is_registered_under_its_name(model):
    assert model_class(model.name) is type(model)
    assert len(model.param_names) == model.params.shape[0]
    assert set(model.distortion_names) <= set(model.param_names)
    assert set(model.intrinsic_names) | set(model.distortion_names) == set(model.param_names)


def test_unproject_then_project_gives_the_same_pixel(model):
    q = image_pixels(model, N_POINTS, seed=1)
    o, d = model.unproject(q)
    assert o.shape == (N_POINTS, 3) and d.shape == (N_POINTS, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    if model.central:
        assert np.all(o == 0.0)
    for depth in (0.2, 1.0, 7.5):
        q_back = model.project(o + depth * d)
        assert np.max(np.abs(q_back - q)) <= PIXEL_TOL


def test_project_then_unproject_gives_rays_through_the_points(model):
    p = scene_points(model, N_POINTS, seed=2)
    q = model.project(p)
    assert np.all(np.isfinite(q))
    o, d = model.unproject(q)
    v = p - o
    along = np.einsum("ij,ij->i", v, d)
    assert np.all(along > 0), "directions must point into the scene"
    miss = np.linalg.norm(v - along[:, None] * d, axis=1)
    assert np.max(miss / np.linalg.norm(v, axis=1)) <= 1e-12


def test_shapes_and_batching(model):
    p = scene_points(model, 7, seed=3)
    P = len(model.param_names)
    q_all = model.project(p)
    assert q_all.shape == (7, 2)
    assert model.project(p[3]).shape == (1, 2)
    np.testing.assert_array_equal(model.project(p[3]), q_all[3:4])
    np.testing.assert_array_equal(model.project(p[2:3]), q_all[2:3])
    assert model.project(np.zeros((0, 3))).shape == (0, 2)

    q, dq_dp, dq_dk = model.project_jacobians(p)
    assert q.shape == (7, 2) and dq_dp.shape == (7, 2, 3) and dq_dk.shape == (7, 2, P)
    np.testing.assert_allclose(q, q_all, rtol=0, atol=1e-12)
    q0, dp0, dk0 = model.project_jacobians(np.zeros((0, 3)))
    assert q0.shape == (0, 2) and dp0.shape == (0, 2, 3) and dk0.shape == (0, 2, P)
    q1, dp1, dk1 = model.project_jacobians(p[5])
    assert q1.shape == (1, 2) and dp1.shape == (1, 2, 3) and dk1.shape == (1, 2, P)
    np.testing.assert_allclose(dp1[0], dq_dp[5], rtol=1e-12, atol=1e-12)

    o, d = model.unproject(q_all[4])
    assert o.shape == (1, 3) and d.shape == (1, 3)
    o0, d0 = model.unproject(np.zeros((0, 2)))
    assert o0.shape == (0, 3) and d0.shape == (0, 3)

    rvec, tvec = np.array([0.1, -0.2, 0.05]), np.array([0.01, 0.02, 0.3])
    qb, J_pose, J_k = project_board_jacobians(model, rvec, tvec, np.zeros((0, 3)))
    assert qb.shape == (0, 2) and J_pose.shape == (0, 2, 6) and J_k.shape == (0, 2, P)


def point_differences(model, p):
    """dq/dp (N, 2, 3) by central differences, steps 1e-6 of each point's distance."""
    h = 1e-6 * np.linalg.norm(p, axis=1)
    num = np.zeros((p.shape[0], 2, 3))
    for j in range(3):
        e = np.zeros_like(p)
        e[:, j] = h
        num[:, :, j] = (model.project(p + e) - model.project(p - e)) / (2 * h[:, None])
    return num


def test_point_jacobian_matches_central_differences(model, column_error):
    p = scene_points(model, 60, seed=4)
    _, dq_dp, _ = model.project_jacobians(p)
    assert np.max(column_error(dq_dp, point_differences(model, p))) <= JACOBIAN_TOL


def test_parameter_jacobian_matches_central_differences(model, numeric_jacobian, column_error):
    p = scene_points(model, 60, seed=5)
    _, _, dq_dk = model.project_jacobians(p)
    k0 = model.params.copy()
    steps = 1e-6 * np.maximum(np.abs(k0), 1e-2)
    num = numeric_jacobian(lambda k: model.with_params(k).project(p), k0, steps)
    err = column_error(dq_dk, num)
    assert np.max(err) <= JACOBIAN_TOL, dict(zip(model.param_names, err))


def test_pose_jacobian_through_projection_matches_central_differences(model, numeric_jacobian, column_error):
    rvec = np.array([0.3, -0.2, 0.1])
    tvec = np.array([0.05, -0.03, 0.4])
    p_cam = scene_points(model, 60, seed=6)
    p_board = (p_cam - tvec) @ rotation_from_rvec(rvec)  # R^T (p_cam - t), row-wise
    q, J_pose, J_k = project_board_jacobians(model, rvec, tvec, p_board)
    np.testing.assert_allclose(q, model.project(p_cam), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(q, project_board(model, rvec, tvec, p_board))
    np.testing.assert_array_equal(J_k, model.project_jacobians(p_board @ rotation_from_rvec(rvec).T + tvec)[2])
    x0 = np.concatenate([rvec, tvec])
    num = numeric_jacobian(lambda x: project_board(model, x[:3], x[3:], p_board), x0, np.full(6, 1e-7))
    assert np.max(column_error(J_pose, num)) <= JACOBIAN_TOL


def test_parameter_round_trips(model):
    p = scene_points(model, 50, seed=7)
    same = model.with_params(model.params)
    assert type(same) is type(model) and same.options() == model.options()
    np.testing.assert_array_equal(same.project(p), model.project(p))

    k = model.params * (1 + 1e-3 * np.arange(1, model.params.shape[0] + 1))
    moved = model.with_params(k)
    np.testing.assert_array_equal(moved.params, k)
    assert moved.image_size == model.image_size
    assert np.max(np.abs(moved.project(p) - model.project(p))) > 1e-3

    rebuilt = type(model).from_values(model.image_size, model.params_dict(), **model.options())
    assert rebuilt.param_names == model.param_names
    np.testing.assert_array_equal(rebuilt.params, model.params)
    np.testing.assert_array_equal(rebuilt.project(p), model.project(p))
    assert model.param(model.param_names[0]) == model.params[0]


@pytest.mark.parametrize(
    "bad",
    [np.zeros((5, 2)), np.zeros((5, 4)), np.zeros((2, 3, 3)), np.array([[0.1, 0.2, np.nan]]),
     np.array([[np.inf, 0.0, 1.0]])],
    ids=["N,2", "N,4", "N,3,3", "nan", "inf"],
)
def test_bad_points_raise(model, bad):
    with pytest.raises(ModelInputError, match="p_cam"):
        model.project(bad)
    with pytest.raises(ModelInputError, match="p_cam"):
        model.project_jacobians(bad)


@pytest.mark.parametrize(
    "bad", [np.zeros((5, 3)), np.zeros(3), np.array([[1.0, np.nan]])], ids=["N,3", "3", "nan"]
)
def test_bad_pixels_raise(model, bad):
    with pytest.raises(ModelInputError):
        model.unproject(bad)


def test_bad_parameters_raise(model):
    P = model.params.shape[0]
    with pytest.raises(ModelInputError, match=str(P)):
        model.with_params(np.ones(P + 1))
    with pytest.raises(ModelInputError, match=str(P)):
        model.with_params(np.ones(P - 1))
    k = model.params.copy()
    k[0] = np.nan
    with pytest.raises(ModelInputError, match="NaN"):
        model.with_params(k)
    values = model.params_dict()
    missing = model.param_names[-1]
    del values[missing]
    with pytest.raises(ModelInputError):
        type(model).from_values(model.image_size, values, **model.options())


def test_bad_pose_raises(model):
    p = scene_points(model, 3, seed=8)
    with pytest.raises(ModelInputError, match="rvec"):
        project_board(model, np.zeros(2), np.zeros(3), p)
    with pytest.raises(ModelInputError, match="NaN"):
        project_board_jacobians(model, np.array([0.0, np.nan, 0.0]), np.zeros(3), p)
    with pytest.raises(ModelInputError, match="p_board"):
        project_board(model, np.zeros(3), np.zeros(3), p[:, :2])


# --- fields of view past 90° -------------------------------------------------------------------
#: The models whose field of view reaches past 90° from the optical axis; each exposes
#: ``theta_max``, the largest angle (radians) it represents.
WIDE_MODELS = ("double-sphere", "eucm", "kannala-brandt", "omnidir")


@pytest.fixture(params=WIDE_MODELS)
def wide_model(request):
    return model_class(request.param).example()


def rays_between(lo: float, hi: float, n: int, seed: int) -> np.ndarray:
    """Unit directions (n, 3), uniform in azimuth and in θ ∈ [lo, hi)."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(lo, hi, n)
    ph = rng.uniform(0.0, 2 * np.pi, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)


def test_the_wide_models_are_those_with_theta_max():
    have = {n for n in known_models() if hasattr(model_class(n).example(), "theta_max")}
    assert have == set(WIDE_MODELS)


def test_wide_example_sees_past_90_degrees_in_its_image(wide_model):
    w, h = wide_model.image_size
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    _, d = wide_model.unproject(corners)
    assert np.all(np.degrees(np.arccos(d[:, 2])) > 95.0)
    assert np.degrees(wide_model.theta_max) > 120.0
    # only the corners see past 90°: of the suite's random pixels at most 2% do, hence the
    # tests below, over the whole field of view
    _, d = wide_model.unproject(image_pixels(wide_model, N_POINTS, seed=1))
    assert np.sum(d[:, 2] < 0) <= 0.02 * N_POINTS


def test_round_trip_over_the_whole_field_of_view(wide_model):
    """Rays up to 1e-3 rad inside θ_max, most outside the example's image: project, unproject."""
    d_true = rays_between(0.0, wide_model.theta_max - 1e-3, 4000, seed=10)
    q = wide_model.project(d_true * 1.7)
    assert np.all(np.isfinite(q))
    o, d = wide_model.unproject(q)
    assert np.all(o == 0.0)
    assert np.max(np.linalg.norm(d - d_true, axis=1)) <= 1e-11
    assert np.max(np.abs(wide_model.project(d) - q)) <= PIXEL_TOL
    assert np.sum(d[:, 2] < 0) > 0.2 * d.shape[0]


def test_jacobians_past_90_degrees_match_central_differences(wide_model, numeric_jacobian, column_error):
    p = rays_between(np.pi / 2 + 0.01, wide_model.theta_max - 0.05, 60, seed=11) * 1.3
    assert np.all(p[:, 2] < 0)
    _, dq_dp, dq_dk = wide_model.project_jacobians(p)
    assert np.all(np.isfinite(dq_dp)) and np.all(np.isfinite(dq_dk))
    assert np.max(column_error(dq_dp, point_differences(wide_model, p))) <= JACOBIAN_TOL
    k0 = wide_model.params.copy()
    num_k = numeric_jacobian(lambda k: wide_model.with_params(k).project(p), k0, 1e-6 * np.maximum(np.abs(k0), 1e-2))
    err = column_error(dq_dk, num_k)
    assert np.max(err) <= JACOBIAN_TOL, dict(zip(wide_model.param_names, err))


def test_beyond_theta_max_projects_to_nan(wide_model):
    th = np.array([wide_model.theta_max - 1e-6, min(wide_model.theta_max + 1e-6, np.pi), np.pi])
    p = np.stack([np.sin(th), np.zeros(3), np.cos(th)], axis=1)
    q = wide_model.project(p)
    assert np.all(np.isfinite(q[0])) and np.all(np.isnan(q[1:]))
    _, dq_dp, dq_dk = wide_model.project_jacobians(p)
    assert np.all(np.isnan(dq_dp[1:])) and np.all(np.isnan(dq_dk[1:]))
