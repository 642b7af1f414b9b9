"""``rigcal validate SESSION`` on a generic calibration: the turntable circle validation of seed
002 §5 (Table 4) of ``rigcal calibrate SESSION --method generic-central``, on the rendered
turntable session of the report tests, its left camera alone (8 poses, 640x400).

Bound. The circle fits' RMS measures how well the calibration poses the grid. The parametric
bundle (9 intrinsics for some 700 corners) poses it at the detector's noise; the generic
calibration fits 2 parameters per ray, each ray from the 3-4 grids that cover its pixel, so its
rays carry about 1/sqrt(3) of the corner noise each, and the poses that much more: between 1 and
1 + sqrt(3) = 2.7 times the bundle's circle RMS (seed 0: 0.036 % against 0.020 %, 1.85 times).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from rigcal.app.cli import main
from rigcal.testing.report_sessions import shared_session


def _left_camera_only(src: Path, dst: Path) -> Path:
    """A copy of the stereo session ``src`` with its left camera alone (no stored detections)."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("results", "detections", "cam1"))
    recs = [json.loads(line) for line in (dst / "poses.jsonl").read_text().splitlines()]
    for r in recs:
        r["frames"].pop("cam1", None)
        r["gates"].get("cameras", {}).pop("cam1", None)
    (dst / "poses.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    meta = yaml.safe_load((dst / "session.yaml").read_text())
    meta["cameras"].pop("cam1")
    (dst / "session.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return dst


@pytest.fixture(scope="module")
def mono(tmp_path_factory):
    return _left_camera_only(shared_session()["session"], tmp_path_factory.mktemp("mono") / "session")


def _validate(session: Path, method: str, tmp: Path, capsys) -> tuple[int, int, dict]:
    cal = tmp / f"{method}.yaml"
    c = main(["calibrate", str(session), "--method", method, "--no-progress", "--out", str(cal),
              "--recording", str(tmp / f"{method}.rrd")])
    capsys.readouterr()
    v = main(["validate", str(session), "--calibration", str(cal), "--json", "--no-progress"])
    return c, v, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_validate_a_generic_calibration_on_the_turntable(mono, tmp_path, capsys):
    c, v, s = _validate(mono, "generic-central", tmp_path, capsys)
    checks = {k["name"]: k for k in s["checks"]}
    assert s["calibration_verdict"]["status"] == ("pass" if c == 0 else "fail")
    # the bench's verdict needs the calibration's own: a generic calibration has no covariance
    assert v == (0 if s["ok"] else 1) and s["ok"] == (s["pass"] and c == 0)
    assert "circle_rms_percent" in checks and "planarity_mm" in checks
    truth = s["truth"]
    assert truth["frame"].startswith("the generic rays' own") and truth["cameras"] == {}
    # over-travel is frame-free: the stage has none, measured within the truth tolerance
    assert abs(truth["turntable"]["overtravel_deg"]["error"]) < truth["tolerances"]["overtravel_deg"]
    assert main(["validate", str(mono), "--calibration", str(tmp_path / "generic-central.yaml"), "--no-progress"]) == v
    assert "in the generic rays' frame" in capsys.readouterr().out
    _, _, b = _validate(mono, "bundle", tmp_path, capsys)
    generic_rms = checks["circle_rms_percent"]["value"]
    bundle_rms = {k["name"]: k for k in b["checks"]}["circle_rms_percent"]["value"]
    assert bundle_rms < generic_rms < 2.7 * bundle_rms


def test_generic_noncentral_refuses_a_central_camera_in_one_line(mono, tmp_path, capsys):
    """One pinhole is central: the non-central tensors of §3.1 have no single null vector, and the
    command says so in one line (exit 2) and writes nothing."""
    out = tmp_path / "nc.yaml"
    status = main(["calibrate", str(mono), "--method", "generic-noncentral", "--json", "--no-progress",
                   "--out", str(out), "--recording", str(tmp_path / "nc.rrd")])
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert status == 2 and "try generic-central" in s["error"] and not out.exists()
