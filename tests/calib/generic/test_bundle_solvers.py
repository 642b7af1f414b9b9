"""The generic bundle's two solvers — the rays eliminated by a Schur complement, the whole sparse
system factored — take the same steps to the same optimum, central and non-central."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.generic.bundle import bundle_adjust_generic
from rigcal.calib.generic.calibrate import calibrate_central
from rigcal.calib.generic.matches import GenericInputError, Observations
from rigcal.calib.geometry import T_from_rvec_tvec

from .conftest import make_case


@pytest.fixture(scope="module")
def start():
    """A central calibration of 5 grids (0.1 px noise), its poses nudged off the optimum."""
    _, _, m = make_case("pinhole", 3, noise_px=0.1)
    cal = calibrate_central(m)
    names = [g.name for g in m.grids]
    ref = names.index(cal.reference)
    rng = np.random.default_rng(0)
    poses = {names.index(n): (T if n == cal.reference else
                              T_from_rvec_tvec(rng.normal(0, 2e-3, 3), rng.normal(0, 1e-3, 3)) @ T)
             for n, T in cal.poses.items()}
    return m, Observations.from_matches(m), ref, poses, cal


@pytest.mark.parametrize("central", [True, False])
def test_schur_and_sparse_solvers_reach_the_same_optimum(start, central):
    m, obs, ref, poses, cal = start
    kw = dict(centre=cal.centre) if central else dict(origins=np.where(np.isfinite(cal.directions), cal.centre,
                                                                         np.nan), min_points=3)
    out = {s: bundle_adjust_generic(obs, poses, ref, m.lattice.size, directions=cal.directions, solver=s,
                                    max_iterations=30, **kw) for s in ("schur", "sparse")}
    a, b = out["schur"], out["sparse"]
    assert abs(a.rms_m - b.rms_m) <= 1e-9 * b.rms_m and abs(a.iterations - b.iterations) <= 1
    assert np.array_equal(a.used, b.used)
    for k in poses:
        np.testing.assert_allclose(a.poses[k], b.poses[k], atol=1e-9)
    ok = np.all(np.isfinite(b.directions), axis=1)
    assert ok.sum() > 100 and np.max(np.abs(a.directions[ok] - b.directions[ok])) < 1e-8
    np.testing.assert_allclose(a.distances, b.distances, rtol=1e-6, atol=1e-12)
    # the nudged start is not the optimum: both moved from it to the same lower cost
    assert a.iterations >= 2


def test_an_unknown_solver_is_refused(start):
    m, obs, ref, poses, cal = start
    with pytest.raises(GenericInputError, match="solver must be"):
        bundle_adjust_generic(obs, poses, ref, m.lattice.size, centre=cal.centre, directions=cal.directions,
                              solver="dense")
