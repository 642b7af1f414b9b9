"""The hand-eye check ``handeye_residual``: the corners' residual with the turntable model imposed
(eq. H2) against the camera-only fit, an F test of the commanded motions, on simulated sweeps with
exact projections and independent Gaussian noise (0.05 px), where F follows F(k, n − p)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import f as f_dist

from rigcal.app.methods.board import model_options
from rigcal.calib.bundle import BoardObservation
from rigcal.calib.handeye import (
    SHARED_VIEW_ERROR_ALLOWANCE,
    STAGE_TEST_FALSE_ALARM,
    fit_stage_axis,
    free_pose_rss,
    linear_stage_check,
    stage_constraint_check,
)
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.testing.synthetic_sweeps import synthetic_sweep


def _check(step_error_deg: float, seed: int):
    _, dets, sizes, commanded = synthetic_sweep(step_deg=10.0, step_error_deg=step_error_deg, seed=seed)
    name, opts = model_options("pinhole")
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model=name, model_options=opts, outliers="keep"))
    index = {v.name: i for i, v in enumerate(cal.views)}
    T_rig_board = {index[v.name]: v.T_rig_board for v in cal.views}
    obs = [BoardObservation(c, index[v], d.ids, d.q, d.p_board)
           for c, ds in dets.items() for v, d in ds.items() if v in index and len(d) >= 6]
    models = {c: r.model for c, r in cal.cameras.items()}
    T_rig_cam = {c: r.T_rig_cam for c, r in cal.cameras.items()}
    axis = fit_stage_axis(models, T_rig_cam, obs, {index[v]: commanded[v] for v in index}, T_rig_board)
    rss, n = free_pose_rss(models, T_rig_cam, T_rig_board, obs)
    k = 6 * axis.constrained_views - 10
    return stage_constraint_check(rss, axis.rss_px2, n, axis.parameter_count, k), k, n - axis.parameter_count - k


@pytest.fixture(scope="module")
def clean():
    return _check(0.0, seed=0)


def test_a_stage_that_moved_as_commanded_passes_with_f_near_one(clean):
    c, k, dof = clean
    assert k == 6 * 11 - 10 and c.name == "handeye_residual" and c.unit == "F"
    # independent noise: F follows F(56, 2990); seed 0 gives 1.04, its 0.1 % .. 99.9 % range is 0.51 .. 1.70
    assert f_dist.isf(0.999, k, dof) < c.value < f_dist.isf(STAGE_TEST_FALSE_ALARM, k, dof)
    assert c.limit == pytest.approx(SHARED_VIEW_ERROR_ALLOWANCE * f_dist.isf(STAGE_TEST_FALSE_ALARM, k, dof))
    assert c.passed and not c.advisory and c.action == "" and "agree with" in c.detail


def test_a_stage_that_turns_two_hundredths_too_far_per_step_fails(clean):
    c, k, _ = _check(0.02, seed=0)
    # 0.02° per step accumulates to 0.2° over the sweep; the stage model cannot follow it: F = 66.5, limit 5.09
    assert not c.passed and c.value > 10 * c.limit and c.value > 20 * clean[0].value
    assert "disagree with" in c.detail and "steps per unit" in c.action and "backlash" in c.action


def test_the_statistic_is_the_extra_sum_of_squares_ratio():
    c = stage_constraint_check(100.0, 130.0, 1010, 10, 30)  # σ̂² = 100 / 970, ΔRSS / k = 1
    assert c.value == pytest.approx(9.7) and not c.passed
    assert math.isfinite(c.limit) and c.limit == pytest.approx(3.0 * f_dist.isf(1e-3, 30, 970))


def test_too_few_poses_to_test_is_a_failure_that_says_so():
    c = stage_constraint_check(1.0, 1.0, 40, 30, 10)
    assert not c.passed and math.isnan(c.value) and "could not be tested" in c.detail and "more poses" in c.action


# --- linear stage axes (eq. H3) ---------------------------------------------------------------

def _linear_stage(backlash_m: float, seed: int = 4):
    """The simulated stereo rig's board carried by an X-Z stage through 12 positions (back and
    forth on X), corners projected exactly plus 0.05 px noise; the X axis loses ``backlash_m`` on
    every reversal. Board poses from the corners with the cameras held (the camera-only fit's)."""
    from rigcal.calib.bundle import bundle_adjust
    from rigcal.calib.geometry import make_T
    from rigcal.drivers.sim.world import turntable_stereo_world

    world = turntable_stereo_world(seed=seed)
    rng = np.random.default_rng(seed)
    T0 = world.T_rig_board(0.0)
    dirs = np.array([[0.999, 0.03, -0.02], [0.02, 0.0, 1.0]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    x = np.array([0.0, 0.02, 0.04, 0.01, -0.03, -0.01, 0.03, -0.04, 0.0, 0.02, -0.02, 0.04])
    z = np.tile([0.0, 0.03, -0.02], 4)
    S = np.c_[x, z]
    true_x, last = x.copy(), 0.0
    for i in range(1, len(x)):  # the carriage stops short by the backlash after every reversal
        d = np.sign(x[i] - x[i - 1])
        true_x[i] = x[i] - (backlash_m * d if d and d != last else 0.0)
        last = d or last
    ids, p_board = world.target.corners()
    models = {c: m for c, (m, _) in world.cameras.items()}
    T_rig_cam = {c: T for c, (_, T) in world.cameras.items()}
    obs, truth = [], {}
    for k in range(len(x)):
        T = make_T(np.eye(3), np.r_[true_x[k], z[k]] @ dirs) @ T0
        truth[k] = T
        for c, m in models.items():
            Tc = np.linalg.inv(T_rig_cam[c]) @ T
            q = m.project(p_board @ Tc[:3, :3].T + Tc[:3, 3]) + rng.normal(0.0, 0.05, (len(p_board), 2))
            obs.append(BoardObservation(c, k, ids, q, p_board))
    ba = bundle_adjust(models, T_rig_cam, truth, obs, free={c: [] for c in models}, optimize_rig=False)
    check = linear_stage_check(models, T_rig_cam, ba.T_rig_board, obs, {k: S[k] for k in range(len(x))},
                               6 * len(x))
    return check, 2 * sum(o.ids.shape[0] for o in obs) - 6 * len(x)


def test_a_linear_stage_that_moved_as_commanded_passes():
    c, dof = _linear_stage(0.0)
    k = 3 * 12 - 9
    # F = χ²/k from the translations' covariances: 1.07 (χ² = 28.8), in F(27, 3288)'s 0.1–99.9 % range
    assert f_dist.isf(0.999, k, dof) < c.value < f_dist.isf(STAGE_TEST_FALSE_ALARM, k, dof), c.detail
    assert c.passed and f"on ({k}, {dof}) dof" in c.detail


def test_a_linear_stage_with_backlash_fails():
    c, _ = _linear_stage(50e-6)  # 50 µm lost at every reversal of X
    # F = 24.5 against a limit of 6.19: the clean stage's translations scatter 22 µm (mostly in depth)
    assert not c.passed and c.value > 3 * c.limit and "backlash" in c.action
