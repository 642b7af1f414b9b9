"""``rigcal demo``: a simulated turntable session captured, calibrated, validated, recorded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from rigcal.app.cli import main
from rigcal.app.output.recording import recorded_entities
from rigcal.calib.io.calibration_yaml import read_calibration


@pytest.fixture(scope="module")
def demo(stereo_demo_json) -> tuple[Path, dict]:
    out, status, summary = stereo_demo_json
    assert status == 0, summary
    return out, summary


def test_demo_writes_the_session_layout(demo):
    out, s = demo
    for name in ("session.yaml", "poses.jsonl", "truth.yaml", "recording.rrd", "results/calibration.yaml"):
        assert (out / name).is_file(), name
    lines = (out / "poses.jsonl").read_text().strip().splitlines()
    assert len(lines) == s["views"] == 13  # the sweep's 5 poses and the 8 tilted ones
    for cam in ("cam0", "cam1"):
        assert len(list((out / "frames" / cam).glob("*.png"))) == 13


def test_demo_calibration_agrees_with_the_truth(demo):
    out, s = demo
    cal = read_calibration(out / "results" / "calibration.yaml")
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    for name in ("cam0", "cam1"):
        est = cal.cameras[name]
        true = truth["cameras"][name]["intrinsics"]
        for p in ("fx", "fy", "cx", "cy"):
            assert abs(est.model.param(p) - true[p]) <= 4 * est.sigma[p], (name, p)
    true_T = np.array(truth["cameras"]["cam1"]["T_rig_cam"])
    assert abs(cal.baseline_m - np.linalg.norm(true_T[:3, 3])) < 1e-3 * np.linalg.norm(true_T[:3, 3])
    t = s["validation"]["turntable"]
    assert t["axis_error_deg"] < 0.1
    assert abs(t["step_error_deg"]["mean"]) < 0.01
    assert s["ok"] is True


def test_demo_recording_has_every_stage(demo):
    out, _ = demo
    entities = recorded_entities(out / "recording.rrd")
    wanted = [
        "/capture/cam0/image", "/capture/cam1/image",            # frames
        "/capture/cam0/image/corners",                             # detections
        "/rig/cam0", "/rig/cam1",                                  # camera frusta
        "/residuals/cam0/rms",                                     # residuals
    ]
    for e in wanted:
        assert e in entities, (e, sorted(entities)[:40])
    assert any(e.startswith("/rig/board/") for e in entities)    # board poses
    assert any(e.startswith("/solver/bundle/") and e.endswith("/cost") for e in entities)  # cost per iteration


def test_demo_refuses_a_non_empty_folder(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert main(["demo", "--out", str(tmp_path), "--poses", "3"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_demo_lists_its_scenarios(capsys):
    assert main(["demo", "--list", "--json"]) == 0
    names = json.loads(capsys.readouterr().out)["scenarios"]
    assert "turntable-stereo" in names
