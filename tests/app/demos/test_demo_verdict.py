"""The demo earns its PASS: on the two-axis rig (turntable on a tilt cradle) the plan reaches the
image corners, the calibration is TRUSTWORTHY and within 0.5 px of the truth over the whole
image; on the turntable alone the verdict fails and names the image regions without corners."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from rigcal.app.demos.turntable import truth_model
from rigcal.calib.compare import projection_difference
from rigcal.calib.io.calibration_yaml import read_calibration

CAMERAS = ("cam0", "cam1")


def whole_image_error(out, camera: str) -> float:
    """The largest projection difference of the session's calibration against its truth.yaml over
    the whole image, computed here from the files alone (rotation fitted in the focus circle)."""
    cal = read_calibration(out / "results" / "calibration.yaml")
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    d = projection_difference(truth_model(truth["cameras"][camera]), cal.cameras[camera].model, distance_m=None)
    return float(np.nanmax(d.diff_px))


def test_make_demo_passes_with_the_corners_covered(stereo_demo_json) -> None:
    out, status, s = stereo_demo_json
    assert status == 0 and s["ok"] is True, s.get("verdict")
    assert s["verdict"]["status"] == "pass" and s["validation"]["pass"] is True
    for cam in CAMERAS:
        assert s["coverage"]["cameras"][cam]["cell_fraction"] >= 0.8, s["coverage"]
        err = s["truth_error"][cam]["max_px"]
        assert err <= 0.5, (cam, s["truth_error"])
        assert err == pytest.approx(whole_image_error(out, cam), rel=1e-6)
        # the whole image holds the focus circle: its largest error is at most the whole image's
        assert s["truth_error"][cam]["focus_max_px"] <= err


def test_the_turntable_axis_is_fitted_to_the_sweep_alone(stereo_demo_json) -> None:
    """The tilted poses move B alone: the axis fit takes the 5 poses that command A (4 steps)."""
    out, _, s = stereo_demo_json
    t = s["validation"]["turntable"]
    assert len(t["step_error_deg"]["per_step"]) == 4
    assert t["axis_error_deg"] < 0.1 and t["axis_position_error_m"] < 5e-4


def test_the_printout_gives_coverage_truth_error_and_verdict(stereo_demo_text, stereo_demo_json) -> None:
    _, status, text = stereo_demo_text
    _, _, s = stereo_demo_json
    assert status == 0
    m = re.search(r"largest error against the truth over the whole image: cam0 ([\d.]+) px, cam1 ([\d.]+) px", text)
    assert m, text
    for cam, printed in zip(CAMERAS, m.groups()):
        # the same seed in another folder: the same figures
        assert float(printed) == pytest.approx(s["truth_error"][cam]["max_px"], abs=0.006)
        assert float(printed) <= 0.5
    cov = re.search(r"coverage: cam0 (\d+) % of the image cells, cam1 (\d+) % of the image cells", text)
    assert cov and min(int(v) for v in cov.groups()) >= 80, text
    assert "\nTRUSTWORTHY\n" in text and "demo PASS" in text


def test_turntable_only_is_not_trustworthy_and_names_what_to_capture(turntable_only_demo) -> None:
    out, status, s = turntable_only_demo
    assert status == 1 and s["ok"] is False
    assert s["verdict"]["status"] == "fail" and s["verdict"]["line"].startswith("NOT TRUSTWORTHY")
    assert s["coverage"]["under_covered"] is True
    for cam in CAMERAS:
        missing = s["coverage"]["cameras"][cam]["missing"]
        for region in ("top-left corner", "bottom-right corner", "left 20 %", "right 20 %"):
            assert any(region in m for m in missing), (cam, missing)
        assert s["coverage"]["cameras"][cam]["cell_fraction"] < 0.5
        # the corners are far off: the error the verdict must not vouch for
        actual = s["actual_corner_error_px"][cam]
        assert actual == pytest.approx(s["truth_error"][cam]["corner_error_px"])
        assert actual > 5.0, s["truth_error"]
        # the model the centre supports is lean (no k3) and its own σ at the corners stays under a
        # pixel, blind to what it leaves out: the coverage check, and the σ averaged with the richer
        # models refitted beside it (tests/app/demos/test_turntable_only_sigma.py), refuse to vouch for them
        own = next(v for k, v in s["truth_error"][cam]["corner_sigma_by_model_px"].items()
                   if k.startswith("the calibrated "))
        assert own is not None and own < actual / 5, s["truth_error"]
    failed = {(c["name"], c["camera"]) for c in s["verdict"]["checks"] if not c["pass"]}
    assert {("coverage", "cam0"), ("coverage", "cam1")} <= failed
    coverage = next(c for c in s["verdict"]["checks"] if c["name"] == "coverage" and c["camera"] == "cam0")
    # three of the nine regions (3 × 3) hold no corner at all: the image corners the sweep never reaches
    assert coverage["value"] >= 3 and coverage["action"].startswith("capture views with the board in the ")


def test_turntable_only_leaves_no_export_of_its_calibration(turntable_only_demo) -> None:
    out, _, s = turntable_only_demo
    results = out / "results"
    assert (results / "calibration.yaml").is_file()  # with its failed verdict
    assert read_calibration(results / "calibration.yaml").verdict.status == "fail"
    assert not (results / "calibration.opencv.yml").exists() and not (results / "calibration.ros").exists()
    for fmt in ("opencv", "ros", "kalibr"):
        assert s["exports"][fmt]["error"].startswith("not written: the calibration is NOT TRUSTWORTHY")
