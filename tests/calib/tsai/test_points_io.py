"""Point-file and SENSOR.yaml readers, the point-method runner of ``rigcal calibrate``."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from rigcal.app.cli.points_args import run_points
from rigcal.app.methods.options import add_point_method_arguments
from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.points import guess_format, read_points, read_sensor
from rigcal.testing.shared_data import WILLSON_SENSOR_YAML
from rigcal.testing.verdicts import failed_checks


def test_shared_files_read_with_their_units(shared_data):
    w = read_points(shared_data / "tsai_willson_noncoplanar_synthetic" / "ncc_data.txt")
    assert w.format == "willson" and len(w.views) == 1 and w.views[0][0].shape == (300, 3)
    assert np.allclose(w.views[0][0][1], [0.010, 0.030, 0.0])  # mm -> m
    c = read_points(shared_data / "opencv_testdata_calib1_points" / "calib1.dat")
    assert c.format == "calib1" and c.image_size == (640, 480) and len(c.views) == 7
    assert np.allclose(c.views[0][0][1], [0.0254, 0.0, 0.0]) and np.allclose(c.views[0][1][0], [327.5231, 237.257])
    ref = c.reference
    assert ref["fx"] == 809.94790 and ref["sigma"]["cy"] == pytest.approx(13.27634, abs=1e-5)
    assert np.allclose(ref["R"][0][0], [0.97015, 0.08333, -0.22776])  # stored transposed
    assert np.allclose(ref["t"][0], [-0.03266091090452801, 0.02161114729936063, 0.7672192901601355])
    z = read_points(shared_data / "zhang_1998_msr" / "Model.txt")
    assert z.format == "zhang" and len(z.views) == 5 and z.views[4][0].shape == (256, 3)
    assert np.allclose(z.views[0][0][1], [0.5 * 0.0254, -0.5 * 0.0254, 0.0])
    assert guess_format(shared_data / "zhang_1998_msr") == "zhang"


def test_csv_with_views_and_header(tmp_path):
    f = tmp_path / "pts.csv"
    f.write_text("x,y,z,u,v,view\n0,0,0,10,20,0\n1,0,0,11,20,0\n0,0,0,30,40,1\n")
    s = read_points(f)
    assert s.format == "csv" and [len(p) for p, _ in s.views] == [2, 1]
    assert np.allclose(s.views[1][1], [[30, 40]])
    s_mm = read_points(f, unit="mm")
    assert np.allclose(s_mm.views[0][0][1], [0.001, 0, 0])


@pytest.mark.parametrize("content,message", [
    ("0 0 0 1\n", "expected 5 numbers"),
    ("0 0 0 1 x\n", "expected numbers"),
    ("", "no points"),
    ("0 0 0 nan 1\n", "NaN"),
])
def test_willson_errors_name_file_and_line(tmp_path, content, message):
    f = tmp_path / "bad.txt"
    f.write_text(content)
    with pytest.raises(FileFormatError, match=message) as e:
        read_points(f, "willson")
    assert "bad.txt" in str(e.value)


def test_truncated_calib1_and_mismatched_zhang_are_refused(tmp_path, shared_data):
    src = (shared_data / "opencv_testdata_calib1_points" / "calib1.dat").read_text().splitlines()
    f = tmp_path / "calib1.dat"
    f.write_text("\n".join(src[:100]) + "\n")
    with pytest.raises(FileFormatError, match="before the object points"):
        read_points(f)
    (tmp_path / "Model.txt").write_text("0 0 1 0\n")
    (tmp_path / "data1.txt").write_text("1 2\n")
    with pytest.raises(FileFormatError, match="must match"):
        read_points(tmp_path / "Model.txt")
    with pytest.raises(InputError, match="unknown point format"):
        read_points(f, "bogus")


def test_sensor_yaml(tmp_path):
    f = tmp_path / "SENSOR.yaml"
    f.write_text(WILLSON_SENSOR_YAML)
    s = read_sensor(f)
    assert s.pitch((576, 384)) == (0.023, 0.023) and s.centre((576, 384)) == (258.0, 204.0)
    assert s.image_size == (576, 384)
    f.write_text("dx: -1\n")
    with pytest.raises(FileFormatError, match="dx must be positive"):
        read_sensor(f)
    f.write_text("dx: 1\npixel: 3\n")
    with pytest.raises(FileFormatError, match="unknown key"):
        read_sensor(f)


def _parser():
    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    p.add_argument("--out")
    p.add_argument("--recording")
    p.add_argument("--method", choices=["tsai", "affine", "nonlinear"])  # rigcal calibrate's own option
    add_point_method_arguments(p)
    return p


def test_run_points_writes_a_tsai_calibration(tmp_path, shared_data, capsys):
    sensor = tmp_path / "SENSOR.yaml"
    sensor.write_text(WILLSON_SENSOR_YAML)
    out = tmp_path / "calibration.yaml"
    args = _parser().parse_args([
        "--json", "--method", "tsai", "--points",
        str(shared_data / "tsai_willson_noncoplanar_synthetic" / "ncc_data.txt"),
        "--sensor", str(sensor), "--out", str(out),
    ])
    # one view of Willson's 300 points leaves the projection σ at 1.33 px in the image's top-right
    # corner, above the verdict's 0.5 px: the calibration is written, NOT TRUSTWORTHY, exit 1
    assert run_points(args) == 1
    summary = json.loads(capsys.readouterr().out)
    assert summary["ok"] is False and failed_checks(out) == failed_checks(summary) == {"uncertainty"}
    assert summary["model"] == "tsai" and abs(summary["intrinsics"]["cx"] - 262.303) < 0.01
    cal = read_calibration(out)
    cam = cal.cameras["cam0"]
    assert cam.model.name == "tsai" and set(cam.model.params_dict()) == {"f", "kappa1", "sx", "cx", "cy"}
    assert cal.extra["sensor"] == {"dx": 0.023, "dy": 0.023, "ncx": 576.0, "nfx": 576.0}
    assert abs(cal.extra["pinhole_equivalent"]["fx"] - 3038.57) < 0.05
    assert cal.extra["opencv_conversion"]["max_diff_px"] < 0.01
    text = out.read_text()
    assert "model: tsai" in text and "intrinsics: {f:" in text


def test_run_points_refuses_missing_image_size(tmp_path, shared_data):
    args = _parser().parse_args([
        "--method", "tsai", "--points", str(shared_data / "tsai_willson_noncoplanar_synthetic" / "ncc_data.txt"),
        "--out", str(tmp_path / "c.yaml"),
    ])
    with pytest.raises(InputError, match="image size is unknown"):
        run_points(args)
    args = _parser().parse_args(["--method", "tsai", "--image-size", "640by480", "--points",
                                 str(shared_data / "tsai_willson_noncoplanar_synthetic" / "ncc_data.txt")])
    with pytest.raises(InputError, match="WIDTHxHEIGHT"):
        run_points(args)
    args = _parser().parse_args(["--method", "tsai", "--points", str(tmp_path / "missing.txt")])
    with pytest.raises(FileFormatError, match="no such file"):
        run_points(args)
