"""The structured bundle solver (poses eliminated by a Schur complement) reaches the optimum of the
general sparse solver, with the same σ and covariance, for one camera and for a rig.

Equality is asked to 1e-6 relative, or, for parameters near zero (p1, p2, k3, whose relative
difference means nothing), to 5e-6 σ: the cost ½Σr² resolves a parameter only to about
√(ε M) σ ≈ 1e-6 σ in double precision (ε = 2.2e-16, M ≈ 3000 residuals), so two solvers
that stop where the cost stops falling may differ by that much and no more.
"""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.bundle import BoardObservation, bundle_adjust
from rigcal.calib.errors import InputError
from rigcal.calib.geometry import T_from_rvec_tvec, invert_T
from rigcal.calib.init import pose_from_rays
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig, initial_model
from rigcal.calib.schur import Linearization, ResidualFamily, SchurLayout, solve_least_squares_schur

from .test_bundle import SIZE, board, observe, opencv_calibrate, random_views


def _truth() -> PinholeOpenCV:
    return PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                                p1=0.0008, p2=-0.0004, k3=-0.015))


def _start(dets, cam="cam0"):
    m0 = initial_model("pinhole-opencv", {}, SIZE, list(dets.values()))
    poses = {v: pose_from_rays(m0, d.q, d.p_board) for v, d in dets.items()}
    obs = [BoardObservation(cam, v, d.ids, d.q, d.p_board) for v, d in dets.items()]
    return m0, poses, obs


def _assert_same_optimum(a, b, cams):
    for c in cams:
        pa, pb = a.models[c].params, b.models[c].params
        sb = np.array([b.sigma[c][n] for n in a.sigma[c]])
        sa = np.array([a.sigma[c][n] for n in a.sigma[c]])
        free = [a.models[c].param_names.index(n) for n in a.sigma[c]]
        d = np.abs(pa - pb)
        ok = d[free] <= np.maximum(1e-6 * np.abs(pb[free]), 5e-6 * sb)
        assert ok.all(), f"{c}: {dict(zip(a.sigma[c], d[free] / sb))} σ"
        np.testing.assert_allclose(sa, sb, rtol=1e-6)
    assert abs(a.rms_total_px - b.rms_total_px) <= 1e-9
    for c in cams:
        assert abs(a.rms_px[c] - b.rms_px[c]) <= 1e-9
    np.testing.assert_allclose(a.lsq.covariance, b.lsq.covariance, rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(b.lsq.covariance)))
    for v in b.T_rig_board:
        np.testing.assert_allclose(a.T_rig_board[v], b.T_rig_board[v], atol=1e-9)


def test_one_camera_same_optimum_sigma_and_covariance_as_the_sparse_solver():
    rng = np.random.default_rng(7)
    P = board()
    dets = observe(_truth(), random_views(rng, 20, P), P, rng, 0.3)
    m0, poses, obs = _start(dets)
    a = bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, outliers="keep", solver="schur")
    b = bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, outliers="keep", solver="sparse")
    _assert_same_optimum(a, b, ["cam0"])
    assert a.lsq.jacobian is None and a.lsq.converged
    # the fit itself: 0.3 px noise per coordinate gives an RMS corner error near 0.3·√2
    assert a.rms_total_px == pytest.approx(0.3 * np.sqrt(2), rel=0.05)


def test_tied_aspect_fixed_parameter_huber_loss_and_outlier_rejection_as_the_sparse_solver():
    rng = np.random.default_rng(5)
    P = board()
    dets = observe(_truth(), random_views(rng, 15, P), P, rng, 0.2, float32=False)
    dets[3].q[10] += [4.0, -3.0]
    dets[8].q[40] += [-5.0, 2.0]
    m0, poses, obs = _start(dets)
    p = m0.params.copy()
    p[1] = 1.003 * p[0]  # a tie holds fy − 1.003 fx at its start value: start on the tie
    m0 = m0.with_params(p)
    kw = dict(free={"cam0": ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"]},
              ties={"cam0": {"fy": ("fx", 1.003)}}, outliers="reject", loss="huber", loss_scale_px=1.0)
    a = bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, solver="schur", **kw)
    b = bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, solver="sparse", **kw)
    _assert_same_optimum(a, b, ["cam0"])
    assert {(o[1], o[2]) for o in a.outliers} == {(3, 10), (8, 40)} == {(o[1], o[2]) for o in b.outliers}
    fx, fy = a.models["cam0"].param("fx"), a.models["cam0"].param("fy")
    assert fy == pytest.approx(1.003 * fx, rel=1e-12) and a.models["cam0"].param("k3") == 0.0


def test_rig_with_views_seen_by_one_camera_as_the_sparse_solver():
    """Two cameras; camera 1 misses some views and some corners: ragged boxes, shared poses."""
    rng = np.random.default_rng(3)
    m0 = PinholeOpenCV.from_values(SIZE, dict(fx=900, fy=900, cx=640, cy=400, k1=-0.1, k2=0.02, p1=0, p2=0, k3=0))
    m1 = PinholeOpenCV.from_values(SIZE, dict(fx=905, fy=904, cx=630, cy=405, k1=-0.12, k2=0.03, p1=0, p2=0, k3=0))
    T_rig_cam1 = T_from_rvec_tvec(np.r_[0.01, -0.03, 0.005], np.r_[0.10, 0.002, -0.001])
    P = board()
    Ts = random_views(rng, 14, P)
    d0 = observe(m0, Ts, P, rng, 0.2)
    d1 = observe(m1, [invert_T(T_rig_cam1) @ T for T in Ts], P, rng, 0.2)
    for v in (0, 4, 9):
        d1[v].ids, d1[v].q, d1[v].p_board = d1[v].ids[7:], d1[v].q[7:], d1[v].p_board[7:]
    del d1[2], d0[5]
    # start: each camera's truth perturbed, the rig transform and poses slightly off
    s0 = m0.with_params(m0.params * (1 + 0.01 * rng.standard_normal(m0.params.size)))
    s1 = m1.with_params(m1.params * (1 + 0.01 * rng.standard_normal(m1.params.size)))
    T1 = T_from_rvec_tvec(np.r_[0.012, -0.028, 0.004], np.r_[0.098, 0.0, 0.0])
    poses = {v: T_from_rvec_tvec(np.r_[0.002, -0.001, 0.001], np.r_[0.001, 0.0, -0.002]) @ T
             for v, T in enumerate(Ts)}
    obs = ([BoardObservation("cam0", v, d.ids, d.q, d.p_board) for v, d in d0.items()]
           + [BoardObservation("cam1", v, d.ids, d.q, d.p_board) for v, d in d1.items()])
    args = ({"cam0": s0, "cam1": s1}, {"cam0": np.eye(4), "cam1": T1}, poses, obs)
    a = bundle_adjust(*args, outliers="keep", solver="schur")
    b = bundle_adjust(*args, outliers="keep", solver="sparse")
    _assert_same_optimum(a, b, ["cam0", "cam1"])
    np.testing.assert_allclose(a.T_rig_cam["cam1"], b.T_rig_cam["cam1"], atol=1e-10)
    np.testing.assert_allclose(a.sigma_rig["cam1"], b.sigma_rig["cam1"], rtol=1e-6)
    # and it is the rig that was simulated: 0.2 px on 14 views puts the baseline within 0.3 mm
    assert abs(np.linalg.norm(a.T_rig_cam["cam1"][:3, 3]) - 0.1) < 3e-4


def test_calibration_reaches_opencv_at_100_views_with_its_sigma():
    """The default (structured) path against cv2.calibrateCameraExtended on the same 100 views."""
    rng = np.random.default_rng(11)
    P = board()
    dets = observe(_truth(), random_views(rng, 100, P), P, rng, 0.3)
    cal = calibrate_rig({"cam0": dets}, {"cam0": SIZE}, CalibrationOptions(outliers="keep"))
    cam = cal.cameras["cam0"]
    rms, K, dist, sd = opencv_calibrate(dets, 0)
    ref = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist[:5]]
    sig = np.array([cam.sigma[n] for n in cam.model.param_names])
    got = cam.model.params
    assert np.all(np.abs(got - ref) <= np.maximum(1e-6 * np.abs(ref), 1e-3 * sig)), (got - ref) / sig
    assert abs(cam.rms_px - rms) <= 1e-6
    np.testing.assert_allclose(sig, np.r_[sd[:4], sd[4:9]], rtol=1e-3)


def test_covariance_is_the_intrinsic_block_of_the_inverse_normal_matrix():
    """σ² (JᵀJ)⁻¹ restricted to the intrinsics, from the full Jacobian at the optimum, densely."""
    rng = np.random.default_rng(2)
    P = board()
    dets = observe(_truth(), random_views(rng, 6, P), P, rng, 0.3, float32=False)
    m0, poses, obs = _start(dets)
    a = bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, outliers="keep", solver="schur")
    b = bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, outliers="keep", solver="sparse")
    J = b.lsq.jacobian.toarray()  # (840, 9 + 36) at the sparse optimum
    r = b.lsq.residuals
    full = float(r @ r) / (J.shape[0] - J.shape[1]) * np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(a.lsq.covariance, full[:9, :9], rtol=1e-5)
    assert a.lsq.covariance.shape == (9, 9) and np.isnan(a.lsq.sigma[9:]).all()


def test_linear_problem_gives_the_least_squares_solution_and_its_covariance():
    """r = Ja a + Jb_v b_v − y: the solver's optimum and covariance are those of lstsq."""
    rng = np.random.default_rng(0)
    O, L, G = 8, 5, 3
    Ja = rng.normal(size=(O, L, 2, G))
    Jb = rng.normal(size=(O, L, 2, 6))
    truth = rng.normal(size=G + 6 * O)
    y = (np.einsum("olkg,g->olk", Ja, truth[:G])
         + np.einsum("olkj,oj->olk", Jb, truth[G:].reshape(O, 6)) + 0.01 * rng.normal(size=(O, L, 2)))

    def res(x):
        return [np.einsum("olkg,g->olk", Ja, x[:G]) + np.einsum("olkj,oj->olk", Jb, x[G:].reshape(O, 6)) - y]

    layout = SchurLayout(G, O, 6, [ResidualFamily(np.arange(G), np.arange(O), np.ones((O, L), dtype=bool))])
    J_fam = np.concatenate([Ja, Jb], axis=3)
    out = solve_least_squares_schur(res, lambda x: [Linearization(res(x)[0], J_fam)], np.zeros(G + 6 * O), layout)
    # the dense Jacobian, rows corner by corner
    J = np.zeros((O * L * 2, G + 6 * O))
    J[:, :G] = Ja.reshape(-1, G)
    for o in range(O):
        J[o * 2 * L:(o + 1) * 2 * L, G + 6 * o:G + 6 * o + 6] = Jb[o].reshape(-1, 6)
    x_ls = np.linalg.lstsq(J, y.reshape(-1), rcond=None)[0]
    np.testing.assert_allclose(out.x, x_ls, rtol=1e-8, atol=1e-10)
    rr = J @ x_ls - y.reshape(-1)
    cov = float(rr @ rr) / (J.shape[0] - J.shape[1]) * np.linalg.inv(J.T @ J)[:G, :G]
    np.testing.assert_allclose(out.covariance, cov, rtol=1e-8)


def test_unknown_solver_is_refused_by_name():
    m = _truth()
    with pytest.raises(InputError, match="solver must be 'schur' or 'sparse'"):
        bundle_adjust({"cam0": m}, {"cam0": np.eye(4)}, {}, [], solver="dense")


def test_trial_steps_evaluated_by_the_linearization_follow_the_same_path():
    """r = a0 exp(a1 t) + B b_v − y (B fixed random), nonlinear in a: evaluating each trial step by
    ``linearize`` (and keeping its Jacobian) or by ``residuals`` gives the same iterates bit for bit."""
    rng = np.random.default_rng(2)
    O, L = 6, 7
    t = rng.uniform(0.0, 1.0, (O, L, 2))
    basis = rng.normal(size=(O, L, 2, 6))
    a_true, b_true = np.array([1.5, -0.8]), rng.normal(0.0, 0.1, (O, 6))
    y = a_true[0] * np.exp(a_true[1] * t) + np.einsum("olkj,oj->olk", basis, b_true) + 0.01 * rng.normal(size=t.shape)

    def res(x):
        b = x[2:].reshape(O, 6)
        return [x[0] * np.exp(x[1] * t) + np.einsum("olkj,oj->olk", basis, b) - y]

    def lin(x):
        e = np.exp(x[1] * t)
        J = np.concatenate([e[..., None], (x[0] * t * e)[..., None], basis], axis=3)
        return [Linearization(res(x)[0], J)]

    layout = SchurLayout(2, O, 6, [ResidualFamily(np.arange(2), np.arange(O), np.ones((O, L), dtype=bool))])
    x0 = np.r_[1.0, 0.0, np.zeros(6 * O)]
    a = solve_least_squares_schur(res, lin, x0, layout, trial_jacobians=True)
    b = solve_least_squares_schur(res, lin, x0, layout, trial_jacobians=False)
    assert a.converged and a.iterations == b.iterations >= 3
    np.testing.assert_array_equal(a.x, b.x)
    assert a.cost_history == b.cost_history
    np.testing.assert_allclose(a.x[:2], a_true, atol=0.05)


def test_rotations_and_left_jacobians_of_all_poses_match_the_geometry_functions():
    """From 3 rad down to 0, through the series' switch at 10⁻² rad: R to 1e-15, J_l to 1e-14
    (the geometry function's own cancellation below 10⁻³ rad is larger, so 1e-12 there)."""
    from rigcal.calib.bundle import _rotations_and_left_jacobians
    from rigcal.calib.geometry import left_jacobians_so3, rotations_from_rvecs

    rng = np.random.default_rng(1)
    for angle, tol_j in ((3.0, 1e-14), (1.0, 1e-14), (0.0101, 1e-14), (0.0099, 1e-14), (1e-3, 1e-12),
                         (1e-9, 1e-14), (0.0, 0.0)):
        axis = rng.normal(size=(20, 3))
        rv = axis / np.linalg.norm(axis, axis=1, keepdims=True) * angle
        R, Jl = _rotations_and_left_jacobians(rv)
        assert np.abs(R - rotations_from_rvecs(rv)).max() <= 1e-15
        assert np.abs(Jl - left_jacobians_so3(rv)).max() <= tol_j
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-15)
