"""generic-auto's own check ``generic_model_selection`` (seed 002 §3.3): the F test and the
cross-validated residuals, the criteria of the decision rule, must both point to the model chosen
(the tensor rank gap is shown); on the simulated cameras
of the generic tests (exact dense maps, 0.1 px of noise)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.app.methods.generic import model_selection_check
from rigcal.calib.generic.calibrate import calibrate_auto
from rigcal.calib.generic.matches import Lattice
from rigcal.calib.models import PinholeOpenCV
from rigcal.drivers.sim.catadioptric import SphericalMirrorCamera
from rigcal.drivers.sim.generic_scenes import covering_targets, exact_matches, grids_around


def _auto(cam, grids: int, step: float, seed: int, **opts):
    rng = np.random.default_rng(seed)
    scene = grids_around(cam, covering_targets(cam, grids, rng), rng, **opts)
    m = exact_matches(cam, Lattice.covering(cam.image_size, step), scene, noise_px=0.1,
                      rng=np.random.default_rng(1000 + seed), min_pixels=10)
    return calibrate_auto(m)


def test_a_pinhole_found_central_by_every_criterion_passes():
    auto = _auto(PinholeOpenCV.example(), 5, 20.0, seed=5)
    c = model_selection_check(auto.choice.as_dict(), camera="cam0")
    # F = 0.87, rank gap 1.16, held-out error 0.24 mm central against 0.90 mm non-central
    assert auto.choice.model == "central" and c.passed and not c.advisory and c.value == 0
    assert c.name == "generic_model_selection" and c.camera == "cam0" and "central chosen: F = 0.869" in c.detail


def test_a_spherical_mirror_the_criteria_disagree_on_fails_with_the_figures():
    """The mirror of the selection tests: F = 4.1 says non-central, the held-out error (1.89 mm
    central, 7.78 mm non-central) says central; the rule keeps central, and the check fails."""
    cam = SphericalMirrorCamera(radius_m=0.05, distance_m=0.1, f=380.0)
    auto = _auto(cam, 12, 16.0, seed=5, size_rad=(1.5, 2.2), distance_m=(0.3, 0.6))
    c = model_selection_check(auto.choice.as_dict())
    assert auto.choice.model == "central" and auto.choice.F > 3.0
    assert not c.passed and not c.advisory and c.value == 1
    assert "F test points the other way" in c.detail and "held-out error 1.89 mm" in c.detail
    assert "generic-central" in c.action and "generic-noncentral" in c.action


@pytest.mark.parametrize("cv_n, passed", [(0.5e-3, True), (2.0e-3, False)])
def test_each_criterion_votes(cv_n, passed):
    sel = {"model": "non-central", "F": 40.0, "rank_gap": 9.0, "cv_central_m": 1e-3, "cv_noncentral_m": cv_n}
    c = model_selection_check(sel)
    assert c.passed is passed and c.value == (0 if passed else 1)


def test_a_choice_without_a_non_central_fit_is_shown_as_advisory():
    c = model_selection_check({"model": "central", "axial": False, "F": math.nan, "rank_gap": 1.2})
    assert c.advisory and not c.passed and "without a non-central fit" in c.detail
