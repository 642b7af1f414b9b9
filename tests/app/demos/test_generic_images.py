"""``rigcal demo --scenario generic-spherical-images`` through the command line: a spherical-mirror
camera's grids rendered as ChArUco boards, detected, matched densely (seed 002 §4) and calibrated
(``generic-auto``), its Table 3 and Table 4 figures bounded by the errors of the matches themselves.

The scene is the demo's shape at 14 grids (seed 2; the full demo has 24): every grid centred where
the mirror squeezes its view across the rim by at most 1.6 (``MAX_COMPRESSION``), reaching into
the rim's band from there. On this scene all 14 are detected and posed (a lattice pixel needs four
detected corners around it; of seeds 0-3, 10-14 of 14 are posed at 14 grids, all of 21-24 used at
24 grids for seeds 0 and 1).

Bounds. The matches' error against the exact map of the same pixels (2.33 mm RMS here, some 2 % of
a square) is what the bundle's residual is made of: of the 2 N components, K = 2 per ray + 3 + 6 per
grid but the reference are spent on the parameters, so the residual an unbiased fit leaves is
RMS_expected = e sqrt((2N - K) / 2N) (``tests/calib/generic/test_calibrate.py``). The matching's
error is smooth over a board (one cell's homography and quadratic err alike at neighbouring
pixels), so each grid's pose absorbs more of it than 6 parameters' share: measured over five
scenes (seeds 0-3, 14-24 grids) the ratio is 0.62-0.69, below the 0.79-0.90 of independent noise.
Below 0.5 the fit would be fitting the matches' error; above 0.85 it leaves error a correct fit
removes. The mirror's own departure from a centre there (0.051 mm RMS, from the exact maps without
noise) is 45 times below the matches' error, so the model selection must keep central: its F
statistic stays near 1 (no departure beyond the noise).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from rigcal.app.cli import main
from rigcal.app.demos.generic import rendered_matches, simulate
from rigcal.drivers.sim.generic_scenes import exact_matches

SEED, GRIDS = 2, 14
#: kind -> (seed, grids) of the scenes through ``rigcal demo``
CASES = {"spherical": (SEED, GRIDS), "fisheye": (0, 16)}
_RUNS: dict[str, tuple] = {}


def _run(kind: str, tmp_path_factory) -> tuple[int, dict, object]:
    """``rigcal demo --scenario generic-KIND-images --json`` on the kind's scene, run once."""
    if kind not in _RUNS:
        import contextlib
        import io

        seed, grids = CASES[kind]
        out = tmp_path_factory.mktemp(f"generic-{kind}-images") / "demo"
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main(["demo", "--scenario", f"generic-{kind}-images", "--poses", str(grids),
                         "--seed", str(seed), "--out", str(out), "--json"])
        _RUNS[kind] = (code, json.loads(buf.getvalue()), out)
    return _RUNS[kind]


def _match_errors(kind: str) -> dict:
    """(grid, lattice pixel) -> squared distance (m²) of the match from images to the exact map."""
    seed, grids = CASES[kind]
    cam, scene, exact = simulate(kind, seed, grids)
    m, _ = rendered_matches(cam, scene, exact.lattice, seed)
    truth = {g.name: g for g in exact_matches(cam, exact.lattice, scene).grids}
    out = {}
    for g in m.grids:
        where = {int(p): i for i, p in enumerate(truth[g.name].pixel)}
        for p, x in zip(g.pixel, g.points):
            if int(p) in where:
                out[(g.name, int(p))] = float(np.sum((x - truth[g.name].points[where[int(p)]]) ** 2))
    return out


@pytest.fixture(scope="module")
def spherical_demo(tmp_path_factory):
    return _run("spherical", tmp_path_factory)


@pytest.fixture(scope="module")
def match_errors():
    return _match_errors("spherical")


def test_spherical_demo_from_rendered_images_poses_every_grid(spherical_demo):
    code, s, out = spherical_demo
    # a ray table has no covariance: the verdict cannot vouch for the whole image, so exit 1
    assert code == 1 and s["ok"] is False
    v = yaml.safe_load((out / "results" / "validation.yaml").read_text())
    assert v["matches"] == "rendered images"
    assert v["grids_left_out"] == {} and v["unposed_grids"] == [] and s["views"] == GRIDS
    assert v["checks"]["generic_posed_grids"]["pass"]
    assert s["truth_comparison_pass"] is True
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert len(truth["T_cam_grid"]) == GRIDS


def test_spherical_table3_central_rms_is_what_the_matches_error_leaves(spherical_demo, match_errors):
    _, s, _ = spherical_demo
    row = s["table3"]["central"]
    n, rays, grids = row["points"], row["rays"], row["images"]
    k = 2 * rays + 3 + 6 * (grids - 1)
    e2 = [d for (g, _), d in match_errors.items()]
    assert len(e2) == n  # every match from the images is one of the bundle's observations
    expected = np.sqrt(np.mean(e2) * (2 * n - k) / (2 * n))
    cal = yaml.safe_load((spherical_demo[2] / "results" / "validation.yaml").read_text())
    error = cal["match_error_rms_m"]
    np.testing.assert_allclose(error, np.sqrt(np.mean(e2)), rtol=1e-9)
    generic = _generic_extra(spherical_demo)  # the chosen calibration is the central one
    assert generic["images"] == grids and generic["rms_percent"] == pytest.approx(row["rms_percent"])
    rms_m = generic["rms_m"]
    assert 0.5 < rms_m / expected < 0.85
    # and more than what the mirror's departure from a centre alone leaves
    assert rms_m > 10 * cal["departure_from_central_rms_m"]


def test_spherical_model_selection_keeps_central_when_the_mirror_hides_in_the_noise(spherical_demo):
    _, s, out = spherical_demo
    v = yaml.safe_load((out / "results" / "validation.yaml").read_text())
    assert v["departure_from_central_rms_m"] < v["match_error_rms_m"] / 10
    assert v["expected_model"] == "central" and "no model selection can see it" in v["expected_model_reason"]
    assert s["model"] == "central" and s["method"] == "generic-central"
    assert s["selection"]["F"] < 3  # the central residual is the noise's (F about 1)
    # the central rays against the truth, after the mirror's reflection: within a few matching errors
    # (2.3 mm at the grids' 0.3-0.6 m is 0.2-0.45 deg)
    assert v["ray_angle_rms_deg"] < 1.0


def _generic_extra(demo) -> dict:
    from rigcal.calib.io.calibration_yaml import read_calibration

    return read_calibration(demo[1]["calibration"]).extra["generic"]


def test_spherical_table4_circle_fits_are_what_the_two_errors_give(spherical_demo):
    """Table 4 from rendered images: a 0.9 m grid on a turntable 0.6 m before the mirror, 19
    positions 6° apart (the report's 19), rendered, detected, matched and posed with each
    calibration's rays. Two errors make the circle fits' RMS: the turntable images' own (the true
    rays of the same pixels on the same matches: 0.211 %) and the calibration's (its rays on the
    exact maps of the same pixels: 0.237 %); about independent, the central figure is their sum in
    quadrature. They are not independent: the calibrated rays were fitted to matches whose
    interpolation errors the turntable's matches share (the same lens, the same cells' bending), so
    they absorb part of them and the two partly cancel: measured 0.89 of the sum here (0.283 %
    against 0.318 %), 0.86 on the full 24-grid demo, 0.71 on the full fisheye demo (its calibrated
    rays pose the rendered turntable better than the true ones: 0.087 % against 0.106 %); below 0.6
    or above 1.2 of it, something else is at work (a pose lost, rays wrong where the turntable is).

    The order is the exact-map test's (``tests/calib/generic/test_dense_and_validation.py``), not
    the report's: the mirror's departure from a centre is below the matches' error, and each
    non-central line, fitted to the few points of its pixel, poses new grids worse (0.858 %)."""
    _, s, out = spherical_demo
    t4 = yaml.safe_load((out / "results" / "validation.yaml").read_text())["table4"]
    assert t4["positions"] == 19 and t4["grids_left_out"] == {}
    expected = np.hypot(t4["central_truth_rays_percent"], t4["central_calibration_only_percent"])
    assert 0.6 < t4["central"] / expected < 1.2
    assert t4["central"] < t4["non-central"]
    assert any(line.startswith("Table 4 central: 19 positions") for line in s["demo_lines"])


def test_fisheye_demo_from_rendered_images(tmp_path_factory):
    """The fisheye's demo from rendered images at 16 grids (seed 0; the full demo has 23): all used
    and posed, central chosen; Table 3's central RMS is what the matches' error leaves (0.75 of it;
    0.72-0.84 over five fisheye scenes, so the spherical bounds hold), and Table 4 within the bounds
    of the two errors in quadrature."""
    code, s, out = _run("fisheye", tmp_path_factory)
    assert code == 1 and s["ok"] is False  # no covariance: the verdict cannot vouch for the image
    v = yaml.safe_load((out / "results" / "validation.yaml").read_text())
    assert v["grids_left_out"] == {} and v["unposed_grids"] == [] and s["views"] == 16
    assert s["model"] == "central" and s["truth_comparison_pass"] is True
    row = s["table3"]["central"]
    # every grid posed, so the matches' RMS error against the exact maps is the bundle's observations'
    # (the demo's figure; recomputed independently in the spherical test above)
    n, k = row["points"], 2 * row["rays"] + 3 + 6 * (row["images"] - 1)
    expected = v["match_error_rms_m"] * np.sqrt((2 * n - k) / (2 * n))
    assert 0.5 < _generic_extra((code, s, out))["rms_m"] / expected < 0.85
    t4 = v["table4"]
    assert t4["positions"] == 14 and t4["grids_left_out"] == {}
    both = np.hypot(t4["central_truth_rays_percent"], t4["central_calibration_only_percent"])
    assert 0.6 < t4["central"] / both < 1.2 and t4["central"] < t4["non-central"]
    # the rays against the truth: a few matching errors (some 2 mm at 0.3-0.9 m)
    assert v["ray_angle_rms_deg"] < 1.0
