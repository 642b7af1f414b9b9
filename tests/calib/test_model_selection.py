"""The model chosen from the data (``calib/model_selection.py``): on simulated views with a known
lens the chosen terms are those the truth has and the views can support; on Zhang's data the
chosen model reproduces his published values (a wide lens: ``tests/app/cli/test_calibrate_model_auto.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.calib.detect import Detection
from rigcal.calib.geometry import rotation_from_rvec
from rigcal.calib.identifiability import unsupported_terms
from rigcal.calib.io.points import read_points
from rigcal.calib.model_selection import select_model, selection_lines, selection_summary
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.uncertainty import camera_covariance
from rigcal.testing.synthetic_sweeps import synthetic_sweep

NOISE_PX = 0.1


def board_views(model, n: int, seed: int, *, distance_m: tuple[float, float] = (0.3, 0.6)) -> dict[str, Detection]:
    """``n`` views of a 9×6 board of 30 mm squares through ``model``, with Gaussian noise of
    NOISE_PX per coordinate: each board faces the camera, tilted by about 35°, its centre on the ray
    of a random pixel; corners outside the image are dropped, as a detector drops them."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(9) * 0.03, np.arange(6) * 0.03)
    board = np.column_stack([x.ravel() - 0.12, y.ravel() - 0.075, np.zeros(x.size)])
    ids = np.arange(len(board))
    w, h = model.image_size
    out: dict[str, Detection] = {}
    while len(out) < n:
        _, d = model.unproject(rng.uniform([0.1 * w, 0.1 * h], [0.9 * w, 0.9 * h])[None])
        d = d[0]
        ax = np.cross([0.0, 1.0, 0.0], d)
        ax /= np.linalg.norm(ax)
        R = np.column_stack([ax, np.cross(d, ax), d]) @ rotation_from_rvec(rng.normal(0, math.radians(23), 3))
        p = board @ R.T + d * rng.uniform(*distance_m)
        q = model.project(p)
        ok = np.all(np.isfinite(q), 1) & (q[:, 0] > 2) & (q[:, 0] < w - 3) & (q[:, 1] > 2) & (q[:, 1] < h - 3)
        if ok.sum() >= 20:
            out[str(len(out))] = Detection(ids[ok], q[ok] + rng.normal(0, NOISE_PX, (int(ok.sum()), 2)), board[ok])
    return out


def pinhole(size, **values) -> PinholeOpenCV:
    return PinholeOpenCV.from_values(size, {"p1": 0.0, "p2": 0.0, "k3": 0.0} | values)


def assert_supported(cal) -> None:
    """No term of the result is one the identifiability rule rejects (the verdict's own test)."""
    for cam, res in cal.cameras.items():
        cov = camera_covariance(cal, cam)
        assert unsupported_terms(cov.names, res.model.params_dict(), cov.matrix) == [], cam


def test_truth_without_k3_and_tangential_terms_keeps_neither():
    """The simulated rig's lens with k3 = p1 = p2 = 0: k1 k2 are chosen, neither k3 nor p1 p2;
    the noise estimate is the simulated one (σ of σ̂ ≈ 1.6 % with 2000 coordinates)."""
    size = (1280, 800)
    truth = pinhole(size, fx=1050.3, fy=1049.1, cx=642.7, cy=398.2, k1=-0.121, k2=0.052)
    cal = select_model({"cam0": board_views(truth, 20, 1)}, {"cam0": size})
    rec = selection_summary(cal)
    assert rec["terms"] == ["k1", "k2"], selection_lines(cal)
    assert cal.cameras["cam0"].model.distortion_names == ("k1", "k2")
    assert rec["noise_px"]["cam0"] == pytest.approx(NOISE_PX, rel=0.08)
    assert_supported(cal)
    by_label = {c["label"]: c for c in rec["candidates"]}
    # the larger models fit no better than the noise allows: each added zero term lowers the sum
    # of squares by σ²·χ²₁ (below 9σ² with 99.7 %), less than its BIC penalty ln n ≈ 7.7 (refitted,
    # or predicted by the Wald statistic of the five-term fit)
    assert 0.0 < by_label["pinhole-opencv k1 k2 k3"]["delta"] < math.log(2 * by_label["pinhole-opencv k1 k2"]["points"])
    # the lens' barrel (k1 −0.12: 16 px at the image corners) rules out no distortion by far,
    # whether refitted or predicted from the reference's covariance
    nodist = by_label["pinhole-opencv (no distortion)"]
    assert nodist["rejected"] and nodist["delta"] > 1000
    assert rec["wide"] is None  # 20 views within 60° of the axis: no fisheye fits tried


def test_strong_k3_is_kept_and_absent_tangential_terms_are_not():
    """A short lens with k3 = 0.11 (OpenCV's sample camera, 640×480): k1 k2 k3 chosen, its k3
    within 3σ of the truth; k1 k2 alone fits worse by far more than its penalty."""
    size = (640, 480)
    truth = pinhole(size, fx=534.0, fy=534.0, cx=320.0, cy=240.0, k1=-0.28, k2=0.043, k3=0.11)
    cal = select_model({"cam0": board_views(truth, 20, 2)}, {"cam0": size})
    rec = selection_summary(cal)
    assert rec["terms"] == ["k1", "k2", "k3"], selection_lines(cal)
    est = cal.cameras["cam0"]
    assert abs(est.model.param("k3") - 0.11) < 3 * est.sigma["k3"]
    assert_supported(cal)
    k1k2 = next(c for c in rec["candidates"] if c["label"] == "pinhole-opencv k1 k2")
    assert k1k2["delta"] > 100


def test_explicit_terms_of_the_largest_model_match_a_fixed_model_solve():
    """The chosen model's result is the fixed-model solve of the same model (same optimum):
    the selection adds no bias of its own."""
    size = (640, 480)
    truth = pinhole(size, fx=534.0, fy=534.0, cx=320.0, cy=240.0, k1=-0.28, k2=0.043, k3=0.11)
    dets = {"cam0": board_views(truth, 12, 3)}
    cal = select_model(dets, {"cam0": size})
    terms = selection_summary(cal)["model_options"]["distortion"]
    fixed = calibrate_rig(dets, {"cam0": size}, CalibrationOptions(model_options={"distortion": terms},
                                                                   fix=cal.solve["fix"]))
    for n, v in fixed.cameras["cam0"].model.params_dict().items():
        assert cal.cameras["cam0"].model.param(n) == pytest.approx(v, rel=1e-6, abs=1e-9), n
    assert cal.solve["model"] == "pinhole-opencv" and cal.solve["model_options"]["distortion"] == terms


def test_one_model_for_both_cameras_of_the_simulated_rig():
    """The simulated stereo rig (truth k3 = −0.011, −0.008: below what its 21 views resolve):
    one model for both cameras, without k3, every term supported in each camera."""
    _, dets, sizes, _ = synthetic_sweep(step_deg=5.0)
    cal = select_model(dets, sizes)
    rec = selection_summary(cal)
    assert "k3" not in rec["terms"] and {"k1", "k2"} <= set(rec["terms"]), selection_lines(cal)
    assert {cal.cameras[c].model.distortion_names for c in cal.cameras} == {tuple(rec["model_options"]["distortion"])}
    assert set(rec["noise_px"]) == {"cam0", "cam1"}
    for sigma in rec["noise_px"].values():
        assert sigma == pytest.approx(0.05, rel=0.1)  # synthetic_sweep's noise
    assert_supported(cal)


def test_zhangs_data_reproduces_his_published_values(shared_data):
    """Zhang's five views: k1 k2 are chosen (with p1), and his published α, β, u0, k1, k2 lie
    within 3σ of the chosen model's (completecalibration.txt; his model is k1 k2 with skew)."""
    pts = read_points(shared_data / "zhang_1998_msr" / "Model.txt", "zhang")
    dets = {"cam0": {str(i): Detection(np.arange(len(p)), q, p) for i, (p, q) in enumerate(pts.views)}}
    cal = select_model(dets, {"cam0": (640, 480)})
    rec = selection_summary(cal)
    assert {"k1", "k2"} <= set(rec["terms"]) and "k3" not in rec["terms"], selection_lines(cal)
    assert_supported(cal)
    est = cal.cameras["cam0"]
    for name, published in {"fx": 832.5, "fy": 832.53, "cx": 303.959, "k1": -0.228601, "k2": 0.190353}.items():
        assert abs(est.model.param(name) - published) < 3 * est.sigma[name], (name, est.model.param(name))
