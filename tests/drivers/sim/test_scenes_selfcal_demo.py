"""The selfcal demo end to end on a rendered session, and ``--method selfcal`` on it."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rigcal.app.capture.detections import find_images
from rigcal.app.demos.scenarios import SCENARIOS, DemoRequest
from rigcal.app.demos.selfcal import capture, run_selfcal_demo
from rigcal.app.methods.options import SelfcalMethodOptions, parse_known_length
from rigcal.app.methods.registry import METHODS, MethodInput
from rigcal.app.methods.selfcal import corner_tracks, selfcal
from rigcal.calib.errors import DegenerateInputError, InputError
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.targets import load_target
from rigcal.calib.trace import NULL_TRACE
from rigcal.testing.verdicts import failed_labels, verdict_status


def _input(options, target, session):
    """What the calibrate service gives the method for a session of two 640x480 cameras."""
    return MethodInput(options, target, {}, {"cam0": (640, 480), "cam1": (640, 480)}, NULL_TRACE, session, "s",
                       find_images(str(session)))


@pytest.mark.slow
def test_selfcal_general_demo(tmp_path):
    """The whole scenario (6 rendered positions); the bounded run is the method test below."""
    assert {"selfcal-general", "selfcal-planar"} <= set(SCENARIOS) and "selfcal" in METHODS
    out = run_selfcal_demo(DemoRequest(out=tmp_path / "s", seed=2, progress=False), "general")
    v = out["validation"]
    # the truth comparison passes; the demo vouches only as the calibration's verdict does, and selfcal
    # gives no covariance nor board corners to measure the noise on: ok False
    assert out["truth_comparison_pass"] is True and v["pass"] is True, v
    assert out["ok"] is False and verdict_status(out) == "fail"
    assert failed_labels(out) == {f"{name}[{cam}]" for name in ("fit", "coverage", "uncertainty", "identifiability")
                                  for cam in ("cam0", "cam1")}
    truth = yaml.safe_load((tmp_path / "s" / "truth.yaml").read_text())
    assert truth["motions"]["kind"] == "general" and len(truth["motions"]["T_world_rig"]) == 6
    for cam in ("cam0", "cam1"):
        assert max(abs(x) for x in v["cameras"][cam]["selfcal_error"].values()) < 0.01  # 1 % of α
        assert v["cameras"][cam]["rotation_error_deg"] < 0.3
    assert abs(v["baseline"]["relative_error"]) < 0.01
    # the off-line reference of the paper (same corners, the object's 3-D geometry known) agrees
    for cam in ("cam0", "cam1"):
        ref = v["object_reference"][cam]
        assert max(abs(x) for x in ref["error"].values()) < 0.01
        assert max(abs(x) for x in ref["selfcal_minus_reference"].values()) < 0.01
    assert all(m["type"] in ("general", "planar") for m in v["motions"])
    cal = read_calibration(tmp_path / "s" / "results" / "calibration.yaml")
    assert cal.method == "selfcal" and cal.extra["camera_model"] == "p4"
    assert len(cal.views) == 6 and cal.residuals.rms_px < 0.8


def test_method_on_a_session_and_its_refusals(tmp_path):
    session = capture(tmp_path / "p", "planar", 3, seed=4)
    target = load_target("charuco:7x7:0.04:0.03:DICT_4X4_50")
    inp = _input(SelfcalMethodOptions(camera_model="p3", known_baseline_m=0.12), target, session)
    names, views = corner_tracks(inp)
    assert names == ["0", "1", "2", "3"]
    # the three faces' ids: offsets 0, 1000, 2000
    assert {int(i) // 1000 for v in views for i in v.ids} == {0, 1, 2}
    cal = selfcal(inp)
    assert cal.baseline_m == pytest.approx(0.12, rel=1e-9)
    K = cal.cameras["cam0"].model.K()
    assert K[0, 0] == K[1, 1]  # P3
    assert abs(K[0, 0] - 702.3) / 702.3 < 0.02
    inp.session = None
    with pytest.raises(DegenerateInputError, match="single planar charuco.*several planes"):
        selfcal(inp)
    assert parse_known_length("0, 5, 0.2") == (0, 5, 0.2)
    for bad in ("0,5", "a,b,1", "0,5,-1"):
        with pytest.raises(InputError, match="--known-length"):
            parse_known_length(bad)
    assert np.isfinite(cal.residuals.rms_px)


@pytest.mark.slow
def test_natural_features_on_textured_planes(tmp_path):
    """SIFT matched left↔right and chained across positions: the paper's "natural data" case."""
    from rigcal.drivers.sim.scenes import bench_rig

    session = capture(tmp_path / "t", "general", 3, seed=3, textured=True)
    meta = yaml.safe_load((session / "session.yaml").read_text())
    assert "target" not in meta and meta["scene"]["kind"] == "textured-planes"
    rig = bench_rig((640, 480), distance_m=0.8, baseline_m=0.12)
    for features, tolerance, rms in (("sift", 0.015, 0.6),):
        inp = _input(SelfcalMethodOptions(features=features, known_baseline_m=0.12), None, session)
        cal = selfcal(inp)
        for cam in ("cam0", "cam1"):
            K, K_true = cal.cameras[cam].model.K(), rig.cameras[cam][0].K()
            assert np.max(np.abs(K - K_true)[:2]) / K_true[0, 0] < tolerance, features
            assert cal.cameras[cam].rms_px < rms
        assert cal.residuals.points > 1000


@pytest.mark.slow
def test_klt_tracks_on_small_motions_and_the_refusal_of_large_ones(tmp_path):
    """KLT follows the corners of the textured faces left→right and between positions 5–8° apart;
    positions 12–25° apart leave too few tracks carried, and the method says so."""
    from rigcal.drivers.sim.scenes import bench_rig

    session = capture(tmp_path / "k", "general", 4, seed=3, textured=True, angle_deg=(5.0, 8.0))
    rig = bench_rig((640, 480), distance_m=0.8, baseline_m=0.12)
    inp = _input(SelfcalMethodOptions(features="klt", known_baseline_m=0.12), None, session)
    cal = selfcal(inp)
    for cam in ("cam0", "cam1"):
        K, K_true = cal.cameras[cam].model.K(), rig.cameras[cam][0].K()
        assert np.max(np.abs(K - K_true)[:2]) / K_true[0, 0] < 0.005  # 0.17 % seen
        assert cal.cameras[cam].rms_px < 0.5  # 0.36–0.39 px seen
    assert cal.residuals.points > 2000 and cal.residuals.outliers >= 1  # a tracker slip was dropped
    inp.session = capture(tmp_path / "w", "general", 3, seed=3, textured=True)
    inp.images = find_images(str(inp.session))
    with pytest.raises(DegenerateInputError, match="KLT followed only .* capture positions closer"):
        selfcal(inp)
