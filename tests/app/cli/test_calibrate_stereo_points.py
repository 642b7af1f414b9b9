"""rigcal calibrate on a folder of stereo corner files (NiftyCal's laparoscope; OpenCV's fisheye
stereo set goes the same way, as tests/calib/stereo checks at the solver): the published result,
and the verdict the set earns."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigcal.app.cli import main

# NiftyCal's regression test (the folder's README): right-to-left translation, mm
NIFTY_T_MM = np.array([-4.64005, 0.26403, 0.297868])


def run(tmp_path, capsys, *args):
    rc = main(["calibrate", *map(str, args), "--out", str(tmp_path / "cal.yaml"), "--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_niftycals_laparoscope_corners_give_its_baseline(tmp_path, capsys, shared_data):
    nifty = shared_data / "niftycal_laparoscope_stereo_points"
    rc, out = run(tmp_path, capsys, nifty, "--image-size", "1920x1080", "--model", "pinhole4")
    assert out["baseline_m"] * 1e3 == pytest.approx(np.linalg.norm(NIFTY_T_MM), rel=2e-3)
    # nine views, none near the image corners
    assert rc == 1
    assert any(c["name"] == "uncertainty" and not c["pass"] for c in out["verdict"]["checks"])


def test_a_corner_folder_without_its_image_size_is_refused(tmp_path, capsys, shared_data):
    nifty = shared_data / "niftycal_laparoscope_stereo_points"
    rc = main(["calibrate", str(nifty), "--out", str(tmp_path / "cal.yaml")])
    assert rc == 2
    assert "--image-size" in capsys.readouterr().err
    assert not (tmp_path / "cal.yaml").exists()
