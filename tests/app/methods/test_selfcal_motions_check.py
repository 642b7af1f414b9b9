"""Self-calibration's own check ``selfcal_motions`` (Horaud, Csurka & Demirdjian 2000, Corollary 1.2
and eq. 22): the motions must turn about two axis directions; general motions about one direction
give a K that only the camera model's zero skew fixes, and the check fails naming the motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.app.methods.selfcal import SAME_AXIS_DEG, motion_axes_check, to_calibration
from rigcal.calib.selfcal import SelfCalOptions, StereoView, self_calibrate
from rigcal.drivers.sim import scenes as sc

SIZE = (512, 512)


def _views(seq_poses, noise_px: float, rng) -> list[StereoView]:
    scene, rig = sc.orthogonal_charuco_scene(), sc.paper_rig()
    obs = sc.observe_points(scene, rig, np.asarray(seq_poses), noise_px, rng)
    return [StereoView(v.ids, v.q["cam0"], v.q["cam1"]) for v in obs]


def _calibrate(views):
    r = self_calibrate(views, SIZE, SIZE, SelfCalOptions(camera_model="p4", baseline_m=0.2))
    return to_calibration(r, [str(k) for k in range(len(views))], (SIZE, SIZE))


def test_general_motions_about_several_axes_pass():
    rng = np.random.default_rng(12)
    scene, rig = sc.orthogonal_charuco_scene(), sc.paper_rig()
    seq = sc.rig_motions(scene, rig, 4, "general", rng, distance_m=1.0)
    (c,) = _calibrate(_views(seq.T_world_rig, 0.5, rng)).checks
    # the truth's axes are random directions: they span 75.3°, the estimated ones 75.1°
    A = seq.axes / np.linalg.norm(seq.axes, axis=1, keepdims=True)
    true_spread = math.degrees(math.acos(np.abs(A @ A.T).min()))
    assert c.name == "selfcal_motions" and c.passed and c.unit == "deg" and c.limit == pytest.approx(SAME_AXIS_DEG)
    assert c.value > SAME_AXIS_DEG and abs(c.value - true_spread) < 1.0 and "two axis directions" in c.detail


def test_general_motions_about_one_axis_direction_fail():
    """Screw motions (12–20°, 5 cm along the axis) about parallel lines: a general motion each, so the
    plane at infinity is found, but one axis direction."""
    rng = np.random.default_rng(5)
    scene = sc.orthogonal_charuco_scene()
    T = sc.start_pose(scene, 1.0, rng)
    axis = T[:3, :3] @ np.array([0.3, -1.0, 0.2])  # roughly the rig's vertical
    poses = [T]
    for k, angle in enumerate((14.0, -18.0, 12.0, -20.0)):
        point = scene.centre + rng.normal(scale=0.02, size=3)
        poses.append(sc.motion_about_line(axis, point, math.radians(angle), 0.05 * (-1) ** k) @ poses[-1])
    (c,) = _calibrate(_views(poses, 0.5, rng)).checks
    # 1.4° of noise between estimated axes (truth: 0°); K comes out with cx 17 px off, σ_fx 22 px
    assert not c.passed and c.value < 2.0 and "one axis direction" in c.detail
    assert c.action.startswith("move the rig about a different axis")


def test_too_few_rotating_motions_cannot_pass():
    T = np.stack([np.eye(4)] * 3)
    c = motion_axes_check(T, [(0, 1), (1, 2)])
    assert not c.passed and math.isnan(c.value) and "no second axis direction" in c.detail
