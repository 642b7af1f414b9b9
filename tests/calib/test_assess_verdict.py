"""The verdict of a calibration (calib/assess.py, calib/noise.py, calib/verdict.py).

Synthetic views of a chessboard through a known camera with Gaussian corner noise: where the
board reached, how far the calibration is from the truth, and what the verdict says of it.
"""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.assess import (
    REFERENCE_KEY,
    AssessOptions,
    assess_calibration,
    combined_sigma,
    uncertainty_reference,
    uncovered_regions,
    whole_image_uncertainty,
)
from rigcal.calib.compare import PixelGrid, projection_difference
from rigcal.calib.detect import Detection
from rigcal.calib.geometry import T_from_rvec_tvec
from rigcal.calib.model_selection import select_model
from rigcal.calib.models.kannala_brandt import KannalaBrandt
from rigcal.calib.noise import detector_noise
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.uncertainty import calibration_uncertainty
from rigcal.calib.verdict import NOT_TRUSTWORTHY, TRUSTWORTHY, Verdict, VerdictCheck
from rigcal.testing.board_views import SIZE, TRUTH
from rigcal.testing.board_views import board_views as views


def solve(dets, model="pinhole-opencv", distortion=("k1", "k2", "p1", "p2", "k3")):
    opts = CalibrationOptions(model=model, model_options={"distortion": list(distortion)} if distortion else {})
    cal = calibrate_rig(dets, {"cam0": SIZE}, opts)
    refit = (lambda sub: calibrate_rig(sub, {"cam0": SIZE}, opts))  # noqa: E731
    return cal, refit


def by_name(verdict: Verdict, name: str) -> VerdictCheck:
    return next(c for c in verdict.checks if c.name == name)


# --- the detector's noise -----------------------------------------------------------------------
@pytest.mark.parametrize("noise_px", [0.05, 0.3])
def test_the_noise_estimate_recovers_the_corner_noise_from_the_detections_alone(noise_px):
    est = detector_noise(views(TRUTH, n=20, spread=1.0, noise_px=noise_px, seed=1)["cam0"])
    # ~1,000 third differences: the median-based estimate's relative σ is about 4 %
    assert est.samples > 800
    assert est.sigma_px == pytest.approx(noise_px, rel=0.12)


def test_the_noise_estimate_takes_unequal_spacings_as_zhangs_squares_have():
    # squares of 2 cm with 1 cm gaps: the corners' x values are 0, 2, 3, 5, 6, 8 … cm
    xs = np.array([0, 2, 3, 5, 6, 8, 9, 11]) * 0.01
    grid = np.array([[x, y, 0.0] for y in xs for x in xs])
    rng = np.random.default_rng(3)
    dets = {}
    for k in range(12):
        T = T_from_rvec_tvec(np.radians(rng.uniform(-30, 30, 3)) * [1, 1, 0.2], [-0.05, -0.05, 0.5])
        q = TRUTH.project(grid @ T[:3, :3].T + T[:3, 3]) + rng.normal(0, 0.1, (grid.shape[0], 2))
        dets[k] = Detection(np.arange(grid.shape[0]), q, grid)
    est = detector_noise(dets)
    assert est.samples > 500
    assert est.sigma_px == pytest.approx(0.1, rel=0.12)


def test_no_noise_estimate_from_scattered_points():
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(0, 0.3, (40, 2)), np.zeros(40)]
    est = detector_noise({0: Detection(np.arange(40), TRUTH.project(p + [0, 0, 0.5]), p)})
    assert not est.known


# --- verdicts -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def covered():
    dets = views(TRUTH, n=24, spread=1.0, noise_px=0.1, seed=2)
    cal, refit = solve(dets, distortion=("k1", "k2"))
    return dets, cal, assess_calibration(cal, dets, refit=refit)


def test_a_calibration_of_views_over_the_whole_image_is_trustworthy(covered):
    dets, cal, verdict = covered
    assert verdict.passed, verdict.line()
    assert verdict.line() == TRUSTWORTHY
    fit = by_name(verdict, "fit")
    # a model that fits leaves an RMS of √2 σ of the noise (here 0.1 px per coordinate)
    assert fit.value == pytest.approx(np.sqrt(2) * 0.1, rel=0.1)
    assert by_name(verdict, "uncertainty").value < 0.5
    # the truth is where the uncertainty says: the whole-image difference is a few σ at most
    diff = projection_difference(TRUTH, cal.cameras["cam0"].model, grid_step_px=24)
    assert np.nanmax(diff.diff_px) < 4 * by_name(verdict, "uncertainty").value


def test_a_calibration_of_views_in_the_image_centre_only_is_not_trustworthy_and_names_the_corners():
    dets = views(TRUTH, n=16, spread=0.15, noise_px=0.1, seed=4, distance_m=0.9)
    cal, refit = solve(dets)
    verdict = assess_calibration(cal, dets, refit=refit)
    assert not verdict.passed
    u = by_name(verdict, "uncertainty")
    assert not u.passed and u.value > 0.5
    assert set(uncovered_regions(cal, "cam0", dets["cam0"])) >= {"top-left", "top-right", "bottom-left",
                                                                    "bottom-right"}
    assert "top-left" in u.action and "bottom-right" in u.action
    line = verdict.line()
    assert line.startswith(NOT_TRUSTWORTHY + ": ") and "uncertainty[cam0]" in line
    # the fit itself is fine: what fails is what the data cannot say
    assert by_name(verdict, "fit").passed


def test_a_pinhole_fitted_to_a_wide_fisheye_fails_the_fit_check():
    # corners to ~75° off the axis, where r = f θ and a pinhole's f tan θ part ways
    fisheye = KannalaBrandt(SIZE, np.array([200.0, 200.0, 320.0, 240.0, 0.05, -0.01, 0.002, 0.0]))
    dets = views(fisheye, n=10, spread=1.0, noise_px=0.03, seed=5, distance_m=0.35)
    cal, _ = solve(dets)
    fit = by_name(assess_calibration(cal, dets, AssessOptions(cross_validation=False)), "fit")
    assert not fit.passed
    assert fit.value > 2 * fit.limit  # 5 × the noise: a lens the model cannot represent
    assert "does not fit the lens" in fit.action


def test_a_term_the_data_cannot_support_is_named():
    dets = views(TRUTH, n=12, spread=0.3, noise_px=0.2, seed=6, distance_m=0.8)
    cal, _ = solve(dets)
    ident = by_name(assess_calibration(cal, dets, AssessOptions(cross_validation=False)), "identifiability")
    assert not ident.passed
    assert "k3" in ident.detail and "k3" in ident.action


def test_a_negligible_term_pinned_near_zero_is_supported(covered):
    # p1 and p2 are 0 in the truth: σ larger than the value, but a σ that moves no pixel by 0.5 px
    dets, _, _ = covered
    cal, _ = solve(dets, distortion=("k1", "k2", "p1", "p2"))
    ident = by_name(assess_calibration(cal, dets, AssessOptions(cross_validation=False)), "identifiability")
    assert ident.passed, ident.detail


def test_a_method_without_covariance_or_detections_is_never_trustworthy(covered):
    dets, cal, _ = covered
    cal2 = calibrate_rig(dets, {"cam0": SIZE}, CalibrationOptions(model_options={"distortion": ["k1", "k2"]}))
    cal2.extra.pop("covariance")
    verdict = assess_calibration(cal2, None)
    assert not verdict.passed
    assert not by_name(verdict, "fit").passed and "no board corners" in by_name(verdict, "fit").detail
    assert "no covariance" in by_name(verdict, "uncertainty").detail


def test_a_methods_own_failed_check_fails_the_verdict(covered):
    dets, cal, _ = covered
    cal.checks = [VerdictCheck("handeye_residual", 9.0, 3.0, "σ", False, "the stage did not move as commanded",
                               "check the step size")]
    try:
        verdict = assess_calibration(cal, dets, AssessOptions(cross_validation=False))
    finally:
        cal.checks = []
    assert not verdict.passed
    assert "handeye_residual 9 σ (limit 3 σ)" in verdict.line() and "check the step size" in verdict.line()


def test_the_verdict_survives_calibration_yaml(covered, tmp_path):
    from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration

    _, cal, verdict = covered
    cal.verdict = verdict
    write_calibration(cal, tmp_path / "c.yaml")
    text = (tmp_path / "c.yaml").read_text()
    assert text.index("verdict:") < text.index("cameras:")
    back = read_calibration(tmp_path / "c.yaml").verdict
    assert back.to_dict() == verdict.to_dict()


# --- the predicted uncertainty against the truth ------------------------------------------------
def test_the_predicted_worst_sigma_is_as_far_from_the_actual_worst_error_as_an_honest_sigma_is():
    """The whole image's worst σ the verdict predicts against its worst actual error (the truth
    against the calibration, after the same compensating rotation), over 40 sessions through
    ``--model auto`` whose views reach the middle third, half, three quarters or all of the image.

    Where the board stopped short of the corners one term (k3, or k2 beside it) carries nearly all
    the corner's error, so actual / σ is one draw of |z|, z ~ N(0, 1): its median is 0.67, and no
    predicted value, however exact, puts more than 58 % of such ratios in [0.5, 2] (the most
    P(c/2 ≤ |z| ≤ 2c) reaches, at c ≈ 0.9; 78 % for an error spread over two directions). So the
    test asks what an honest σ gives: a median of |z| (0.67 ± 0.13 for 40 draws: in [0.42, 0.92]),
    no more optimistic ratios (above 2) than |z| > 2 gives (4.6 %, at most 5 of 40), and at least
    half in [0.5, 2]. Measured (``make bench``, bench_verdict_sigma): 65 % in [0.5, 2], 32 % below,
    2 % above, median 0.80. A σ half as large puts 16 of 40 above 2 (median 1.6); one twice as
    large gives a median of 0.40 and 40 % in [0.5, 2]: each fails."""
    ratios = []
    for seed in range(40):
        spread = (0.3, 0.5, 0.75, 1.0)[seed % 4]
        dets = views(TRUTH, n=16, spread=spread, noise_px=0.15, seed=1000 + seed // 4)
        cal = select_model(dets, {"cam0": SIZE}, CalibrationOptions())
        cal.extra[REFERENCE_KEY] = uncertainty_reference(cal, dets)
        maps = whole_image_uncertainty(cal, "cam0", distance_m=0.55, grid_step_px=24)
        sigma = combined_sigma(maps)
        diff = projection_difference(TRUTH, cal.cameras["cam0"].model, distance_m=0.55, grid_step_px=24)
        assert diff.diff_px.shape == sigma.shape == PixelGrid.over(SIZE, 24).shape
        ratios.append(np.nanmax(diff.diff_px) / np.nanmax(sigma))
    ratios = np.array(ratios)
    shown = np.round(np.sort(ratios), 2)
    assert 0.42 <= np.median(ratios) <= 0.92, shown
    assert np.sum(ratios > 2.0) <= 5, shown
    assert np.mean((ratios >= 0.5) & (ratios <= 2.0)) >= 0.5, shown


def test_a_lean_model_on_views_of_the_centre_fails_coverage_where_its_sigma_would_not():
    """k1 alone, fitted where the board stayed near the centre: its σ at the edges is small, its
    error there (k2 of the truth, unseen) is not; the coverage check names the regions."""
    dets = views(TRUTH, n=16, spread=0.15, noise_px=0.1, seed=4, distance_m=0.9)
    cal, _ = solve(dets, distortion=("k1",))
    verdict = assess_calibration(cal, dets, AssessOptions(cross_validation=False))
    u = calibration_uncertainty(cal, "cam0", distance_m=0.9, grid_step_px=24)
    diff = projection_difference(TRUTH, cal.cameras["cam0"].model, distance_m=0.9, grid_step_px=24)
    assert np.nanmax(diff.diff_px) > 3 * np.nanmax(u.sigma_px)  # the σ alone would be wrong in the user's favour
    cov = by_name(verdict, "coverage")
    assert not cov.passed and cov.value >= 4
    assert "top-left" in cov.action and "bottom-right" in cov.action
    assert not verdict.passed


def test_views_over_the_whole_image_cover_every_region(covered):
    _, _, verdict = covered
    cov = by_name(verdict, "coverage")
    assert cov.passed and cov.value == 0


def test_the_cross_validation_halves_refit_only_the_views_the_full_fit_kept(covered):
    """A view the full fit left out (here two with 5 corners, below the 6 a view needs) is in
    neither half: the halves test the calibration that was made."""
    dets, _, _ = covered
    cam = dict(dets["cam0"])
    for k in ("900", "901"):
        d = cam["000"] if "000" in cam else next(iter(cam.values()))
        cam[k] = Detection(d.ids[:5], d.q[:5] + 40.0, d.p_board[:5])
    few = {"cam0": cam}
    cal, refit = solve(few, distortion=("k1", "k2"))
    kept = {v.name for v in cal.views}
    assert {"900", "901"}.isdisjoint(kept) and len(kept) == len(dets["cam0"])
    seen: list[set[str]] = []

    def spy(sub):
        seen.append({str(k) for k in sub["cam0"]})
        return refit(sub)

    cv = by_name(assess_calibration(cal, few, refit=spy), "cross_validation")
    assert len(seen) == 2 and seen[0] | seen[1] == kept and not seen[0] & seen[1]
    assert abs(len(seen[0]) - len(seen[1])) <= 1
    assert np.isfinite(cv.value)


# --- the whole-image σ of a lean model: the richer models of its family refitted beside it ------
def test_a_lean_models_uncertainty_averages_the_richer_models_by_their_evidence():
    """k1 alone on views of the image centre (the truth has k2 = 0.08): its own σ is 11 × below
    its worst error over the image (2.5 px against 29 px). The four richer models of the ladder,
    refitted on the same corners, hold the rest of the evidence (BIC weights 0.17 in all; k1 k2
    0.16, 275 px from k1 at the worst corner, σ 131 px); the radius holding 68.3 % of the mixture
    is 3.4 px there, still under the actual error (the centre does not show how large k2 is), but
    the check fails, naming every model with its weight."""
    dets = views(TRUTH, n=16, spread=0.15, noise_px=0.1, seed=4, distance_m=0.9)
    cal, _ = solve(dets, distortion=("k1",))
    u = by_name(assess_calibration(cal, dets, AssessOptions(cross_validation=False)), "uncertainty")
    ref = cal.extra[REFERENCE_KEY]
    assert [m["label"] for m in ref["models"]] == [
        "pinhole-opencv k1 k2", "pinhole-opencv k1 k2 k3", "pinhole-opencv k1 k2 p1 p2",
        "pinhole-opencv k1 k2 p1 p2 k3"]
    # the same corners: each refit fits them as well as the calibration (it holds k1 alone too)
    for m in ref["models"]:
        assert m["cameras"]["cam0"]["rms_px"] <= cal.cameras["cam0"].rms_px * (1 + 1e-9)
    weights = [ref["calibrated"]["weight"], *(m["weight"] for m in ref["models"])]
    assert sum(weights) == pytest.approx(1.0, abs=1e-12)
    # one more term's BIC penalty (ln 2n = 7.2) against a χ² gain of about 3: k1 k2 is 5 × less likely
    assert 0.1 < ref["models"][0]["weight"] < 0.3 and ref["calibrated"]["weight"] > 0.7
    maps = whole_image_uncertainty(cal, "cam0", distance_m=0.9, grid_step_px=24)
    diff = projection_difference(TRUTH, cal.cameras["cam0"].model, distance_m=0.9, grid_step_px=24)
    actual = float(np.nanmax(diff.diff_px))
    own = float(np.nanmax(maps[0].sigma_px))
    assert actual > 5 * own
    assert not u.passed and u.value == pytest.approx(float(np.nanmax(combined_sigma(maps))))
    assert own < u.value < actual
    assert "the calibrated pinhole-opencv k1 weight 0.8" in u.detail
    assert "the pinhole-opencv k1 k2 refitted on the same corners weight 0.1" in u.detail


@pytest.fixture(scope="module")
def centre_auto():
    """``--model auto`` on views that reach the middle third of the image: the calibration, assessed."""
    dets = views(TRUTH, n=16, spread=0.3, noise_px=0.15, seed=300)
    cal = select_model(dets, {"cam0": SIZE}, CalibrationOptions())
    assess_calibration(cal, dets, AssessOptions(cross_validation=False))
    return cal


def test_the_richer_models_weights_follow_the_bic_of_model_selection(centre_auto):
    """On views of the image's middle, the verdict's refits and ``--model auto`` score the same
    models on the same corners: their BIC differences from the chosen model agree to a few
    units (the selection refits a candidate to a looser tolerance, from another start)."""
    cal = centre_auto
    ref = cal.extra[REFERENCE_KEY]
    scored = {c["label"]: c["score"] for c in cal.extra["model_selection"]["candidates"] if c["score"] is not None}
    chosen = cal.extra["model_selection"]["chosen"]
    for m in ref["models"]:
        ours = m["bic"] - ref["calibrated"]["bic"]
        theirs = scored[m["label"]] - scored[chosen]
        assert ours == pytest.approx(theirs, abs=3.0), (m["label"], ours, theirs)


def test_a_five_term_calibration_is_its_own_reference(covered):
    dets, _, _ = covered
    cal, _ = solve(dets)
    assert uncertainty_reference(cal, dets) is None
    assert [m.label for m in whole_image_uncertainty(cal, "cam0", distance_m=0.55, grid_step_px=48)] == [
        "the calibrated pinhole-opencv k1 k2 p1 p2 k3"]


def test_the_reference_survives_calibration_yaml(covered, tmp_path):
    from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration

    _, cal, _ = covered
    assert REFERENCE_KEY in cal.extra  # the k1 k2 calibration's verdict refitted k1 k2 k3, k1 k2 p1 p2, five terms
    write_calibration(cal, tmp_path / "c.yaml")
    back = read_calibration(tmp_path / "c.yaml")
    a = whole_image_uncertainty(cal, "cam0", distance_m=0.55, grid_step_px=48)
    b = whole_image_uncertainty(back, "cam0", distance_m=0.55, grid_step_px=48)
    assert [m.label for m in a] == [m.label for m in b] and len(a) == 4
    for ma, mb in zip(a, b, strict=True):
        assert mb.weight == ma.weight
        np.testing.assert_allclose(mb.sigma_px, ma.sigma_px, rtol=1e-9)
        np.testing.assert_allclose(mb.offset_px, ma.offset_px, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(combined_sigma(b), combined_sigma(a), rtol=1e-9)


def test_a_node_that_models_holding_much_of_the_weight_cannot_project_is_unbounded():
    """Where the calibrated model maps a ray and refitted models holding more than 31.7 % of the
    weight cannot project it, the judged σ is unbounded: the lean model's small σ alone never
    vouches for a pixel the evidence puts elsewhere. A model of negligible weight changes nothing."""
    from rigcal.calib.assess import ModelSigma
    from rigcal.calib.uncertainty import ProjectionUncertainty

    grid = PixelGrid.over(SIZE, 160)
    n = int(np.prod(grid.shape))

    def model(label, weight, sigma, offset):
        s = np.asarray(sigma, float).reshape(grid.shape)
        u = ProjectionUncertainty(grid, s, s, np.zeros((*grid.shape, 2, 2)), np.ones(grid.shape, bool), "camera", 0.5)
        return ModelSigma(label, weight, u, np.asarray(offset, float).reshape(grid.shape))

    own = np.full(n, 0.1)
    own[0] = np.nan  # a node the calibrated model maps no ray to
    ref = np.full(n, 0.3)
    ref[1] = np.nan  # a node the reference cannot project
    zero, ref_zero = np.where(np.isfinite(own), 0.0, np.nan), np.where(np.isfinite(ref), 0.0, np.nan)
    heavy = combined_sigma([model("own", 0.5, own, zero), model("ref", 0.5, ref, ref_zero)])
    assert np.isnan(heavy[0, 0]) and np.isinf(heavy.ravel()[1])
    light = combined_sigma([model("own", 1 - 1e-12, own, zero),
                            model("ref", 1e-12, ref, ref_zero)]).ravel()
    np.testing.assert_allclose(light[1:], 0.1, rtol=1e-9)




def test_a_reference_stored_before_the_models_were_weighted_counts_as_one_model_with_all_the_weight(covered):
    """calibration.yaml written before the average kept one refit (``label``, ``cameras``,
    ``covariance``): read back, that refit holds all the weight, so the judged σ is its radius
    about the calibrated projection (its offset and σ), never the calibrated model's σ alone."""
    import copy

    from rigcal.calib.assess import reference_models

    _, cal, _ = covered
    old = copy.deepcopy(cal)
    top = cal.extra[REFERENCE_KEY]["models"][-1]
    old.extra[REFERENCE_KEY] = {"label": top["label"], "covariance": top["covariance"],
                                "cameras": {c: {k: v for k, v in e.items() if k != "T_rig_cam"}
                                            for c, e in top["cameras"].items()}}
    own, refs = reference_models(old, "cam0")
    assert own == 0.0 and [r.weight for r in refs] == [1.0]
    maps = whole_image_uncertainty(old, "cam0", distance_m=0.55, grid_step_px=48)
    now = whole_image_uncertainty(cal, "cam0", distance_m=0.55, grid_step_px=48)
    np.testing.assert_allclose(maps[1].sigma_px, now[-1].sigma_px, rtol=1e-9)
    s = combined_sigma(maps)
    assert np.all(s >= maps[1].sigma_px * (1 - 1e-9))  # its own σ at the least
    assert np.all(s >= np.abs(maps[1].offset_px) * (1 - 1e-9))
