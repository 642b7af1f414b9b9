"""Stage to rig: the turntable axis of a 36-pose sweep, hand-eye on exact and on tracked poses
(NiftyCal's Polaris sequence against its reference), linear axes, and the refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.bundle import BoardObservation
from rigcal.calib.errors import DegenerateInputError
from rigcal.calib.geometry import (
    invert_T,
    make_T,
    rotation_angle,
    rotation_from_rvec,
    rvec_tvec_from_T,
)
from rigcal.calib.handeye import HandEyeInputError, check_motions, fit_linear_axes, fit_stage_axis, hand_eye
from rigcal.calib.init import pose_from_rays
from rigcal.calib.io.stereo_points import read_niftycal_tracked
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.turntable import axis_angle_error_rad, axis_distance_m

KEEP = CalibrationOptions(outliers="keep")


def _observations(dets):
    return [BoardObservation(c, v, d.ids, d.q, d.p_board) for c in dets for v, d in dets[c].items()]


def test_turntable_axis_from_a_36_pose_sweep(sim_rig):
    """40 free calibration views and a sweep of 36 commanded angles, refined together."""
    world = sim_rig.world
    rng = np.random.default_rng(1)
    angles = np.linspace(-50.0, 50.0, 36)
    dets = sim_rig.observe(sim_rig.free_poses(rng, 40), rng, offset=1000)
    sim_rig.observe([world.T_rig_board(a) for a in angles], rng, dets=dets)
    cal = calibrate_rig(dets, sim_rig.sizes, KEEP)
    axis = fit_stage_axis(
        {c: r.model for c, r in cal.cameras.items()}, {c: r.T_rig_cam for c, r in cal.cameras.items()},
        _observations(dets), {v: np.radians(a) for v, a in enumerate(angles)},
        {int(v.name): v.T_rig_board for v in cal.views},
    )
    stage = world.truth_dict()["stage"]
    d_true, c_true = np.array(stage["axis_rig"]), np.array(stage["point_on_axis_rig"])
    dir_err = axis_angle_error_rad(axis.direction, d_true)
    pos_err = axis_distance_m(axis.point, axis.direction, c_true)
    assert np.degrees(dir_err) <= 0.1
    assert pos_err <= 0.0005
    assert float(axis.direction @ d_true) > 0  # commanded angles turn positively about it
    # σ is honest: the errors are within 3 σ, and σ is not inflated beyond 5x the error scale
    assert dir_err < 3 * axis.sigma_direction_rad and pos_err < 3 * axis.sigma_point_m
    assert axis.sigma_point_m < 0.0005
    # exact commanded angles: what is left is the noise of the board poses
    assert np.degrees(np.sqrt(np.mean(axis.angle_residuals_rad**2))) < 0.03
    assert axis.rms_px["cam0"] == pytest.approx(0.2 * np.sqrt(2), rel=0.1)
    assert axis.poses == 36


def test_turntable_needs_a_sweep(sim_rig):
    rng = np.random.default_rng(2)
    angles = [0.0, 1.0, 2.0, 3.0]
    dets = sim_rig.observe([sim_rig.world.T_rig_board(a) for a in angles], rng)
    (m0, T0), (m1, T1) = sim_rig.world.cameras.values()
    with pytest.raises(DegenerateInputError, match=r"span 3.00°.*sweep the turntable over at least 30°"):
        fit_stage_axis({"cam0": m0, "cam1": m1}, {"cam0": T0, "cam1": T1}, _observations(dets),
                       {v: np.radians(a) for v, a in enumerate(angles)},
                       {v: sim_rig.world.T_rig_board(a) for v, a in enumerate(angles)})


def _robot_scene(sim_rig, rng, rotations):
    """The head on a robot flange: X = T_tool_rig, the board fixed at Y = T_base_board."""
    X = make_T(rotation_from_rvec([0.1, -0.2, 0.05]), [0.03, -0.02, 0.08])
    base_board = make_T(rotation_from_rvec([0.0, 0.0, 0.3]), [0.0, 0.0, 0.0])
    T_rig_board0 = make_T(np.eye(3), np.r_[0.05, 0.0, 0.55] - sim_rig.centre)
    T_base_tool0 = base_board @ invert_T(T_rig_board0) @ invert_T(X)
    A, B = {}, {}
    for k, rv in enumerate(rotations):
        # turn the rig about a point near the board so that it keeps the board in view
        turn = make_T(rotation_from_rvec(rv), [0, 0, 0])
        pivot = make_T(np.eye(3), T_rig_board0[:3, 3] + T_rig_board0[:3, :3] @ sim_rig.centre)
        T_rig_board = invert_T(pivot @ turn @ invert_T(pivot)) @ T_rig_board0
        B[k] = T_rig_board
        A[k] = base_board @ invert_T(T_rig_board) @ invert_T(X)
    dets = sim_rig.observe([B[k] for k in sorted(B)], rng)
    return X, base_board, A, dets, T_base_tool0


def test_hand_eye_on_exact_stage_poses(sim_rig):
    rng = np.random.default_rng(3)
    rots = [rng.uniform(-0.35, 0.35, 3) for _ in range(14)]
    X, Y, A, dets, _ = _robot_scene(sim_rig, rng, rots)
    models = {c: m for c, (m, _) in sim_rig.world.cameras.items()}
    T_rig_cam = {c: T for c, (_, T) in sim_rig.world.cameras.items()}
    B = {k: pose_from_rays(models["cam0"], d.q, d.p_board) for k, d in dets["cam0"].items()}
    res = hand_eye(models, T_rig_cam, _observations(dets), A, B)
    rot_err = rotation_angle(res.T_tool_rig[:3, :3] @ X[:3, :3].T)
    t_err = np.linalg.norm(res.T_tool_rig[:3, 3] - X[:3, 3])
    assert np.degrees(rot_err) < 0.05 and t_err < 5e-4
    assert res.rms_px["cam0"] == pytest.approx(0.2 * np.sqrt(2), rel=0.1)
    err = np.r_[rvec_tvec_from_T(res.T_tool_rig)] - np.r_[rvec_tvec_from_T(X)]
    assert np.all(np.abs(err / res.sigma_X) < 4), err / res.sigma_X
    # every OpenCV method starts within half a degree and a few millimetres
    for name, X0 in res.starts.items():
        assert np.degrees(rotation_angle(X0[:3, :3] @ X[:3, :3].T)) < 0.5, name
        assert np.linalg.norm(X0[:3, 3] - X[:3, 3]) < 0.005, name
    assert np.linalg.norm(res.T_base_board[:3, 3] - Y[:3, 3]) < 5e-4


def test_hand_eye_refuses_rotations_about_one_axis_and_pure_translations(sim_rig):
    rng = np.random.default_rng(4)
    _, _, A, _, _ = _robot_scene(sim_rig, rng, [np.array([0.0, a, 0.0]) for a in (-0.3, -0.1, 0.1, 0.3)])
    with pytest.raises(HandEyeInputError, match=r"turns about one axis.*second axis"):
        check_motions([A[k] for k in sorted(A)])
    T = [make_T(np.eye(3), [0.01 * k, 0.02 * k * k, 0.0]) for k in range(5)]
    with pytest.raises(HandEyeInputError, match=r"pure translations.*rotated 10–30° about two different axes"):
        check_motions(T)


def test_linear_stage_axes(sim_rig):
    rng = np.random.default_rng(5)
    dirs = np.array([[0.999, 0.03, -0.02], [0.02, 0.0, 1.0]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    S = rng.uniform(-0.05, 0.05, (12, 2))
    T0 = make_T(np.eye(3), [0.0, 0.0, 0.6])
    poses = [make_T(np.eye(3), T0[:3, 3] + S[k] @ dirs + rng.normal(0, 2e-5, 3)) for k in range(12)]
    res = fit_linear_axes(poses, S, ["X", "Z"])
    for j in range(2):
        assert np.degrees(np.arccos(min(1.0, res.directions[j] @ dirs[j]))) < 0.1
        assert res.scales[j] == pytest.approx(1.0, abs=1e-3)
    assert res.angles_rad[0, 1] == pytest.approx(np.arccos(dirs[0] @ dirs[1]), abs=2e-3)
    assert res.rms_m == pytest.approx(2e-5 * np.sqrt(3), rel=0.4)
    with pytest.raises(DegenerateInputError, match="move each axis alone"):
        fit_linear_axes(poses, np.c_[S[:, 0], 2 * S[:, 0]], ["X", "Z"])


# NiftyCal's Polaris sequence (README of niftycal_polaris_handeye_stereo_sequence)
POLARIS_HANDEYE = np.array([[-0.136968, 0.619533, 0.772929, 268.146], [-0.931405, -0.346185, 0.11243, 164.965],
                            [0.33723, -0.70451, 0.624452, 480.836], [0, 0, 0, 1]])  # mm
POLARIS_R2L_T = np.array([4.581897184, 0.05557467537, 0.07396891841]) * 1e-3
POLARIS_LEFT = {"fx": 1752.760108, "fy": 877.5945287, "cx": 906.166685, "cy": 233.7089745}


@pytest.fixture(scope="module")
def polaris(shared_data: Path):
    sp = read_niftycal_tracked(shared_data / "niftycal_polaris_handeye_stereo_sequence")
    sizes = {"cam0": (1920, 540), "cam1": (1920, 540)}
    cal = calibrate_rig(sp.detections, sizes, CalibrationOptions(model_options={"distortion": ["k1", "k2", "p1", "p2"]},
                                                                 outliers="keep"))
    return sp, sizes, cal


def test_polaris_rig_and_left_intrinsics(polaris):
    sp, sizes, cal = polaris
    # the right camera in the left one, against NifTK's calib.r2l.txt
    assert np.linalg.norm(cal.cameras["cam1"].T_rig_cam[:3, 3] - POLARIS_R2L_T) < 2e-4
    mono = calibrate_rig({"cam0": sp.detections["cam0"]}, {"cam0": sizes["cam0"]},
                         CalibrationOptions(model_options={"distortion": ["k1", "k2", "p1", "p2"]}, outliers="keep"))
    m = mono.cameras["cam0"].model
    for name, ref in POLARIS_LEFT.items():
        assert m.param(name) == pytest.approx(ref, abs=1.0), name


def test_polaris_hand_eye_against_niftycal(polaris):
    sp, _, cal = polaris
    frames = range(28)  # as NiftyCal's REG-CalibHandEyeMono: frames 1..28, tracker matrices 0..27
    A = {k: sp.T_base_tool[str(k)] for k in frames}
    B = {int(v.name): v.T_rig_board for v in cal.views if int(v.name) in A}
    dets = {c: {int(v): d for v, d in cal_d.items() if int(v) in A} for c, cal_d in sp.detections.items()}
    res = hand_eye({c: r.model for c, r in cal.cameras.items()}, {c: r.T_rig_cam for c, r in cal.cameras.items()},
                   _observations(dets), A, B, residual="motions")
    ref = POLARIS_HANDEYE
    tsai = res.starts["tsai"]
    assert np.degrees(rotation_angle(tsai[:3, :3] @ ref[:3, :3].T)) < 0.5
    assert np.linalg.norm(tsai[:3, 3] - ref[:3, 3] * 1e-3) < 0.0015
    X = res.T_tool_rig
    rot = rotation_angle(X[:3, :3] @ ref[:3, :3].T)
    dt = np.linalg.norm(X[:3, 3] - ref[:3, 3] * 1e-3)
    assert np.degrees(rot) < 1.0 and dt < 0.005
    # the reference is itself an estimate from the same noisy tracker: within 4 σ of ours
    assert rot < 4 * np.linalg.norm(res.sigma_X[:3]) and dt < 4 * np.linalg.norm(res.sigma_X[3:])
    assert res.translation_rms_m < 0.006  # the tracker and its lag: millimetres, as NiftyCal's own


@pytest.mark.slow
def test_turntable_sigma_is_honest_over_seeds(sim_rig):
    world = sim_rig.world
    stage = world.truth_dict()["stage"]
    d_true, c_true = np.array(stage["axis_rig"]), np.array(stage["point_on_axis_rig"])
    angles = np.linspace(-50.0, 50.0, 36)
    zd, zp = [], []
    for seed in range(8):
        rng = np.random.default_rng(200 + seed)
        dets = sim_rig.observe(sim_rig.free_poses(rng, 20), rng, offset=1000)
        sim_rig.observe([world.T_rig_board(a) for a in angles], rng, dets=dets)
        cal = calibrate_rig(dets, sim_rig.sizes, KEEP)
        axis = fit_stage_axis(
            {c: r.model for c, r in cal.cameras.items()}, {c: r.T_rig_cam for c, r in cal.cameras.items()},
            _observations(dets), {v: np.radians(a) for v, a in enumerate(angles)},
            {int(v.name): v.T_rig_board for v in cal.views},
        )
        zd.append(axis_angle_error_rad(axis.direction, d_true) / axis.sigma_direction_rad)
        zp.append(axis_distance_m(axis.point, axis.direction, c_true) / axis.sigma_point_m)
    # two components normal to the axis: E[err² / σ²] = 1 for an honest σ
    assert 0.3 < np.mean(np.square(zd)) < 2.5, zd
    assert 0.3 < np.mean(np.square(zp)) < 2.5, zp
