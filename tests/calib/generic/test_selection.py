"""Model selection (seed 002 §3.3): central or non-central, axial or not, and the rig's centres
by ray clustering (§5, Table 5)."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.generic.calibrate import calibrate_auto, calibrate_central, relax_to_noncentral
from rigcal.calib.generic.clusters import cluster_rays
from rigcal.calib.generic.selection import nested_f_test, plucker_fit, tensor_rank_gap


@pytest.mark.parametrize("kind, seed", [("pinhole", 5), ("fisheye", 6), ("hyperbolic", 7)])
def test_central_cameras_are_found_central(case, kind, seed):
    cam, scene, m = case(kind, seed=seed, noise_px=0.1)
    auto = calibrate_auto(m)
    assert auto.choice.model == "central"
    assert auto.choice.F < 2.0  # well under the threshold of 3
    assert auto.chosen.method == "generic-central"


def test_spherical_mirror_measurably_noncentral_but_predicting_worse_stays_central(case):
    """12 grids at 0.1 px: the F test finds the mirror non-central (F = 4.1), but each pixel's
    line through its 3-4 points predicts held-out points worse (7.8 mm) than the central rays
    (1.9 mm): by the rule both must say non-central, so central is kept, and the disagreement
    is what generic_model_selection reports."""
    from rigcal.calib.generic.selection import F_THRESHOLD

    cam, scene, m = case("spherical", seed=5, noise_px=0.1)
    auto = calibrate_auto(m)
    assert auto.choice.F > F_THRESHOLD and auto.choice.cv_central_m < auto.choice.cv_noncentral_m
    assert auto.choice.model == "central" and auto.chosen.method == "generic-central"


def test_noise_free_spherical_mirror_is_axial_and_its_axis_is_the_mirrors(case):
    cam, scene, m = case("spherical", seed=5)
    auto = calibrate_auto(m)
    assert auto.choice.model == "non-central" and auto.choice.axial
    fit = plucker_fit(*auto.noncentral.rays_in_camera())
    assert fit["line_rms_m"] < 1e-8 < 1e-3 < fit["point_rms_m"]


def test_rig_is_found_noncentral_not_axial_and_its_centres_by_clustering(case):
    cam, scene, m = case("multicam", seed=5, noise_px=0.1)
    auto = calibrate_auto(m)
    assert auto.choice.model == "non-central" and not auto.choice.axial
    o, d = auto.chosen.rays_in_camera()
    cl = cluster_rays(o, d, 3, rng=0)
    # Table 5's "Center" column: distances between optical centres against the truth, % of scene size
    true = cam.centres()
    D_true = np.linalg.norm(true[:, None] - true[None], axis=2)
    D_est = np.linalg.norm(cl.centres[:, None] - cl.centres[None], axis=2)
    err = np.abs(np.sort(D_est.ravel()) - np.sort(D_true.ravel())).max()
    assert 100 * err / auto.chosen.scene_size_m < 2.0
    # every camera's rays form one cluster: the labels follow the virtual image's thirds
    k, _ = cam.camera_of(auto.chosen.lattice.pixels())
    ok = cl.labels >= 0
    agree = max(np.mean(cl.labels[ok & (k == i)] == np.bincount(cl.labels[ok & (k == i)]).argmax()) for i in range(3))
    assert agree > 0.95


def test_noise_free_clusters_meet_the_true_centres(case):
    cam, scene, m = case("multicam", seed=6)
    auto = calibrate_auto(m)
    o, d = auto.chosen.rays_in_camera()
    cl = cluster_rays(o, d, 3, rng=1)
    assert cl.rms_m < 1e-8


def test_tensor_rank_gap_separates_the_rig_from_a_pinhole(case):
    _, _, m_rig = case("multicam", seed=7)
    _, _, m_pin = case("pinhole", seed=7)
    gap_rig, _ = tensor_rank_gap(m_rig, (0, 1, 2))
    gap_pin, s_pin = tensor_rank_gap(m_pin, (0, 1, 2))
    assert gap_rig > 1e6  # one null vector
    assert gap_pin < 1e3 and s_pin[-2] < 1e-8  # more than one: the central camera's deficiency


def test_f_test_figures(case):
    cam, scene, m = case("pinhole", seed=8, noise_px=0.1)
    c = calibrate_central(m)
    nc = relax_to_noncentral(m, c)
    f = nested_f_test(m, c, nc)
    assert 0.5 < f["F"] < 1.6 and f["df1"] > 100 and 0.0 < f["p"] <= 1.0
