"""Stereo calibration on the simulated head (exact truth, 0.2 px corner noise): accuracy,
honest σ of the rig transform, the approaches, and the refusals that say what to capture."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError
from rigcal.calib.geometry import invert_T, make_T, rotation_angle, rotation_from_rvec, rvec_from_rotation
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.stereo import calibrate_stereo

KEEP = CalibrationOptions(outliers="keep")


def _rig_errors(cal, truth):
    T = invert_T(cal.cameras["cam1"].T_rig_cam)
    err = np.r_[rvec_from_rotation(T[:3, :3] @ truth[:3, :3].T), T[:3, 3] - truth[:3, 3]]
    return T, err, np.asarray(cal.extra["sigma_rig"]["cam1"])


def test_rig_transform_to_a_twentieth_of_a_degree(sim_rig):
    rng = np.random.default_rng(7)
    dets = sim_rig.observe(sim_rig.free_poses(rng, 80), rng)
    r = calibrate_stereo(dets, sim_rig.sizes, KEEP, holdout_every=0, approaches=False)
    truth = sim_rig.truth_T_c1_c0()
    rot_err = np.degrees(rotation_angle(r.T_c1_c0[:3, :3] @ truth[:3, :3].T))
    B_true = np.linalg.norm(truth[:3, 3])
    assert rot_err <= 0.05
    assert abs(r.baseline_m / B_true - 1) <= 0.001
    assert abs(r.baseline_m - B_true) < 3 * r.sigma_baseline_m
    _, err, sig = _rig_errors(r.calibration, truth)
    assert np.all(np.abs(err / sig) < 3.5), err / sig
    q = r.quality
    # exact models: the epipolar distance is the corner noise projected across the line
    assert q.epipolar_mean_px == pytest.approx(0.2 * np.sqrt(2) * np.sqrt(2 / np.pi), rel=0.15)
    assert q.length.rms_m < 0.001 and q.length.rel_rms < 0.01  # triangulation noise at 0.4–0.7 m


def _standardised_rig_errors(sim_rig, seeds: int) -> np.ndarray:
    truth = sim_rig.truth_T_c1_c0()
    z = []
    for seed in range(seeds):
        rng = np.random.default_rng(100 + seed)
        dets = sim_rig.observe(sim_rig.free_poses(rng, 20), rng)
        _, err, sig = _rig_errors(calibrate_rig(dets, sim_rig.sizes, KEEP), truth)
        z.append(err / sig)
    return np.array(z)  # (seeds, rx ry rz tx ty tz)


def test_sigma_of_the_rig_is_honest_over_seeds(sim_rig):
    z = _standardised_rig_errors(sim_rig, 8)
    assert np.mean(np.abs(z) <= 3.0) >= 0.95, z
    assert 0.6 < z.std() < 1.5, z.std()


@pytest.mark.slow
def test_sigma_of_the_rig_is_honest_over_many_seeds(sim_rig):
    z = _standardised_rig_errors(sim_rig, 40)
    assert np.mean(np.abs(z) <= 3.0) >= 0.98, z
    assert 0.8 < z.std() < 1.2, z.std()
    assert np.all((z.std(axis=0) > 0.6) & (z.std(axis=0) < 1.5)), z.std(axis=0)


def test_the_approaches_recover_the_baseline(sim_rig):
    rng = np.random.default_rng(8)
    dets = sim_rig.observe(sim_rig.free_poses(rng, 16), rng)
    r = calibrate_stereo(dets, sim_rig.sizes, KEEP)
    B_true = np.linalg.norm(sim_rig.truth_T_c1_c0()[:3, 3])
    for name, a in r.approaches.items():
        assert abs(a.baseline_m / B_true - 1) < 0.005, name
        assert np.degrees(a.rotation_diff_rad) < 0.3, name
    assert r.quality.held_out and r.quality.epipolar_views == ["3", "7", "11", "15"]


def test_parallel_boards_are_refused(sim_rig):
    rng = np.random.default_rng(9)
    R = rotation_from_rvec([0.2, 0.1, 0.0])
    poses = [make_T(R @ rotation_from_rvec([0, 0, a]), [x, y, z] - R @ sim_rig.centre)
             for a, x, y, z in zip(rng.uniform(-0.5, 0.5, 8), rng.uniform(0, 0.1, 8), rng.uniform(-0.05, 0.05, 8),
                                   rng.uniform(0.45, 0.8, 8))]
    dets = sim_rig.observe(poses, rng)
    with pytest.raises(DegenerateInputError, match=r"parallel.*tilted 20–40° about different axes"):
        calibrate_stereo(dets, sim_rig.sizes, KEEP)


def test_too_few_shared_views_are_refused(sim_rig):
    rng = np.random.default_rng(10)
    dets = sim_rig.observe(sim_rig.free_poses(rng, 8), rng)
    for v in list(dets["cam1"])[2:]:
        del dets["cam1"][v]
    with pytest.raises(DegenerateInputError, match="only 2 views are seen by both cam0 and cam1.*capture views"):
        calibrate_stereo(dets, sim_rig.sizes, KEEP)



def test_fisheye_head_beyond_ninety_degrees(sim_fisheye_rig):
    """The simulated fisheye sees beyond 90° at its image corners, where OpenCV's fisheye
    rectification may shrink f' towards zero; rectify_any then falls back to Bouguet's
    rotations with the mean K (eq. S3). Either way the corners land on common rows."""
    rig = sim_fisheye_rig
    rng = np.random.default_rng(11)
    poses = rig.free_poses(rng, 20)
    for T in poses:
        T[2, 3] -= 0.25  # the fisheye head's working distance is 0.15–0.45 m
    dets = rig.observe(poses, rng)
    r = calibrate_stereo(dets, rig.sizes, CalibrationOptions(model="kannala-brandt", outliers="keep"),
                         approaches=False)
    truth = rig.truth_T_c1_c0()
    assert np.degrees(rotation_angle(r.T_c1_c0[:3, :3] @ truth[:3, :3].T)) < 0.05
    assert abs(r.baseline_m / np.linalg.norm(truth[:3, 3]) - 1) < 0.002
    m0 = r.calibration.cameras["cam0"].model
    assert r.rectification.P0[0, 0] > 0.2 * m0.param("fx")
    # |v0 − v1| of Gaussian noise 0.2 px in each of the four coordinates: mean 0.2·√2·√(2/π)
    assert r.quality.row_mean_px == pytest.approx(0.2 * np.sqrt(2) * np.sqrt(2 / np.pi), rel=0.3)


def test_unit_baseline_then_absolute_orientation_gives_the_baseline(sim_rig):
    """§10.5 approach 2 on exact corners: unit baseline, then scale and frame from the board."""
    from rigcal.calib.stereo import conjugate_pairs, orient_to_world

    rng = np.random.default_rng(12)
    poses = sim_rig.free_poses(rng, 3)
    dets = sim_rig.observe(poses, rng, noise=0.0)
    (m0, _), (m1, _) = sim_rig.world.cameras.values()
    truth = sim_rig.truth_T_c1_c0()
    B = np.linalg.norm(truth[:3, 3])
    unit = truth.copy()
    unit[:3, 3] /= B
    p = conjugate_pairs(dets["cam0"], dets["cam1"])[0]
    sim = orient_to_world(m0, m1, unit, p.q0, p.q1, p.p_board)
    assert sim.scale == pytest.approx(B, rel=1e-9)
    assert sim.rms < 1e-9
    # the similarity maps camera 0 (the rig) into the board frame: its centre lands where the truth has it
    assert np.allclose(sim.apply(np.zeros((1, 3)))[0], invert_T(poses[p.view])[:3, 3], atol=1e-9)
