"""The generic demo scenarios end to end (``rigcal demo --scenario generic-…``): the summary a
script reads, the files, and the stages in the recording."""

from __future__ import annotations

import json

import numpy as np
import yaml

from rigcal.app.demos.scenarios import SCENARIOS, DemoRequest
from rigcal.app.output.recording import recorded_entities
from rigcal.calib.generic.result import read_generic_model
from rigcal.calib.io.calibration_yaml import read_calibration


def test_generic_pinhole_demo(tmp_path):
    out = tmp_path / "demo"
    s = SCENARIOS["generic-pinhole"].run(DemoRequest(out=out, seed=3))
    json.dumps(s)  # the --json summary is plain data
    # the truth comparison passes; the ray table has no covariance, so the verdict cannot vouch for it
    assert s["truth_comparison_pass"] and s["model"] == "central" and s["method"] == "generic-central"
    assert s["ok"] is False and s["verdict"]["status"] == "fail"
    assert {c["name"] for c in s["verdict"]["checks"] if not c["pass"]} >= {"uncertainty"}
    assert s["views"] == 3
    assert 0.001 < s["rms_percent"] <= 0.04  # Table 3, pinhole: 0.04 %
    assert s["validation"]["ray_angle_max_deg"] < 0.2
    cal = read_calibration(s["calibration"])
    model = read_generic_model(s["ray_table"])
    np.testing.assert_array_equal(cal.cameras["cam0"].model.params, model.params)
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert len(truth["T_cam_grid"]) == 3
    ents = recorded_entities(s["recording"])
    assert any(e.endswith("rays") for e in ents) and any("grid_points" in e for e in ents)
    assert any(e.endswith("rms_m") for e in ents)


def test_every_generic_scenario_is_listed():
    for kind in ("pinhole", "fisheye", "hyperbolic", "spherical", "multicam"):
        assert f"generic-{kind}" in SCENARIOS
