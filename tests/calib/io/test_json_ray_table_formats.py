"""JSON round trip, ray tables, format detection and refits."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.calibration_yaml import calibration_to_dict, write_calibration
from rigcal.calib.io.formats import default_output, detect_format, read_any, write_any
from rigcal.calib.io.json_format import calibration_json, read_json, write_json
from rigcal.calib.io.ray_table import read_ray_table, write_ray_table
from rigcal.calib.io.refit import RefitError, pixel_grid, refit
from rigcal.calib.models.kannala_brandt import KannalaBrandt
from rigcal.calib.models.pinhole import PinholeOpenCV


def test_json_round_trip_is_exact(tmp_path, stereo_cal):
    write_json(stereo_cal, tmp_path / "c.json")
    d = json.loads((tmp_path / "c.json").read_text())
    assert d == json.loads(json.dumps(calibration_to_dict(stereo_cal)))
    back = read_json(tmp_path / "c.json")
    assert calibration_to_dict(back) == calibration_to_dict(stereo_cal)
    for name, c in stereo_cal.cameras.items():
        assert back.cameras[name].model.params.tobytes() == c.model.params.tobytes()
        assert back.cameras[name].T_rig_cam.tobytes() == c.T_rig_cam.tobytes()
    assert back.extra["axis"].tobytes() == stereo_cal.extra["axis"].tobytes()


def test_json_refuses_nan_outside_statistics(tmp_path, stereo_cal):
    stereo_cal.extra["gain"] = float("inf")
    with pytest.raises(FileFormatError, match=r"extra\.gain: JSON cannot hold inf"):
        calibration_json(stereo_cal)
    (tmp_path / "c.json").write_text('{"schema_version": NaN}')
    with pytest.raises(FileFormatError, match=r"c\.json: NaN is not a number this file may hold"):
        read_json(tmp_path / "c.json")
    (tmp_path / "c.json").write_text('{"schema_version": 1,')
    with pytest.raises(FileFormatError, match=r"c\.json: line 1, column 22: not valid JSON"):
        read_json(tmp_path / "c.json")


def test_ray_table_round_trip_and_integrity(tmp_path):
    rng = np.random.default_rng(7)
    d = rng.normal(size=(48, 64, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    d[0, 0] = np.nan  # a pixel without a ray
    arrays = {"directions": d, "origins": np.zeros((48, 64, 3)), "valid": np.isfinite(d[..., 0])}
    header = {"model": "generic-central", "image_size": [64, 48], "grid_step_px": 1.0}
    table = write_ray_table(tmp_path / "cam0.rays.yaml", header, arrays)
    assert table.name == "cam0.rays.npz"
    h, a = read_ray_table(tmp_path / "cam0.rays.yaml")
    assert h == header
    assert a.keys() == arrays.keys()
    for k, v in arrays.items():
        assert a[k].dtype == v.dtype and a[k].tobytes() == v.tobytes()
    # A table that does not belong to its header is refused.
    write_ray_table(tmp_path / "other.yaml", header, {"directions": d[::-1].copy()})
    (tmp_path / "other.npz").replace(table)
    with pytest.raises(FileFormatError, match=r"cam0\.rays\.yaml: sha256: cam0\.rays\.npz does not match its header"):
        read_ray_table(tmp_path / "cam0.rays.yaml")
    with pytest.raises(FileFormatError, match=r"arrays\.bad: dtype object cannot be stored"):
        write_ray_table(tmp_path / "x.yaml", {}, {"bad": np.array([object()])})


def test_formats_are_detected_from_content(tmp_path, stereo_cal, make, rng):
    write_calibration(stereo_cal, tmp_path / "a.yaml")
    write_json(stereo_cal, tmp_path / "b.txt")
    write_any(stereo_cal, "opencv", tmp_path / "c.yaml")
    write_any(stereo_cal, "kalibr", tmp_path / "d.yaml", approximate=True)
    write_any(stereo_cal, "ros", tmp_path / "e.yaml", ["cam1"])
    fs = cv2.FileStorage(str(tmp_path / "f.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.release()
    got = [detect_format(tmp_path / n) for n in ("a.yaml", "b.txt", "c.yaml", "d.yaml", "e.yaml", "f.yaml")]
    assert got == ["rigcal", "json", "opencv", "kalibr", "ros", "opencv"]
    # A ROS file behind a YAML 1.2 directive is still ROS; a YAML flow mapping is not JSON.
    (tmp_path / "h.yaml").write_text("%YAML 1.2\n---\n" + (tmp_path / "e.yaml").read_text())
    (tmp_path / "i.yaml").write_text("{schema_version: 1, cameras: {}}\n")
    assert [detect_format(tmp_path / n) for n in ("h.yaml", "i.yaml")] == ["ros", "rigcal"]
    (tmp_path / "g.yaml").write_text("hello: world\n")
    with pytest.raises(FileFormatError, match=r"g\.yaml: not a calibration file rigcal recognises.*--from"):
        detect_format(tmp_path / "g.yaml")
    cal, fmt = read_any(tmp_path / "e.yaml")
    assert fmt == "ros" and list(cal.cameras) == ["cam1"]
    assert default_output(tmp_path / "calibration.yaml", "kalibr", 2).name == "calibration.kalibr.yaml"
    assert default_output(tmp_path / "calibration.yaml", "ros", 2).name == "calibration.ros"


def test_refit_of_a_model_onto_itself_is_exact_and_the_report_is_honest():
    src = PinholeOpenCV.example()
    start = PinholeOpenCV(src.image_size, src.params * (1 + 1e-3), src.distortion_names)
    r = refit(src, start)
    assert r.max_px < 1e-6
    assert np.max(np.abs(r.model.params - src.params) / np.abs(src.params)) < 1e-6
    # 8 terms into 5: the reported largest difference is the largest over the fitting and check grids.
    src8 = PinholeOpenCV(src.image_size, np.concatenate([src.params, [0.05, -0.02, 0.003]]),
                         ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"))
    r = refit(src8, PinholeOpenCV.example())
    q = np.concatenate([pixel_grid(src.image_size), pixel_grid(src.image_size, offset=0.5)])
    _, d = src8.unproject(q)
    ok = np.all(np.isfinite(d), axis=1)
    err = np.linalg.norm(r.model.project(d[ok]) - q[ok], axis=1)
    assert r.pixels == int(ok.sum())
    assert r.max_px == pytest.approx(float(err.max()), rel=1e-9) and r.max_px > 1e-4


def test_a_pinhole_cannot_hold_a_fisheye_beyond_90_degrees():
    fish = KannalaBrandt.example()  # corners about 105 degrees off axis
    with pytest.raises(RefitError, match=r"pinhole-opencv cannot see \d+ of \d+ sampled rays.*fisheye"):
        refit(fish, PinholeOpenCV((1024, 1024), np.array([312.4, 311.7, 513.2, 509.8, 0, 0, 0, 0, 0])))


def test_a_ray_table_declaring_terabytes_is_refused_before_allocation(tmp_path):
    # numpy allocates an array's declared shape before reading it: 100000 x 100000 x 3 float64 is 240 GB
    import hashlib
    import io
    import re
    import zipfile

    path = tmp_path / "rays.yaml"
    write_ray_table(path, {"model": "x"}, {"rays": np.zeros((3, 4, 3))})
    npy = io.BytesIO()
    np.lib.format.write_array_header_1_0(npy, {"descr": "<f8", "fortran_order": False, "shape": (100000, 100000, 3)})
    npy.write(b"\0" * 64)
    z = io.BytesIO()
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("rays.npy", npy.getvalue())
    (tmp_path / "rays.npz").write_bytes(z.getvalue())
    digest = hashlib.sha256(z.getvalue()).hexdigest()
    path.write_text(re.sub(r"sha256: \w+", f"sha256: {digest}", path.read_text()))
    with pytest.raises(FileFormatError) as e:
        read_ray_table(path)
    assert str(e.value) == (f"{path}: table: rays.npz declares arrays of more than 1073741824 bytes "
                            "(rays.npy: shape [100000, 100000, 3])")
