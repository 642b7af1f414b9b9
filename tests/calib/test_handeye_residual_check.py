"""The hand-eye check ``handeye_residual``: the corners' residual with the turntable model imposed
(eq. H2) against the camera-only fit, an F test of the commanded motions, on simulated sweeps with
exact projections and independent Gaussian noise (0.05 px), where F follows F(k, n − p)."""

from __future__ import annotations

import math

import pytest
from scipy.stats import f as f_dist

from rigcal.app.methods.board import model_options
from rigcal.calib.bundle import BoardObservation
from rigcal.calib.handeye import (
    SHARED_VIEW_ERROR_ALLOWANCE,
    STAGE_TEST_FALSE_ALARM,
    fit_stage_axis,
    free_pose_rss,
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
    # 0.02° per step accumulates to 0.2° over the sweep; the stage model cannot follow it: F = 66.5, limit 3.40
    assert not c.passed and c.value > 10 * c.limit and c.value > 20 * clean[0].value
    assert "disagree with" in c.detail and "steps per unit" in c.action and "backlash" in c.action


def test_the_statistic_is_the_extra_sum_of_squares_ratio():
    c = stage_constraint_check(100.0, 130.0, 1010, 10, 30)  # σ̂² = 100 / 970, ΔRSS / k = 1
    assert c.value == pytest.approx(9.7) and not c.passed
    assert math.isfinite(c.limit) and c.limit == pytest.approx(2.0 * f_dist.isf(1e-3, 30, 970))


def test_too_few_poses_to_test_is_a_failure_that_says_so():
    c = stage_constraint_check(1.0, 1.0, 40, 30, 10)
    assert not c.passed and math.isnan(c.value) and "could not be tested" in c.detail and "more poses" in c.action
