"""The affine bundle: the maximum-likelihood plane at infinity after eq. 20."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.errors import SolverError
from rigcal.calib.selfcal import SelfCalOptions, self_calibrate
from rigcal.calib.selfcal.affine_bundle import affine_bundle, affine_start

SIZE = (512, 512)


def _affine_problem(rng: np.random.Generator, n_pos: int = 4, n_pts: int = 40):
    """A projective frame with plane at infinity A, motions H_0j = H_PA⁻¹ (M t; 0 1) H_PA with
    det M = 1, points y ahead of the left camera, and their exact left/right pixels."""
    P2 = np.column_stack([np.eye(3) + 0.05 * rng.normal(size=(3, 3)), [1.0, 0.1, 0.05]])
    A = np.concatenate([0.2 * rng.normal(size=3), [1.0]])
    H_PA = np.eye(4)
    H_PA[3, :3] = A[:3]
    M = [np.eye(3)]
    t = [np.zeros(3)]
    for _ in range(1, n_pos):
        m = np.eye(3) + 0.15 * rng.normal(size=(3, 3))
        M.append(m / np.cbrt(np.linalg.det(m)))
        t.append(0.3 * rng.normal(size=3))
    y = np.column_stack([rng.uniform(-1, 1, (n_pts, 2)), rng.uniform(4, 6, n_pts)])
    track = np.repeat(np.arange(n_pts), n_pos)
    pos = np.tile(np.arange(n_pos), n_pts)
    Z = np.einsum("nij,nj->ni", np.array(M)[pos], y[track]) + np.array(t)[pos]
    ql = Z[:, :2] / Z[:, 2:3]
    W = np.column_stack([Z, np.ones(len(Z))]) @ (P2 @ np.linalg.inv(H_PA)).T
    qr = W[:, :2] / W[:, 2:3]
    H0 = []
    for m, tt in zip(M, t, strict=True):
        Aj = np.eye(4)
        Aj[:3, :3], Aj[:3, 3] = m, tt
        H0.append(np.linalg.inv(H_PA) @ Aj @ H_PA)
    X = np.column_stack([y, np.ones(n_pts)]) @ np.linalg.inv(H_PA).T
    return P2, A, np.array(M), np.array(t), y, track, pos, ql, qr, np.array(H0), X


def test_exact_data_from_a_wrong_plane_recovers_the_plane_and_the_affine_motions():
    P2, A, M, t, y, track, pos, ql, qr, H0, X = _affine_problem(np.random.default_rng(3))
    A0 = A + np.array([0.03, -0.02, 0.04, 0.0])  # eq. 20's answer, off by a few per cent
    aff = affine_bundle(P2, track, pos, ql, qr, A0, H0, X)
    assert np.allclose(aff.A, A, atol=1e-9)
    assert np.allclose(aff.M, M, atol=1e-8)
    assert np.allclose(aff.t, t, atol=1e-8)
    assert np.abs(aff.residuals).max() < 1e-9
    assert np.allclose(np.linalg.det(aff.M), 1.0)
    G = aff.infinite_homography(1, 3)
    assert np.allclose(G, M[3] @ np.linalg.inv(M[1]), atol=1e-8)


def test_the_start_puts_the_motions_and_points_in_the_affine_frame_of_the_plane():
    P2, A, M, t, y, *_, H0, X = _affine_problem(np.random.default_rng(4))
    Ms, ts, ys = affine_start(2.0 * A, H0, X)  # any scale of A
    assert np.allclose(Ms, M, atol=1e-12) and np.allclose(ts, t, atol=1e-12)
    assert np.allclose(ys, y, atol=1e-12)


def test_a_plane_that_a_motion_does_not_keep_is_refused_at_the_start():
    *_, H0, X = _affine_problem(np.random.default_rng(5))
    with pytest.raises(SolverError, match="moves the plane at infinity"):
        affine_start(np.array([0.0, 0.0, 0.0, 1.0]), [np.eye(4), np.diag([1.0, 1.0, 1.0, 0.0])], X)


def test_at_half_a_pixel_the_affine_bundle_lowers_the_linear_intrinsics_errors(sim):
    """The linear K (eq. 22 on) of the refined plane against that of eq. 20 alone (the paper's chain
    with reweighting, consecutive motions, no other bundle), 5 general and
    6 planar motions of the three-face object, 12 seeded trials each: smaller median error."""
    err = {True: [], False: []}
    for kind, n in (("general", 5), ("planar", 6)):
        for seed in range(12):
            views, rig, _ = sim.views_of(kind, n, 0.5, seed=700 + seed)
            K_true = rig.cameras["cam0"][0].K()
            for refine in (True, False):
                r = self_calibrate(views, SIZE, SIZE, SelfCalOptions.for_chain(
                    "paper", robust=False, reweight=True, affine_bundle=refine))
                d = np.array([r.K_left[0, 0] - K_true[0, 0], r.K_left[1, 1] - K_true[1, 1],
                              r.K_left[0, 2] - K_true[0, 2], r.K_left[1, 2] - K_true[1, 2]])
                err[refine].append(np.mean(np.abs(d)) / K_true[0, 0] * 100)
    refined, eq20 = np.median(err[True]), np.median(err[False])
    assert refined < 0.85 * eq20  # 0.76 seen
    assert np.mean(np.array(err[True]) < np.array(err[False])) > 0.55  # 16 of 24 seen
