"""Circle fits, scene size, the turntable validation on exact poses, and linear stages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError
from rigcal.calib.geometry import make_T, rotation_about_axis, rotation_from_rvec
from rigcal.calib.turntable import (
    fit_circle_3d,
    fit_turntable_axis,
    scene_size_m,
    validate_linear_stage,
    validate_turntable,
)


def _circle(centre, normal, radius, angles):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return np.asarray(centre) + radius * (np.outer(np.cos(angles), e1) + np.outer(np.sin(angles), e2))


def test_circle_fit_recovers_centre_normal_radius_from_a_short_noisy_arc():
    rng = np.random.default_rng(5)
    centre, normal, radius = np.array([0.05, -0.2, 0.7]), np.array([0.01, -1.0, 0.02]), 0.12
    angles = np.radians(np.arange(-50, 51, 10.0))
    P = _circle(centre, normal, radius, angles) + rng.normal(0, 1e-4, (len(angles), 3))
    c = fit_circle_3d(P)
    n = normal / np.linalg.norm(normal)
    assert np.linalg.norm(c.centre - centre) < 1e-3
    assert math.degrees(math.acos(abs(c.normal @ n))) < 0.2
    assert abs(c.radius - radius) < 1e-3
    # the residual RMS is the noise's 3-D RMS less what the 6 parameters absorb
    assert 0.5e-4 < c.rms_m < 2e-4
    # 1e-4 m of noise over a 0.12 m radius: ~1e-3 rad a point
    np.testing.assert_allclose(np.abs(c.angles_rad[-1] - c.angles_rad[0]), math.radians(100), atol=5e-3)


def test_circle_fit_is_exact_on_exact_points_and_refuses_lines():
    P = _circle([0.0, 0.0, 1.0], [0.3, 0.4, 0.8], 0.05, np.radians([0, 7, 40, 95, 200]))
    c = fit_circle_3d(P)
    assert c.rms_m < 1e-12 and abs(c.radius - 0.05) < 1e-12
    with pytest.raises(DegenerateInputError, match="line or a point"):
        fit_circle_3d(np.outer(np.arange(5.0), [1.0, 2.0, 3.0]))
    with pytest.raises(DegenerateInputError, match="at least 3"):
        fit_circle_3d(P[:2])
    with pytest.raises(DegenerateInputError, match="NaN"):
        fit_circle_3d(np.r_[P, [[np.nan, 0, 0]]])


def test_scene_size_is_the_largest_pairwise_distance():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(400, 3))
    d = np.linalg.norm(P[:, None] - P[None], axis=2).max()
    assert scene_size_m(P) == pytest.approx(d, rel=1e-12)


def _turntable_poses(angles_deg, T_rig_stage, T_tool_board):
    return [T_rig_stage @ make_T(rotation_about_axis(np.array([0.0, 0.0, 1.0]), math.radians(a)), np.zeros(3))
            @ T_tool_board for a in angles_deg]


def test_validate_turntable_on_exact_poses_measures_a_drifting_stage():
    T_rig_stage = make_T(rotation_from_rvec([1.58, 0.01, -0.02]), [0.04, 0.2, 0.7])
    T_tool_board = make_T(rotation_from_rvec([1.2, 0.1, 0.05]), [0.02, -0.03, 0.25])
    commanded = np.arange(0, 91, 15.0)
    true = commanded * 1.004 + 0.3  # 0.4 % too far on every step, and an offset
    xs, ys = np.meshgrid(np.arange(5) * 0.03, np.arange(4) * 0.03)
    p_board = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    tv = validate_turntable(_turntable_poses(true, T_rig_stage, T_tool_board), p_board, np.radians(commanded))
    axis = T_rig_stage[:3, 2]
    assert tv.axis.direction @ axis > 1 - 1e-12
    assert tv.circle_axis_direction @ axis > 1 - 1e-12
    # radians in, radians out: 0.4 % of a 15° step is 0.06° = 1.047e-3 rad
    np.testing.assert_allclose(tv.step_error_rad, math.radians(15.0 * 0.004), atol=1e-11)
    assert tv.overtravel_rad == pytest.approx(math.radians(0.06), abs=1e-11)
    assert tv.scale_error == pytest.approx(0.004, abs=1e-9)
    assert tv.circle_rms_m < 1e-12 and tv.planarity_rms_m < 1e-12 and tv.centre_line_rms_m < 1e-12
    d = tv.to_dict()
    assert d["poses"] == 7 and d["grid_points"] == 20
    assert d["overtravel_deg"] == pytest.approx(0.06, abs=1e-9)  # people read degrees
    np.testing.assert_allclose(d["commanded_deg"], commanded, atol=1e-12)
    # the axis point is on the true axis
    v = T_rig_stage[:3, 3] - tv.axis.point
    assert np.linalg.norm(v - axis * (v @ axis)) < 1e-9
    # the pose-based fit the demo uses agrees
    a = fit_turntable_axis(_turntable_poses(true, T_rig_stage, T_tool_board), np.radians(commanded))
    assert a.direction @ axis > 1 - 1e-12


def test_validate_turntable_refuses_mismatched_input():
    poses = [np.eye(4)] * 4
    with pytest.raises(DegenerateInputError, match="pair up"):
        validate_turntable(poses, np.zeros((3, 3)), [0, 1, 2])
    with pytest.raises(DegenerateInputError, match="at least 3 poses"):
        validate_turntable(poses[:2], np.zeros((3, 3)), [0, 1])


def test_linear_stage_straightness_and_step_length():
    rng = np.random.default_rng(2)
    direction = np.array([0.6, 0.0, 0.8])
    commanded = np.arange(0, 0.101, 0.01)  # metres
    travelled = commanded * 1.01  # 1 % long steps
    wobble = np.sin(np.linspace(0, np.pi, len(commanded))) * 2e-4  # a 0.2 mm bow across the travel
    bow_dir = np.array([0.0, 1.0, 0.0])
    T0 = make_T(rotation_from_rvec([0.2, -0.1, 0.05]), [0.0, 0.0, 0.6])
    poses = []
    for t, b in zip(travelled, wobble):
        T = T0.copy()
        T[:3, 3] += t * direction + b * bow_dir + rng.normal(0, 1e-6, 3)
        poses.append(T)
    p_board = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.1, 0.1, 0.0]])
    lv = validate_linear_stage(poses, p_board, commanded)
    assert lv.direction @ direction > 1 - 1e-6
    np.testing.assert_allclose(lv.step_error_m, 1e-4, atol=5e-6)
    assert lv.scale_error == pytest.approx(0.01, abs=1e-4)
    # the bow's RMS about its best line: a half sine of 0.2 mm peak leaves ~0.06 mm
    assert 0.04e-3 < lv.straightness_rms_m < 0.09e-3
    assert lv.rotation_max_rad < 1e-12
    with pytest.raises(DegenerateInputError, match="do not move"):
        validate_linear_stage(poses[:3], p_board, [0.0, 0.0, 0.0])
