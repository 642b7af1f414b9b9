"""The turntable-only scenario through ``rigcal demo``: the board never leaves the image's centre,
``--model auto`` keeps the lean model the identifiability rule allows (k1 p1 p2: cam1's k2 has a
σ above its value), and the verdict's whole-image σ averages the projection over that model and
the richer models of its family refitted on the same corners, by their evidence
(``calib/assess.py``, ``calib/model_average.py``).

The lean model's own σ at the image corners (0.45 / 0.38 px) is far below its error there
(8.95 / 10.0 px): it cannot contain its own bias. The corners' BIC prefers k1 k2 p1 p2 (weight
0.994; the five terms 0.006, the calibrated model 1e-5): it lies 12.1 / 4.7 px from the
calibrated projection at the corners, with a σ of 1.94 / 6.91 px. The radius holding 68.3 % of
the average is 13.1 / 8.59 px at the worst corner: the predicted worst-corner σ is within a
factor 2 of the actual worst-corner error (actual / predicted 0.68 and 1.16).

Calibrated explicitly with the five terms (``--model pinhole``), the same session gives another
fit (k3 0.54 / −0.62), the family's richest, so its own σ is the verdict's: 16.3 px at cam0's
corners against an actual 61.6 px (3.8×), and at cam1's one corner its fit maps a ray to 3439 px
against 85 px (the other three have none), though its intrinsics' error under its covariance is
an ordinary χ²₉ draw (tested below). The pixel σ depends on the rays it is taken at, and past the
corners seen those are the fit's extrapolation.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.special import chdtri

from rigcal.app.cli import main
from rigcal.app.demos.turntable import truth_errors, truth_model
from rigcal.calib.calibration import Calibration
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.yamlsafe import load_yaml, read_text
from rigcal.calib.uncertainty import camera_covariance

CAMERAS = ("cam0", "cam1")


def check(s: dict, name: str, camera: str) -> dict:
    return next(c for c in s["verdict"]["checks"] if c["name"] == name and c["camera"] == camera)


def test_turntable_only_uncertainty_fails_with_the_rich_models_sigma_in_both_cameras(turntable_only_demo) -> None:
    _, status, s = turntable_only_demo
    assert status == 1 and s["ok"] is False and s["verdict"]["line"].startswith("NOT TRUSTWORTHY")
    for cam in CAMERAS:
        cov = check(s, "coverage", cam)
        assert not cov["pass"] and cov["value"] >= 3 and "bottom-left" in cov["action"]
        u = check(s, "uncertainty", cam)
        # named in the one line, with the regions to capture as its action
        assert f"uncertainty[{cam}]" in s["verdict"]["line"] and u["action"] == cov["action"]
        # the lean model alone gives cam0 0.45 px, under the 0.5 px limit: it would pass
        assert not u["pass"] and u["value"] > 10 * u["limit"], u
        assert "the calibrated pinhole-opencv k1 p1 p2 weight " in u["detail"]
        assert "the pinhole-opencv k1 k2 p1 p2 refitted on the same corners weight 0.99" in u["detail"]
        assert "the pinhole-opencv k1 k2 p1 p2 k3 refitted on the same corners weight " in u["detail"]


def test_turntable_only_predicted_worst_corner_sigma_is_within_a_factor_2_of_the_actual_error(turntable_only_demo):
    _, _, s = turntable_only_demo
    for cam in CAMERAS:
        e = s["truth_error"][cam]
        own = next(v for k, v in e["corner_sigma_by_model_px"].items() if k.startswith("the calibrated "))
        weights = e["weight_by_model"]
        # the corners' evidence is for k2: the model the identifiability rule refused holds the weight
        assert weights["the pinhole-opencv k1 k2 p1 p2 refitted on the same corners"] > 0.9, weights
        assert e["corners_without_sigma"] == 0
        assert e["predicted_corner_sigma_px"] == s["predicted_corner_sigma_px"][cam]
        actual = s["actual_corner_error_px"][cam]
        assert actual > 15 * own  # the lean model's own σ cannot hold its bias (20 × and 26 × below)
        ratio = actual / e["predicted_corner_sigma_px"]
        assert 0.5 <= ratio <= 2.0, e


# --- the five-term model calibrated explicitly on the same session ----------------------------
def run_cli(*args: str) -> tuple[int, dict]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main([*args, "--json"])
    return status, json.loads(buf.getvalue().strip().splitlines()[-1])


@pytest.fixture(scope="module")
def five_term(turntable_only_demo, tmp_path_factory) -> tuple[int, dict, Calibration, dict]:
    """``rigcal calibrate SESSION --model pinhole --json`` (k1 k2 p1 p2 k3, OpenCV's five terms) on
    the turntable-only session, written beside it: exit status, summary, calibration, truth."""
    session = turntable_only_demo[0]
    out = tmp_path_factory.mktemp("five-term")
    status, s = run_cli("calibrate", str(session), "--model", "pinhole", "--out", str(out / "calibration.yaml"),
                        "--recording", str(out / "calibration.rrd"), "--no-progress")
    truth = load_yaml(read_text(session / "truth.yaml"), "truth.yaml")
    return status, s, read_calibration(out / "calibration.yaml"), truth


def test_the_five_term_model_on_the_centre_alone_is_not_trustworthy(five_term) -> None:
    status, s, cal, truth = five_term
    assert status == 1 and s["ok"] is False and s["verdict"]["line"].startswith("NOT TRUSTWORTHY")
    errors = truth_errors(cal, truth)
    for cam in CAMERAS:
        assert cal.cameras[cam].model.options()["distortion"] == ["k1", "k2", "p1", "p2", "k3"]
        u = check(s, "uncertainty", cam)
        e = errors[cam]
        figures = (f"{cam}: predicted worst-corner σ {e['predicted_corner_sigma_px']} px "
                   f"({e['corners_without_sigma']} of 4 corners without one) against the actual "
                   f"worst-corner error {e['corner_error_px']:.3g} px")
        # the model is its family's richest: no reference is refitted, its own σ is the verdict's
        assert "refitted" not in u["detail"], u
        assert not u["pass"] and u["value"] > 20 * u["limit"], figures
        # the centre is right; the corners, tens of pixels off, are what no corner constrains
        assert e["focus_max_px"] < 0.1 and e["corner_error_px"] > 20, figures


def test_the_five_term_models_covariance_holds_its_error_against_the_truth(five_term) -> None:
    """What the σ is made of, against the simulator's truth: the intrinsics' error ``δθ`` (9 terms)
    under the covariance the calibration stored is one draw of χ²₉, inside its central 99.8 %
    ([1.15, 27.9]; measured 11.1 and 3.6), so the covariance is neither too small nor too large
    by a factor 2 in σ (which would move these to 44 / 14 or 2.8 / 0.9, one of each pair out).

    The pixel σ at the image corners is another matter (printed here): the verdict takes it at
    the rays the calibrated model gives the corner pixels, and where no corner was seen those
    are far from the true ones (cam1's fit folds, so 3 of its 4 corners have no ray at all):
    16.3 px against an actual 61.6 px (cam0), 3439 px at cam1's one corner against 85 px. Along
    the error at the true rays the same covariance gives 25 and 142 px (z 2.4 and 0.57)."""
    _, _, cal, truth = five_term
    errors = truth_errors(cal, truth)
    lo, hi = float(chdtri(9, 0.999)), float(chdtri(9, 0.001))
    for cam in CAMERAS:
        cov = camera_covariance(cal, cam)
        names = cov.intrinsic_names
        assert len(names) == 9
        est = cal.cameras[cam].model.params_dict()
        true = truth_model(truth["cameras"][cam]).params_dict()
        d = np.array([est[n] - true.get(n, 0.0) for n in names])
        S = cov.matrix[:len(names), :len(names)]
        m2 = float(d @ np.linalg.solve(S, d))
        e = errors[cam]
        assert lo <= m2 <= hi, (f"{cam}: (δθ)ᵀ Σ⁻¹ δθ = {m2:.3g}, χ²₉ central 99.8 % [{lo:.3g}, {hi:.3g}]; "
                                f"predicted worst-corner σ {e['predicted_corner_sigma_px']} px against the "
                                f"actual {e['corner_error_px']:.3g} px")


# --- the report shows the σ the verdict judged ---------------------------------------------------
@pytest.fixture(scope="module")
def lean_report(turntable_only_demo, tmp_path_factory) -> tuple[int, dict, str, Path]:
    """``rigcal report SESSION --json`` of the turntable-only session (its lean k1 p1 p2 model),
    written beside it, with its recording: exit status, summary, page, recording."""
    session = turntable_only_demo[0]
    out = tmp_path_factory.mktemp("lean-report") / "report.html"
    status, s = run_cli("report", str(session), "--out", str(out), "--no-cross-validation", "--no-progress")
    return status, s, out.read_text(encoding="utf-8"), out.with_suffix(".rrd")


def test_the_reports_uncertainty_map_is_the_sigma_the_verdict_judged(turntable_only_demo, lean_report) -> None:
    """The lean model's own σ stays under 0.5 px over the whole image (0.45 / 0.38 px); the map,
    its colour bar, its table and the report's summary show the verdict's worst value instead
    (13.1 / 8.59 px), mostly from k1 k2 p1 p2 refitted beside it, named in the caption with every
    model's weight."""
    from rigcal.app.output.recording import recorded_entities

    _, _, demo = turntable_only_demo
    status, s, page, recording = lean_report
    assert status == 1 and s["ok"] is False
    section = re.search(r'<section id="uncertainty">(.*?)</section>', page, re.S).group(1)
    for cam in CAMERAS:
        u = check(demo, "uncertainty", cam)
        reference = "the pinhole-opencv k1 k2 p1 p2 refitted on the same corners"
        assert s["uncertainty_worst_px"][cam] == pytest.approx(u["value"], rel=1e-9), (s["uncertainty_worst_px"], u)
        assert s["uncertainty_model"][cam] == reference
        caption = html.unescape(re.search(rf'<figure id="fig-uncertainty_{cam}">.*?<figcaption>(.*?)</figcaption>',
                                          section, re.S).group(1))
        assert f"to {u['value']:.3g} px (the largest value)" in caption, caption
        assert f"the worst mostly from {reference}" in caption and "the calibrated pinhole-opencv k1 p1 p2 " in caption
        row = re.search(rf'<tr><td class="l">{cam}</td>(.*?)</tr>', section).group(1)
        assert f"{u['value']:.4f}" in row, row
    entities = recorded_entities(recording)
    assert {f"/report/uncertainty_{cam}/caption" for cam in CAMERAS} <= entities, sorted(entities)


def test_the_printout_gives_each_models_weight_sigma_and_distance_at_the_corners(turntable_only_demo) -> None:
    from rigcal.app.demos.turntable import demo_lines

    _, _, s = turntable_only_demo
    lines = demo_lines(s)
    for cam in CAMERAS:
        e = s["truth_error"][cam]
        line = next(x for x in lines if x.startswith(f"  at {cam}'s corners, each model (weight, σ, distance"))
        label = "the pinhole-opencv k1 k2 p1 p2 refitted on the same corners"
        w, sig = e["weight_by_model"][label], e["corner_sigma_by_model_px"][label]
        off = e["corner_offset_by_model_px"][label]
        assert f"{label} {w:.3g}, {sig:.2f} px, {off:.2f} px" in line, line
    assert any(x.startswith("image corners, predicted σ against the actual error: cam0 13.07 px against 8.95 px")
               for x in lines), lines


def test_rigcal_calibrate_on_the_session_judges_the_same_sigma_as_the_demo(turntable_only_demo, tmp_path) -> None:
    """``rigcal calibrate SESSION`` (the default ``--model auto``) and the demo run one job: the
    same verdict line, the same σ in each camera's uncertainty check, the same model weights."""
    session, _, demo = turntable_only_demo
    status, s = run_cli("calibrate", str(session), "--out", str(tmp_path / "calibration.yaml"), "--no-progress")
    assert status == 1 and s["verdict"]["line"] == demo["verdict"]["line"]
    for cam in CAMERAS:
        assert check(s, "uncertainty", cam)["value"] == pytest.approx(check(demo, "uncertainty", cam)["value"],
                                                                      rel=1e-9)
    ref = read_calibration(tmp_path / "calibration.yaml").extra["uncertainty_reference"]
    assert [m["label"] for m in ref["models"]] == ["pinhole-opencv k1 k2 p1 p2", "pinhole-opencv k1 k2 p1 p2 k3"]
    assert ref["models"][0]["weight"] > 0.99 and ref["calibrated"]["weight"] < 1e-4
