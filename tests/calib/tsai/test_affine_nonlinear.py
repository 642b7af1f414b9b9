"""The affine method (§10.3) and the nonlinear method (§10.4) on synthetic truth and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.affine import LIMITATION, calibrate_affine
from rigcal.calib.errors import DegenerateInputError, InputError
from rigcal.calib.geometry import rotation_angle, rotation_from_rvec
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.nonlinear import (
    _rotation_and_derivatives,
    angles_from_rotation,
    calibrate_nonlinear,
    initial_from_tsai,
    rotation_opk,
)
from rigcal.calib.point_methods import calibrate_points
from rigcal.calib.tsai import Sensor, calibrate_views


def _cloud(rng, n=80):
    return rng.uniform(-0.15, 0.15, (n, 3))


def _pinhole(fx=810.0, fy=795.0, cx=331.0, cy=229.0, dist=()):
    return PinholeOpenCV((640, 480), np.r_[fx, fy, cx, cy, [0.0] * len(dist)] if not dist else
                         np.r_[fx, fy, cx, cy, list(dist.values())], distortion=tuple(dist))


def test_affine_noise_free_recovers_camera_pose_and_rays(synth):
    m = _pinhole()
    rng = np.random.default_rng(1)
    p = _cloud(rng)
    R = rotation_from_rvec([0.3, -0.25, 2.0])
    t = np.array([0.03, -0.02, 0.9])
    q = m.project(p @ R.T + t)
    r = calibrate_affine(p, q, (640, 480), Sensor(dx=0.01, dy=0.01), f=8.0)
    assert np.max(np.abs(r.K - m.K()) / m.K().max()) < 1e-10 and abs(r.skew) < 1e-8
    assert rotation_angle(r.T_cam_world[:3, :3].T @ R) < 1e-10
    assert np.max(np.abs(r.T_cam_world[:3, 3] - t)) < 1e-10
    assert r.rms_px < 1e-9 and r.limitation == LIMITATION
    # eq. 10.51: every ray passes through its world point; the origins are the camera centre
    o, d = r.rays(q)
    v = p - o
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    assert np.max(np.abs(v - d)) < 1e-10
    assert np.max(np.abs(o[0] - (-R.T @ t))) < 1e-10
    # the 12-coefficient form is independent of the nominal f (absorbed in S, eqs. 10.35-10.36)
    r2 = calibrate_affine(p, q, (640, 480), Sensor(dx=0.01, dy=0.01), f=3.0)
    assert np.max(np.abs(r2.P - r.P)) < 1e-8 * np.abs(r.P).max()


def test_affine_cannot_model_distortion_and_says_so():
    m = _pinhole(dist={"k1": -0.25, "k2": 0.08})
    rng = np.random.default_rng(2)
    p = _cloud(rng)
    R = rotation_from_rvec([0.2, 0.1, 0.0])
    q = m.project(p @ R.T + np.array([0.0, 0.0, 0.7]))
    cal = calibrate_points("affine", [(p, q)], (640, 480))
    assert cal.method == "affine" and "no lens distortion" in cal.extra["limitation"]
    assert cal.residuals.rms_px > 0.5  # what the unmodelled distortion costs


def test_affine_refuses_coplanar_points_and_several_views(synth):
    m = synth.truth_model()
    p = synth.board()
    T = synth.pose_looking_at(p, [0.5, -0.3, 0.1], 0.55)
    q = synth.observe(m, T, p)
    with pytest.raises(DegenerateInputError, match="not all in one plane"):
        calibrate_affine(p, q, synth.IMAGE)
    p3 = synth.three_planes()
    q3 = synth.observe(m, synth.pose_looking_at(p3, [0.5, -0.3, 0.1], 0.6), p3)
    with pytest.raises(InputError, match="one camera pose"):
        calibrate_points("affine", [(p3, q3), (p3, q3)], synth.IMAGE)


def test_euler_angles_round_trip_and_derivatives():
    for ang in ([0.1, -0.4, 2.0], [-1.0, 0.3, -2.5], [0.0, 0.0, 0.0]):
        R = rotation_opk(*ang)
        assert abs(np.linalg.det(R) - 1) < 1e-14 and np.allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.allclose(angles_from_rotation(R), ang, atol=1e-12)
        assert abs(R[2, 0] - np.sin(ang[1])) < 1e-15  # r_zx = sin φ
        _, *dR = _rotation_and_derivatives(*ang)
        for k in range(3):
            e = np.zeros(3)
            e[k] = 1e-6
            fd = (rotation_opk(*(np.array(ang) + e)) - rotation_opk(*(np.array(ang) - e))) / 2e-6
            assert np.max(np.abs(fd - dR[k])) < 1e-9


def _views(synth, m, n=4):
    p = synth.board()
    poses = ([0.5, -0.3, 0.1], [-0.4, 0.2, 0.05], [0.1, 0.5, -0.1], [-0.3, -0.45, 0.2])[:n]
    views, Ts = [], []
    for rv in poses:
        T = synth.pose_looking_at(p, rv, 0.55)
        views.append((p, synth.observe(m, T, p)))
        Ts.append(T)
    return views, Ts


def test_nonlinear_from_tsai_is_exact_on_tsai_data(synth):
    m = synth.truth_model(sx=1.006, cx=330.0, cy=241.0)
    views, Ts = _views(synth, m)
    tr = calibrate_views(views, synth.IMAGE, synth.SENSOR)
    nl = calibrate_nonlinear(views, synth.IMAGE, synth.SENSOR, start=initial_from_tsai(tr.model, tr.T_cam_world,
                                                                                         synth.SENSOR))
    # Tsai's model is the §10.4 model with κ2 = κ3 = 0: the optimum is the truth
    v = nl.intrinsics
    assert abs(v["f"] - 8.0) / 8.0 < 1e-8 and abs(v["kappa1"] - 2e-3) / 2e-3 < 1e-6
    assert abs(v["kappa2"]) < 1e-9 and abs(v["sx"] - 1.006) < 1e-9
    assert np.allclose(nl.principal_point_px, (330.0, 241.0), atol=1e-7)
    assert max(np.max(np.abs(a - b)) for a, b in zip(nl.T_cam_world, Ts)) < 1e-9
    assert nl.rms_px < 1e-8 and nl.reprojection_rms_px < 1e-8


def test_nonlinear_jacobian_against_central_differences(synth):
    # the analytic Jacobian drives the fit: compare the fitted optimum of a perturbed start with
    # finite differences of the residuals at a generic point
    m = synth.truth_model(sx=1.006, cx=330.0, cy=241.0)
    views, _ = _views(synth, m, 2)
    from rigcal.calib import nonlinear as nlm

    captured = {}
    orig = nlm.solve_least_squares

    def spy(fun, x0, **kw):
        captured["fun"], captured["x0"] = fun, x0
        return orig(fun, x0, **kw)

    nlm.solve_least_squares = spy
    try:
        tr = calibrate_views(views, synth.IMAGE, synth.SENSOR)
        st = initial_from_tsai(tr.model, tr.T_cam_world, synth.SENSOR)
        st[0].update(kappa2=1e-5, kappa3=-1e-7, xp=0.02, yp=-0.01)
        calibrate_nonlinear(views, synth.IMAGE, synth.SENSOR, start=st)
    finally:
        nlm.solve_least_squares = orig
    fun, x0 = captured["fun"], captured["x0"]
    _, J = fun(x0)
    J = J.toarray()
    for k in range(x0.size):
        h = 1e-6 * max(1.0, abs(x0[k])) if k >= 7 or k == 0 else max(1e-9, 1e-4 * abs(x0[k]))
        e = np.zeros_like(x0)
        e[k] = h
        fd = (fun(x0 + e)[0] - fun(x0 - e)[0]) / (2 * h)
        assert np.max(np.abs(fd - J[:, k])) < 1e-5 * max(np.max(np.abs(J[:, k])), 1e-9), k


def test_nonlinear_from_the_texts_initial_conditions(synth):
    # the text's start (ω = φ = κ = 0, p from the target, f the lens' focal length) on a camera that
    # looks roughly straight at the target, its axes parallel to the target's
    m = synth.truth_model()
    p = synth.board()
    T = synth.pose_looking_at(p, [0.12, -0.1, 0.05], 0.55)
    q = synth.observe(m, T, p)
    nl = calibrate_nonlinear([(p, q)], synth.IMAGE, synth.SENSOR, focal_length=7.0, radial_terms=1)
    assert nl.start == "initial-conditions" and "xp" not in nl.free  # one plane: the centre is held
    assert abs(nl.intrinsics["f"] - 8.0) / 8.0 < 1e-7 and abs(nl.intrinsics["kappa1"] - 2e-3) / 2e-3 < 1e-6
    assert np.max(np.abs(nl.T_cam_world[0] - T)) < 1e-8
    with pytest.raises(InputError, match="initial conditions"):
        calibrate_nonlinear([(p, q)], synth.IMAGE, synth.SENSOR)
