"""Omnidir against cv2.omnidir on the same inputs, over its whole valid field of view.

Random parameters of realistic magnitude (fixed seeds) for ξ = 0 (a pinhole), ξ < 1, ξ = 1
(parabolic), ξ > 1 and with skew; 10,000 random points inside the valid field of view each:
``project`` agrees with ``cv2.omnidir.projectPoints`` to 1e-9 px, the Jacobians with OpenCV's own
to 1e-9 of each column's scale, and ``unproject`` inverts ``project``, rays past 90° included.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import ModelInputError
from rigcal.calib.geometry import rotation_from_rvec
from rigcal.calib.models import Omnidir
from rigcal.calib.models.omnidir import radial_limit
from rigcal.calib.projection import project_board_jacobians

N = 10_000
SIZE = (1280, 1024)
#: Points are kept where their image lies within the image enlarged by this many image sizes on
#: every side: for ξ <= 1 pixels grow without bound towards the limit of the field of view (to
#: 1e12 px at 0.01 rad from it), where 1e-9 px is below double precision.
MARGIN_IMAGES = 1.0

#: (name, ξ range, skew): the regimes of the unified model.
CASES = [
    ("pinhole", (0.0, 0.0), False),
    ("xi-below-1", (0.3, 0.9), False),
    ("parabolic", (1.0, 1.0), False),
    ("xi-above-1", (1.1, 2.0), False),
    ("skewed", (0.5, 1.8), True),
]
IDS = [c[0] for c in CASES]
#: OpenCV's Jacobian columns: rvec (3), tvec (3), fx, fy, s, cx, cy, xi, k1, k2, p1, p2.
CV_COLUMN = {"fx": 6, "fy": 7, "s": 8, "cx": 9, "cy": 10, "xi": 11, "k1": 12, "k2": 13, "p1": 14, "p2": 15}


def random_model(case: int, seed: int) -> Omnidir:
    _, xi_range, skew = CASES[case]
    rng = np.random.default_rng(seed)
    fx = rng.uniform(500, 1300)
    v = {
        "xi": rng.uniform(*xi_range), "fx": fx, "fy": fx * rng.uniform(0.98, 1.02),
        "cx": rng.uniform(600, 680), "cy": rng.uniform(470, 550),
        "k1": rng.uniform(-0.3, 0.1), "k2": rng.uniform(-0.05, 0.2),
        "p1": rng.uniform(-2e-3, 2e-3), "p2": rng.uniform(-2e-3, 2e-3),
    }
    if skew:
        v["s"] = rng.uniform(-1.0, 1.0)
    return Omnidir.from_values(SIZE, v)


def field_of_view_points(model: Omnidir, n: int, seed: int) -> np.ndarray:
    """Points (n, 3), 0.2-10 m away, uniform in azimuth and in θ up to 0.01 rad inside θ_max,
    among those whose image lies within MARGIN_IMAGES of the image."""
    rng = np.random.default_rng(seed)
    w, h = model.image_size
    kept = np.zeros((0, 3))
    while kept.shape[0] < n:
        th = rng.uniform(0.0, model.theta_max - 0.01, 4 * n)
        ph = rng.uniform(0.0, 2 * np.pi, 4 * n)
        d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
        q = model.project(d)
        inside = (np.abs(q[:, 0] - (w - 1) / 2) <= (0.5 + MARGIN_IMAGES) * w) & (
            np.abs(q[:, 1] - (h - 1) / 2) <= (0.5 + MARGIN_IMAGES) * h
        )
        kept = np.concatenate([kept, d[inside]])
    return kept[:n] * rng.uniform(0.2, 10.0, (n, 1))


def cv_project(model: Omnidir, p: np.ndarray, rvec=None, tvec=None):
    rvec = np.zeros((1, 3)) if rvec is None else np.reshape(rvec, (1, 3))
    tvec = np.zeros((1, 3)) if tvec is None else np.reshape(tvec, (1, 3))
    q, J = cv2.omnidir.projectPoints(p.reshape(1, -1, 3), rvec, tvec, model.K(), model.xi(), model.dist_coeffs())
    return q.reshape(-1, 2), J


@pytest.mark.parametrize("case", range(len(CASES)), ids=IDS)
def test_project_matches_cv2_omnidir_projectPoints(case):
    model = random_model(case, seed=10 + case)
    p = field_of_view_points(model, N, seed=1)
    q_cv, _ = cv_project(model, p)
    q = model.project(p)
    assert np.all(np.isfinite(q))
    assert np.max(np.abs(q - q_cv)) <= 1e-9


def test_the_sampled_field_of_view_reaches_past_90_degrees_where_the_model_does():
    widest = {}
    for case in range(len(CASES)):
        model = random_model(case, seed=10 + case)
        p = field_of_view_points(model, N, seed=1)
        widest[CASES[case][0]] = np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=1)).max())
    assert 55.0 < widest["pinhole"] < 90.0, widest  # ξ = 0: θ_max = 90°
    for name in ("xi-below-1", "parabolic", "xi-above-1", "skewed"):
        assert widest[name] > 90.0, widest


@pytest.mark.parametrize("case", range(len(CASES)), ids=IDS)
def test_jacobians_match_opencv(case):
    model = random_model(case, seed=20 + case)
    rvec, tvec = np.array([0.1, -0.2, 0.15]), np.array([0.02, 0.01, -0.03])
    p_cam = field_of_view_points(model, 500, seed=2)
    p_board = (p_cam - tvec) @ rotation_from_rvec(rvec)  # R^T (p_cam - t), row-wise
    q_cv, J_cv = cv_project(model, p_board, rvec, tvec)
    q, J_pose, J_k = project_board_jacobians(model, rvec, tvec, p_board)
    assert np.max(np.abs(q - q_cv)) <= 1e-9
    J_cv = J_cv.reshape(-1, 2, 16)
    names = model.param_names
    ours = np.concatenate([J_pose, J_k], axis=2)
    theirs = np.concatenate([J_cv[:, :, :6], J_cv[:, :, [CV_COLUMN[n] for n in names]]], axis=2)
    scale = np.abs(theirs).reshape(-1, ours.shape[2]).max(axis=0)
    err = np.abs(ours - theirs).reshape(-1, ours.shape[2]).max(axis=0) / scale
    assert np.max(err) <= 1e-9, dict(zip(("rx", "ry", "rz", "tx", "ty", "tz", *names), err))


@pytest.mark.parametrize("case", range(len(CASES)), ids=IDS)
def test_unproject_inverts_project_over_the_field_of_view(case):
    model = random_model(case, seed=30 + case)
    p = field_of_view_points(model, N, seed=3)
    q = model.project(p)
    o, d = model.unproject(q)
    assert np.all(o == 0)
    unit = p / np.linalg.norm(p, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(d - unit, axis=1)) <= 1e-11
    assert np.max(np.abs(model.project(d) - q)) <= 1e-9
    if model.xi() > 0.5:
        assert np.sum(d[:, 2] < 0) > 1000  # rays past 90° are among them


def test_beyond_the_fold_opencv_projects_onto_the_image_of_another_ray_and_omnidir_refuses():
    """For ξ > 1, (U2) folds at z_s = -1/ξ: rays beyond it land on pixels of rays inside."""
    model = Omnidir(SIZE, np.array([1.5, 700.0, 700.0, 640.0, 512.0, 0.0, 0.0, 0.0, 0.0]))
    theta_fold = np.arccos(-1 / 1.5)
    assert model.theta_max == pytest.approx(theta_fold, abs=1e-12)
    assert np.degrees(model.theta_max) == pytest.approx(131.81, abs=0.01)
    th = theta_fold + 0.3
    outside = np.array([[np.sin(th), 0.0, np.cos(th)]])
    q_cv, _ = cv_project(model, outside)
    assert np.all(np.isfinite(q_cv))
    assert np.all(np.isnan(model.project(outside)))
    _, d_in = model.unproject(q_cv)
    theta_in = np.arccos(d_in[0, 2])
    assert theta_in < theta_fold - 0.1  # another, valid ray ...
    assert np.max(np.abs(model.project(d_in) - q_cv)) <= 1e-9  # ... has that pixel
    _, dq_dp, dq_dk = model.project_jacobians(outside)
    assert np.all(np.isnan(dq_dp)) and np.all(np.isnan(dq_dk))


def test_field_of_view_limits():
    # ξ <= 1: z_s > -ξ, the distortion monotone everywhere (k1 = k2 = 0)
    m = Omnidir(SIZE, np.array([0.8, 700.0, 700.0, 640.0, 512.0, 0.0, 0.0, 0.0, 0.0]))
    assert m.r_max == np.inf and np.degrees(m.theta_max) == pytest.approx(143.13, abs=0.01)
    # the radial distortion r (1 - 0.5 r²) folds at r = √(2/3) = 0.8165, before the sphere does
    assert radial_limit(-0.5, 0.0) == pytest.approx(np.sqrt(2 / 3), abs=1e-15)
    m = Omnidir(SIZE, np.array([0.8, 700.0, 700.0, 640.0, 512.0, -0.5, 0.0, 0.0, 0.0]))
    assert m.r_max == pytest.approx(0.8165, abs=1e-4)
    assert np.degrees(m.theta_max) == pytest.approx(69.63, abs=0.01)  # the lift (U5) of r = 0.8165
    assert np.all(np.isnan(m.project(np.array([[np.sin(m.theta_max + 1e-3), 0, np.cos(m.theta_max + 1e-3)]]))))
    assert np.all(np.isfinite(m.project(np.array([[np.sin(m.theta_max - 1e-3), 0, np.cos(m.theta_max - 1e-3)]]))))
    assert radial_limit(0.1, 0.01) == np.inf and radial_limit(0.0, -0.2) == pytest.approx(1.0, abs=1e-15)
    # ξ = 0 is a pinhole: nothing at or behind 90°
    m = Omnidir(SIZE, np.array([0.0, 700.0, 700.0, 640.0, 512.0, 0.0, 0.0, 0.0, 0.0]))
    assert m.theta_max == pytest.approx(np.pi / 2)
    assert np.all(np.isnan(m.project(np.array([[1.0, 0.0, 0.0], [1.0, 0.0, -0.1]]))))


def test_hand_computed_projections():
    # parabolic (ξ = 1), no distortion: the ray at 90° reaches radius 1 on the plane
    m = Omnidir(SIZE, np.array([1.0, 400.0, 300.0, 640.0, 512.0, 0.0, 0.0, 0.0, 0.0]))
    q = m.project(np.array([[2.0, 0.0, 0.0], [0.0, -3.0, 0.0]]))
    np.testing.assert_allclose(q, [[1040.0, 512.0], [640.0, 212.0]], rtol=0, atol=1e-12)
    # skew moves u by s m_d,y; ray at 45° with ξ = 1: m = sin45 / (cos45 + 1) = tan 22.5° = 0.41421
    m = Omnidir(SIZE, np.array([1.0, 400.0, 300.0, 2.0, 640.0, 512.0, 0.0, 0.0, 0.0, 0.0]), skew=True)
    q = m.project(np.array([[0.0, 1.0, 1.0]]))
    np.testing.assert_allclose(q, [[640.0 + 2.0 * 0.41421356, 512.0 + 300.0 * 0.41421356]], rtol=0, atol=1e-6)


def test_opencv_round_trip_and_skew_option():
    model = random_model(4, seed=5)
    assert model.param_names == ("xi", "fx", "fy", "s", "cx", "cy", "k1", "k2", "p1", "p2")
    assert model.options() == {"skew": True}
    back = Omnidir.from_opencv(model.image_size, model.K(), model.xi(), model.dist_coeffs())
    np.testing.assert_array_equal(back.params, model.params)
    assert back.options() == {"skew": True}
    plain = random_model(1, seed=6)
    assert plain.param_names == ("xi", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
    assert plain.K()[0, 1] == 0.0 and plain.options() == {"skew": False}
    again = Omnidir.from_opencv(plain.image_size, plain.K(), plain.xi(), plain.dist_coeffs())
    assert again.options() == {"skew": False}
    np.testing.assert_array_equal(again.params, plain.params)
    # a zero skew kept as a parameter (skew=True) projects exactly as without it
    kept = Omnidir.from_opencv(plain.image_size, plain.K(), plain.xi(), plain.dist_coeffs(), skew=True)
    p = field_of_view_points(plain, 100, seed=7)
    np.testing.assert_array_equal(kept.project(p), plain.project(p))
    with pytest.raises(ModelInputError, match="skew=True"):
        Omnidir.from_opencv(model.image_size, model.K(), model.xi(), model.dist_coeffs(), skew=False)


def test_bad_parameters_raise():
    good = Omnidir.example().params.copy()
    bad = good.copy()
    bad[0] = -0.1
    with pytest.raises(ModelInputError, match="xi"):
        Omnidir(SIZE, bad)
    bad = good.copy()
    bad[1] = 0.0
    with pytest.raises(ModelInputError, match="positive"):
        Omnidir(SIZE, bad)
    with pytest.raises(ModelInputError, match="skew"):
        Omnidir.from_values(SIZE, Omnidir.example().params_dict(), skew=True)
    with pytest.raises(ModelInputError, match="distortion D"):
        Omnidir.from_opencv(SIZE, Omnidir.example().K(), 1.0, np.zeros(5))
    with pytest.raises(ModelInputError, match="has no option"):
        Omnidir.from_values(SIZE, Omnidir.example().params_dict(), distortion=["k1"])
