"""The whole chain on the simulated three-face object: truth, refusals, scale, a target-based check."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError, InputError
from rigcal.calib.selfcal import SelfCalOptions, StereoView, self_calibrate
from rigcal.calib.selfcal.bundle import intrinsics_vector
from rigcal.drivers.sim import scenes as sc

SIZE = (512, 512)


def _rel(K, K_true):
    """|dα|, |dkα|, |du0|, |dv0| relative to α (seed 001 eq. 27, Tables I–II), in %."""
    d = np.array([K[0, 0] - K_true[0, 0], K[1, 1] - K_true[1, 1], K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2]])
    return np.abs(d) / K_true[0, 0] * 100


def test_noise_free_chain_is_exact(sim):
    views, rig, _ = sim.views_of("general", 3, 0.0, seed=11)
    K_true = rig.cameras["cam0"][0].K()
    K2_true = rig.cameras["cam1"][0].K()
    for model in ("p4", "p5"):
        r = self_calibrate(views, SIZE, SIZE, SelfCalOptions(camera_model=model, bundle=False, robust=False))
        assert np.max(_rel(r.K_left, K_true)) < 1e-6
        assert np.max(_rel(r.K_right, K2_true)) < 1e-6
        T = rig.T_right_left()
        assert np.allclose(r.T_right_left[:3, :3], T[:3, :3], atol=1e-8)
        assert np.allclose(r.T_right_left[:3, 3], T[:3, 3] / np.linalg.norm(T[:3, 3]), atol=1e-8)
        # eq. 15 in the pixel frame: the upper-left block of H_PE is K⁻¹ up to scale
        B = r.H_PE[:3, :3] / r.H_PE[:3, :3][2, 2]
        assert np.allclose(B, np.linalg.inv(K_true) / np.linalg.inv(K_true)[2, 2], atol=1e-9)


def test_general_motions_at_half_a_pixel(sim):
    views, rig, seq = sim.views_of("general", 5, 0.5, seed=12)
    K_true = rig.cameras["cam0"][0].K()
    r = self_calibrate(views, SIZE, SIZE, SelfCalOptions(camera_model="p4", baseline_m=0.2))
    lin = _rel(r.linear.K_left, K_true)
    ba = _rel(r.K_left, K_true)
    assert np.max(lin) < 3.0  # the paper's Table I: 0.5–1.9 %
    assert np.max(ba) < 1.0
    # the bundle adjustment is the maximum-likelihood fit: far smaller reprojection errors
    assert r.rms_left_px < r.stats["linear_rms_px"]
    assert np.max(_rel(r.K_right, rig.cameras["cam1"][0].K())) < 1.0
    assert [m.type.value for m in r.motions[:5]] != []
    assert all(m.type.value != "translation" for m in r.motions)
    # RMS of 2-D residuals with 0.5 px per coordinate: 0.5 √2 ≈ 0.71 px less the fitted dof
    assert 0.55 < r.rms_left_px < 0.75
    assert r.baseline == pytest.approx(0.2, rel=1e-12)
    # the rig's rotation and the positions' motion, against the truth
    T = rig.T_right_left()
    dR = r.T_right_left[:3, :3] @ T[:3, :3].T
    assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 0.2
    D_true = np.linalg.inv(seq.T_world_rig[3]) @ seq.T_world_rig[0]
    assert np.linalg.norm(r.T_left_world[3][:3, 3] - D_true[:3, 3]) < 0.01  # metres, baseline-scaled


def test_planar_motions_in_distinct_planes(sim):
    views, rig, seq = sim.views_of("planar", 6, 0.5, seed=13)
    assert all(m.type.value in ("planar", "general") for m in self_calibrate(
        views, SIZE, SIZE, SelfCalOptions(bundle=False)).motions)
    K_true = rig.cameras["cam0"][0].K()
    r = self_calibrate(views, SIZE, SIZE, SelfCalOptions(camera_model="p3"))
    consecutive = [m for m, (i, j) in zip(r.motions, r.stats["pairs"], strict=True) if j == i + 1]
    assert sum(m.type.value == "planar" for m in consecutive) >= 4
    assert np.max(_rel(r.linear.K_left, K_true)) < 3.0
    assert np.max(_rel(r.K_left, K_true)) < 3.0  # P3 cannot model the truth's k = 0.996 (0.4 %)
    assert r.K_left[0, 0] == r.K_left[1, 1]


def test_known_length_fixes_the_scale(sim):
    views, rig, _ = sim.views_of("general", 4, 0.2, seed=14)
    scene = sc.orthogonal_charuco_scene()
    ids, pts, _ = scene.points()
    a, b = 0, 35  # opposite corners of face 0
    L = float(np.linalg.norm(pts[ids == a] - pts[ids == b]))
    r = self_calibrate(views, SIZE, SIZE, SelfCalOptions(known_length=(a, b, L)))
    assert r.scaled
    assert r.baseline == pytest.approx(0.2, rel=0.01)
    # another length of the object comes out right too: face 1's diagonal
    c, d = 1000, 1035
    i = {int(t): k for k, t in enumerate(r.track_ids)}
    assert np.linalg.norm(r.points[i[c]] - r.points[i[d]]) == pytest.approx(L, rel=0.005)
    with pytest.raises(InputError, match="track id"):
        self_calibrate(views, SIZE, SIZE, SelfCalOptions(bundle=False, known_length=(a, 99999, L)))


def test_refusals_name_what_to_capture(sim):
    views, _, _ = sim.views_of("planar-family", 5, 0.2, seed=15)
    with pytest.raises(DegenerateInputError, match="turntable sweep alone.*second axis direction"):
        self_calibrate(views, SIZE, SIZE)
    views, _, _ = sim.views_of("translation", 3, 0.2, seed=16)
    with pytest.raises(DegenerateInputError, match="pure translation.*capture at least one motion with a rotation"):
        self_calibrate(views, SIZE, SIZE)
    few = [StereoView(v.ids[:1], v.q_left[:1], v.q_right[:1]) for v in views]
    with pytest.raises(DegenerateInputError, match="at least 8 are needed.*capture a scene with more features"):
        self_calibrate(few, SIZE, SIZE)
    with pytest.raises(DegenerateInputError, match="3 or more positions"):
        self_calibrate(views[:1], SIZE, SIZE)
    with pytest.raises(InputError, match="p3, p4, p5"):
        self_calibrate(views, SIZE, SIZE, SelfCalOptions(camera_model="p7"))


def test_against_target_based_calibration_of_the_same_frames(sim):
    """The same observations, with the object's 3-D geometry known: OpenCV's calibration."""
    views, rig, seq = sim.views_of("general", 5, 0.5, seed=17)
    scene = sc.orthogonal_charuco_scene()
    ids, pts, _ = scene.points()
    lookup = {int(t): k for k, t in enumerate(ids)}
    obj = [pts[[lookup[int(t)] for t in v.ids]].astype(np.float32) for v in views]
    img = [v.q_left.astype(np.float32) for v in views]
    K0 = np.array([[1400.0, 0, 256], [0, 1400.0, 256], [0, 0, 1]])
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3)
    _, K_cv, *_ = cv2.calibrateCamera(obj, img, SIZE, K0, np.zeros(5), flags=flags)
    r = self_calibrate(views, SIZE, SIZE, SelfCalOptions(camera_model="p4"))
    K_true = rig.cameras["cam0"][0].K()
    # both within their spread of the truth, and of each other (well under 1 % of α)
    assert np.max(_rel(K_cv, K_true)) < 1.0
    assert np.max(_rel(r.K_left, K_cv)) < 1.5
    assert intrinsics_vector(r.K_left, "p4").shape == (4,)


def test_the_paper_s_plain_chain_consecutive_motions_without_any_bundle(sim, monkeypatch):
    from rigcal.calib.selfcal import pipeline as pl

    views, rig, _ = sim.views_of("general", 5, 0.1, seed=18)
    K_true = rig.cameras["cam0"][0].K()
    monkeypatch.setattr(pl, "affine_bundle", None)  # the paper's chain must not reach it
    plain = self_calibrate(views, SIZE, SIZE, SelfCalOptions.for_chain("paper", robust=False))
    monkeypatch.undo()
    assert plain.stats["pairs"] == [(k, k + 1) for k in range(5)] and plain.stats["chain"] == "paper"
    assert np.max(_rel(plain.K_left, K_true)) < 2.0
    full = self_calibrate(views, SIZE, SIZE, SelfCalOptions(bundle=False, robust=False))
    assert len(full.stats["pairs"]) == 15
    assert full.stats["chain"] == "paper + reweighting + affine bundle + projective bundle + all pairs"
    assert np.max(_rel(full.K_left, K_true)) < 1.0


def test_a_track_that_jumped_while_out_of_stereo_view_is_dropped_after_the_bundle(sim):
    """A track seen at positions 0 and 2 only (a tracker follows it in the left image at 1)
    that jumped to another feature on the way: no consecutive motion checks it, the bundle's
    residual does; its observation is dropped and the rig solved again."""
    views, rig, _ = sim.views_of("general", 4, 0.3, seed=21)
    t = np.intersect1d(np.intersect1d(views[0].ids, views[1].ids), views[2].ids)[3]
    for k in (1, 3, 4):
        keep = views[k].ids != t
        views[k] = StereoView(views[k].ids[keep], views[k].q_left[keep], views[k].q_right[keep])
    i = np.flatnonzero(views[2].ids == t)[0]
    j = (i + 20) % views[2].ids.size  # the feature it jumped to, some 100 px away
    views[2].q_left[i], views[2].q_right[i] = views[2].q_left[j].copy(), views[2].q_right[j].copy()
    r = self_calibrate(views, SIZE, SIZE, SelfCalOptions())
    assert r.stats["rejected_observations"] >= 1
    assert r.observations == sum(x.ids.size for x in views) - r.stats["rejected_observations"]
    assert r.rms_left_px < 0.5 and r.rms_right_px < 0.5  # 0.3 px noise
    assert np.max(_rel(r.K_right, rig.cameras["cam1"][0].K())) < 1.0
    plain = self_calibrate(views, SIZE, SIZE, SelfCalOptions(robust=False))
    assert plain.stats["rejected_observations"] == 0 and plain.rms_left_px > r.rms_left_px
