"""PinholeOpenCV against OpenCV on the same inputs, for every distortion combination the model allows.

Random coefficients of realistic magnitude (fixed seeds), 10,000 random in-view points each:
``project`` agrees with ``cv2.projectPoints`` to 1e-9 px, the pose and parameter Jacobians with
OpenCV's own, and ``unproject`` inverts ``project`` to 1e-9 px.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import ModelInputError
from rigcal.calib.models import PinholeOpenCV
from rigcal.calib.models.pinhole import OPENCV_TERMS, check_distortion_terms, undistort
from rigcal.calib.projection import project_board_jacobians

N = 10_000
SIZE = (1280, 960)

#: Realistic ranges for each term (uniform draws): radial terms of consumer and machine-vision
#: lenses, tangential and prism terms of a few thousandths, a mild rational denominator.
RANGES = {
    "k1": (-0.30, 0.10), "k2": (-0.05, 0.10), "p1": (-2e-3, 2e-3), "p2": (-2e-3, 2e-3),
    "k3": (-0.02, 0.02), "k4": (-0.10, 0.10), "k5": (-0.03, 0.03), "k6": (-0.01, 0.01),
    "s1": (-2e-3, 2e-3), "s2": (-1e-3, 1e-3), "s3": (-2e-3, 2e-3), "s4": (-1e-3, 1e-3),
}


def all_combinations() -> list[tuple[str, ...]]:
    """The 32 allowed sets: radial prefix x tangential x rational x thin prism."""
    out = []
    for radial, tang, rational, prism in itertools.product(range(4), (0, 1), (0, 1), (0, 1)):
        present = set(("k1", "k2", "k3")[:radial])
        present |= {"p1", "p2"} if tang else set()
        present |= {"k4", "k5", "k6"} if rational else set()
        present |= {"s1", "s2", "s3", "s4"} if prism else set()
        out.append(tuple(t for t in OPENCV_TERMS if t in present))
    return out


COMBOS = all_combinations()


def random_model(terms: tuple[str, ...], seed: int) -> PinholeOpenCV:
    rng = np.random.default_rng(seed)
    lin = [rng.uniform(700, 1100), rng.uniform(700, 1100), rng.uniform(600, 680), rng.uniform(440, 520)]
    dist = [rng.uniform(*RANGES[t]) for t in terms]
    return PinholeOpenCV(SIZE, np.array(lin + dist), terms)


def in_view_points(model: PinholeOpenCV, n: int, seed: int) -> np.ndarray:
    """Points (n, 3) whose normalised coordinates lie inside the field of view, 0.2-10 m away."""
    rng = np.random.default_rng(seed)
    fx, fy, cx, cy = model.params[:4]
    w, h = model.image_size
    x = rng.uniform(-cx / fx, (w - cx) / fx, n) * 0.95
    y = rng.uniform(-cy / fy, (h - cy) / fy, n) * 0.95
    z = rng.uniform(0.2, 10.0, n)
    return np.stack([x * z, y * z, z], axis=1)


def opencv_project(model: PinholeOpenCV, p: np.ndarray, rvec=None, tvec=None):
    rvec = np.zeros(3) if rvec is None else rvec
    tvec = np.zeros(3) if tvec is None else tvec
    q, J = cv2.projectPoints(p, rvec, tvec, model.K(), model.dist_coeffs())
    return q.reshape(-1, 2), J


def test_there_are_32_combinations_and_all_are_accepted():
    assert len(set(COMBOS)) == 32
    for terms in COMBOS:
        assert check_distortion_terms(terms) == terms


@pytest.mark.parametrize("terms", COMBOS, ids=lambda t: "-".join(t) or "none")
def test_project_matches_cv2_projectPoints(terms):
    model = random_model(terms, seed=100 + COMBOS.index(terms))
    p = in_view_points(model, N, seed=7)
    q_cv, _ = opencv_project(model, p)
    q = model.project(p)
    assert np.max(np.abs(q - q_cv)) <= 1e-9


@pytest.mark.parametrize("terms", COMBOS, ids=lambda t: "-".join(t) or "none")
def test_jacobians_match_opencv(terms):
    """OpenCV's projectPoints Jacobian columns: rvec (3), tvec (3), fx fy, cx cy, distCoeffs."""
    model = random_model(terms, seed=200 + COMBOS.index(terms))
    rvec, tvec = np.array([0.2, -0.1, 0.3]), np.array([0.05, -0.02, 0.1])
    p = in_view_points(model, 500, seed=8) - tvec  # board points whose image stays in view
    q_cv, J_cv = opencv_project(model, p, rvec, tvec)
    q, J_pose, J_k = project_board_jacobians(model, rvec, tvec, p)
    assert np.max(np.abs(q - q_cv)) <= 1e-9
    J_cv = J_cv.reshape(-1, 2, J_cv.shape[1])
    idx = [OPENCV_TERMS.index(t) for t in terms]
    # OpenCV orders fx, fy then cx, cy, as this model does: columns line up one to one.
    ours = np.concatenate([J_pose, J_k[:, :, :4]], axis=2)
    theirs = J_cv[:, :, :10]
    scale = np.abs(theirs).reshape(-1, 10).max(axis=0)
    assert np.max(np.abs(ours - theirs).reshape(-1, 10).max(axis=0) / scale) <= 1e-9
    if idx:
        d_cv = J_cv[:, :, 10:][:, :, idx]
        scale = np.abs(d_cv).reshape(-1, len(idx)).max(axis=0)
        assert np.max(np.abs(J_k[:, :, 4:] - d_cv).reshape(-1, len(idx)).max(axis=0) / scale) <= 1e-9


@pytest.mark.parametrize("terms", COMBOS, ids=lambda t: "-".join(t) or "none")
def test_analytic_jacobians_match_central_differences(terms, numeric_jacobian, column_error):
    model = random_model(terms, seed=300 + COMBOS.index(terms))
    p = in_view_points(model, 200, seed=9)
    _, dq_dp, dq_dk = model.project_jacobians(p)
    k0 = model.params.copy()
    num_k = numeric_jacobian(lambda k: model.with_params(k).project(p), k0, 1e-6 * np.maximum(np.abs(k0), 1e-2))
    assert np.max(column_error(dq_dk, num_k)) <= 1e-6
    num_p = np.stack(
        [numeric_jacobian(lambda x: model.project(x[None]), pi, np.full(3, 1e-6 * pi[2]))[0] for pi in p[:40]]
    )
    assert np.max(column_error(dq_dp[:40], num_p)) <= 1e-6


@pytest.mark.parametrize("terms", COMBOS, ids=lambda t: "-".join(t) or "none")
def test_unproject_inverts_project(terms):
    model = random_model(terms, seed=400 + COMBOS.index(terms))
    p = in_view_points(model, N, seed=10)
    q = model.project(p)
    o, d = model.unproject(q)
    assert np.all(o == 0) and np.all(d[:, 2] > 0)
    assert np.max(np.abs(model.project(d) - q)) <= 1e-9
    unit = p / np.linalg.norm(p, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(d - unit, axis=1)) <= 1e-11


def test_unproject_agrees_with_cv2_undistortPoints():
    model = random_model(COMBOS[-1], seed=11)
    p = in_view_points(model, 2000, seed=12)
    q = model.project(p)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-15)
    xn_cv = cv2.undistortPoints(q.reshape(-1, 1, 2), model.K(), model.dist_coeffs(), criteria=criteria)
    _, d = model.unproject(q)
    xn = d[:, :2] / d[:, 2:]
    assert np.max(np.abs(xn - xn_cv.reshape(-1, 2))) <= 1e-9


def test_points_behind_the_camera_project_to_nan():
    model = PinholeOpenCV.example()
    p = np.array([[0.1, 0.2, 0.0], [0.1, 0.2, -1.0], [0.1, 0.2, 1.0]])
    q = model.project(p)
    assert np.all(np.isnan(q[:2])) and np.all(np.isfinite(q[2]))
    _, dq_dp, dq_dk = model.project_jacobians(p)
    assert np.all(np.isnan(dq_dp[:2])) and np.all(np.isnan(dq_dk[:2])) and np.all(np.isfinite(dq_dk[2]))


def test_unproject_beyond_the_fold_is_nan_and_inside_is_the_inner_root():
    # x_d = r (1 - 0.5 r²) rises to 0.5443 at r = 0.8165, then falls.
    model = PinholeOpenCV((640, 480), np.array([100.0, 100.0, 320.0, 240.0, -0.5]), ("k1",))
    r_fold = np.sqrt(2 / 3)
    xd_max = r_fold * (1 - 0.5 * r_fold**2)
    q = np.array([[320 + 100 * 0.99 * xd_max, 240.0], [320 + 100 * 1.01 * xd_max, 240.0]])
    _, d = model.unproject(q)
    assert np.all(np.isnan(d[1]))
    r = d[0, 0] / d[0, 2]
    assert r < r_fold and abs(r * (1 - 0.5 * r * r) - 0.99 * xd_max) <= 1e-12
    # a point beyond the fold images inside the fold's image; unproject gives the inner ray
    q_out = model.project(np.array([1.0, 0.0, 1.0]))
    _, d_out = model.unproject(q_out)
    assert d_out[0, 0] / d_out[0, 2] < r_fold
    xn, ok = undistort(np.array([[0.6, 0.0]]), np.r_[-0.5, np.zeros(11)])
    assert not ok[0] and np.all(np.isnan(xn))


@pytest.mark.parametrize("terms", COMBOS, ids=lambda t: "-".join(t) or "none")
def test_opencv_round_trip(terms):
    model = random_model(terms, seed=500 + COMBOS.index(terms))
    D = model.dist_coeffs()
    assert D.shape[0] in (4, 5, 8, 12)
    back = PinholeOpenCV.from_opencv(model.image_size, model.K(), D)
    p = in_view_points(model, 100, seed=13)
    np.testing.assert_array_equal(back.project(p), model.project(p))
    values = model.params_dict()
    inferred = PinholeOpenCV.from_values(model.image_size, values)
    assert inferred.distortion_names == terms and inferred.options() == {"distortion": list(terms)}
    np.testing.assert_array_equal(inferred.params, model.params)


def test_dist_coeffs_pad_missing_lower_terms():
    m = PinholeOpenCV(SIZE, np.array([800, 800, 640, 480, 0.1, 0.01, 0.02]), ("k4", "k5", "k6"))
    np.testing.assert_array_equal(m.dist_coeffs(), [0, 0, 0, 0, 0, 0.1, 0.01, 0.02])
    m = PinholeOpenCV(SIZE, np.array([800, 800, 640, 480, -0.2]), ("k1",))
    np.testing.assert_array_equal(m.dist_coeffs(), [-0.2, 0, 0, 0])
    m = PinholeOpenCV(SIZE, np.array([800, 800, 640, 480]), ())
    np.testing.assert_array_equal(m.dist_coeffs(), [0, 0, 0, 0])
    m = PinholeOpenCV(SIZE, np.array([800, 800, 640, 480, 1e-3, 2e-3, 3e-3, 4e-3]), ("s1", "s2", "s3", "s4"))
    np.testing.assert_array_equal(m.dist_coeffs(), [0] * 8 + [1e-3, 2e-3, 3e-3, 4e-3])
    np.testing.assert_array_equal(m.K(), [[800, 0, 640], [0, 800, 480], [0, 0, 1]])


@pytest.mark.parametrize(
    "terms, match",
    [
        (("k2",), "prefix"),
        (("k1", "k3"), "prefix"),
        (("p1",), "together"),
        (("k1", "k2", "k4"), "together"),
        (("s1", "s2", "s3"), "together"),
        (("p1", "p2", "k1"), "OpenCV order"),
        (("k1", "k7"), "unknown"),
        (("k1", "k1"), "repeated"),
    ],
)
def test_bad_distortion_sets_raise(terms, match):
    with pytest.raises(ModelInputError, match=match):
        PinholeOpenCV(SIZE, np.ones(4 + len(terms)), terms)


def test_bad_opencv_inputs_raise():
    K = np.array([[800.0, 0, 640], [0, 800, 480], [0, 0, 1]])
    with pytest.raises(ModelInputError, match="length"):
        PinholeOpenCV.from_opencv(SIZE, K, np.zeros(6))
    with pytest.raises(ModelInputError, match="tilt"):
        PinholeOpenCV.from_opencv(SIZE, K, np.r_[np.zeros(12), 0.01, 0.0])
    assert PinholeOpenCV.from_opencv(SIZE, K, np.zeros(14)).distortion_names == OPENCV_TERMS
    assert PinholeOpenCV.from_opencv(SIZE, K, None).distortion_names == ()
    skewed = K.copy()
    skewed[0, 1] = 0.5
    with pytest.raises(ModelInputError, match="skew"):
        PinholeOpenCV.from_opencv(SIZE, skewed, np.zeros(5))
    with pytest.raises(ModelInputError, match="3x3"):
        PinholeOpenCV.from_opencv(SIZE, K[:2], np.zeros(5))
    with pytest.raises(ModelInputError, match="positive"):
        PinholeOpenCV(SIZE, np.array([-800.0, 800, 640, 480]), ())
    with pytest.raises(ModelInputError, match="k9"):
        PinholeOpenCV.from_values(SIZE, {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k9": 0.1})
    with pytest.raises(ModelInputError, match="k2"):
        PinholeOpenCV.from_values(SIZE, {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k1": 0.1}, distortion=("k1", "k2"))
    with pytest.raises(ModelInputError, match="p1"):
        PinholeOpenCV.from_values(
            SIZE, {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k1": 0.1, "p1": 0, "p2": 0}, distortion=("k1",)
        )


@pytest.mark.parametrize("terms", COMBOS, ids=lambda t: "-".join(t) or "none")
def test_jacobian_pixels_are_project_bit_for_bit_and_asked_columns_are_the_full_ones(terms):
    """The pixels project_jacobians returns are project's exactly (the solver compares costs of
    both); ``columns`` gives exactly those columns of the full parameter Jacobian, in the order asked."""
    model = random_model(terms, seed=500 + COMBOS.index(terms))
    p = in_view_points(model, 3000, seed=13)
    p[:3, 2] *= -1.0  # behind the camera: NaN rows in every column
    q, dq_dp, dq_dk = model.project_jacobians(p)
    np.testing.assert_array_equal(q, model.project(p))
    P = len(model.param_names)
    rng = np.random.default_rng(COMBOS.index(terms))
    for cols in ([], [0], list(range(P))[::-1], list(rng.permutation(P)[: max(1, P // 2)])):
        q2, dp2, dk2 = model.project_jacobians(p, cols)
        assert dk2.shape == (3000, 2, len(cols))
        np.testing.assert_array_equal(dk2, dq_dk[:, :, cols])
        np.testing.assert_array_equal(dp2, dq_dp)
        np.testing.assert_array_equal(q2, q)
    assert np.all(np.isnan(dq_dk[:3])) and np.all(np.isfinite(dq_dk[3:]))


def test_zero_terms_leave_projection_and_jacobians_as_if_absent():
    """A model carrying k4..k6, s1..s4 at zero projects and differentiates like one without them:
    the same pixels and pose Jacobian bit for bit, the shared parameter columns equal."""
    full = random_model(("k1", "k2", "p1", "p2", "k3"), seed=21)
    wide = PinholeOpenCV(SIZE, np.r_[full.params, np.zeros(7)], OPENCV_TERMS)
    p = in_view_points(full, 2000, seed=14)
    qa, pa, ka = full.project_jacobians(p)
    qb, pb, kb = wide.project_jacobians(p)
    np.testing.assert_array_equal(qa, qb)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(ka, kb[:, :, :9])
    # ∂u/∂k4 = −fx x' ρ r² at k4..k6 = 0, ∂u/∂s1 = fx r²
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r2 = x * x + y * y
    k1, k2, _, _, k3 = full.params[4:]
    rho = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    np.testing.assert_allclose(kb[:, 0, 9], -full.params[0] * x * rho * r2, rtol=1e-12)
    np.testing.assert_allclose(kb[:, 0, 12], full.params[0] * r2, rtol=1e-12)
    np.testing.assert_array_equal(kb[:, 1, 12], 0.0)
