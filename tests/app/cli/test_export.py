"""``rigcal export``: writes every format, converts between them, refuses lossy or malformed input with exit 2."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from rigcal.app import cli
from rigcal.app.cli.commands import COMMANDS
from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.geometry import T_from_rvec_tvec
from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration
from rigcal.calib.models.pinhole import PinholeOpenCV


@pytest.fixture(autouse=True)
def _export_command(monkeypatch):
    # The command is reached through the real CLI, whether or not the registry lists it yet.
    monkeypatch.setitem(COMMANDS, "export", ("rigcal.app.cli.export", "write a calibration for other systems"))


def _cal(distortion=("k1", "k2", "p1", "p2", "k3"), k3=-0.013) -> Calibration:
    values = [521.3, 519.8, 322.4, 238.1, -0.271, 0.094, 0.0011, -0.0007, k3]
    cams = {}
    for name, T in (("left", np.eye(4)), ("right", T_from_rvec_tvec([0.01, -0.02, 0.003], [0.1, 0.001, -0.002]))):
        m = PinholeOpenCV.from_values((640, 480), dict(zip(("fx", "fy", "cx", "cy", *distortion), values)),
                                      distortion=distortion)
        cams[name] = CameraResult(model=m, T_rig_cam=T, rms_px=0.3)
    return Calibration(method="stereo", cameras=cams, residuals=Residuals(rms_px=0.31, views=12, points=600))


def _run(capsys, *argv):
    status = cli.main(["export", *map(str, argv)])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_export_to_opencv_reads_back_in_cv2(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    status, out, _ = _run(capsys, src, "--format", "opencv", "--json")
    assert status == 0
    summary = json.loads(out)
    written = tmp_path / "calibration.opencv.yml"
    assert summary["written"] == [str(written)] and summary["from"] == "rigcal"
    assert summary["cameras"]["right"]["exact"] is True
    fs = cv2.FileStorage(str(written), cv2.FILE_STORAGE_READ)
    assert fs.getNode("M2").mat().tobytes() == _cal().cameras["right"].model.K().tobytes()


def test_convert_ros_pair_to_kalibr_and_back(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(distortion=("k1", "k2", "p1", "p2")), src)
    status, out, _ = _run(capsys, src, "--format", "ros", "--out", tmp_path / "ros")
    assert status == 0 and "wrote" in out
    assert sorted(p.name for p in (tmp_path / "ros").iterdir()) == ["left.yaml", "right.yaml"]
    status, out, _ = _run(capsys, tmp_path / "ros" / "left.yaml", tmp_path / "ros" / "right.yaml",
                          "--format", "kalibr", "--out", tmp_path / "camchain.yaml", "--json")
    assert status == 0 and json.loads(out)["from"] == "ros"
    chain = yaml.safe_load((tmp_path / "camchain.yaml").read_text())
    # plumb_bob with k3 = 0 is radtan exactly.
    assert chain["cam1"]["distortion_model"] == "radtan" and chain["cam1"]["rostopic"] == "/right/image_raw"
    status, _, _ = _run(capsys, tmp_path / "camchain.yaml", "--format", "rigcal", "--out", tmp_path / "back.yaml")
    assert status == 0
    back = read_calibration(tmp_path / "back.yaml")
    orig = _cal(distortion=("k1", "k2", "p1", "p2"))
    assert back.cameras["right"].model.params.tobytes() == orig.cameras["right"].model.params.tobytes()
    assert np.max(np.abs(back.cameras["right"].T_rig_cam - orig.cameras["right"].T_rig_cam)) < 1e-14


def test_lossy_export_is_refused_then_approximated(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    status, _, err = _run(capsys, src, "--format", "kalibr")
    assert status == 2
    assert "rigcal export: error: left: Kalibr cannot hold" in err and "--approximate" in err
    assert not (tmp_path / "calibration.kalibr.yaml").exists()
    # radtan has no k3: the refit differs by 0.28 px, more than --approximate's default 0.1 px allows,
    # so the file is written and the export's verdict fails (exit 1), naming the tolerance that admits it
    status, out, _ = _run(capsys, src, "--format", "kalibr", "--approximate", "--json")
    summary = json.loads(out)
    cams = summary["cameras"]
    assert cams["left"]["exact"] is False and 0.1 < cams["left"]["max_px"] < 0.5 and cams["left"]["pixels"] > 1000
    assert cams["left"]["conversion"] == "lossy"
    assert status == 1 and summary["ok"] is False and (tmp_path / "calibration.kalibr.yaml").is_file()
    check = {c["camera"]: c for c in summary["verdict"]["checks"]}["left"]
    assert check["name"] == "conversion_loss" and check["value"] == cams["left"]["max_px"] and check["limit"] == 0.1
    assert "--approximate 0.28" in check["action"]
    status, out, _ = _run(capsys, src, "--format", "kalibr", "--approximate", "0.28", "--json")
    assert status == 0 and json.loads(out)["ok"] is True


def test_one_camera_and_unknown_camera(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    status, _, _ = _run(capsys, src, "--format", "ros", "--camera", "right", "--out", tmp_path / "r.yaml")
    assert status == 0 and yaml.safe_load((tmp_path / "r.yaml").read_text())["camera_name"] == "right"
    status, _, err = _run(capsys, src, "--format", "ros", "--camera", "middle")
    assert status == 2 and "--camera middle: no such camera; the calibration has left, right" in err


def test_malformed_input_exits_2_with_the_key(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    d = yaml.safe_load(src.read_text())
    d["cameras"]["right"]["T_rig_cam"] = d["cameras"]["right"]["T_rig_cam"][:3]
    src.write_text(yaml.safe_dump(d, sort_keys=False))
    status, out, err = _run(capsys, src, "--format", "json", "--json")
    assert status == 2
    assert json.loads(out.splitlines()[-1])["error_type"] == "FileFormatError"
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith("calibration.yaml: cameras.right.T_rig_cam: expected 4x4, got 3x4")


def test_help_lists_every_format_with_what_it_holds(capsys):
    from rigcal.app.cli.export import FORMATS_IN, FORMATS_OUT, HOLDS

    with pytest.raises(SystemExit) as e:
        cli.main(["export", "--help"])
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    for name in dict.fromkeys(FORMATS_OUT + FORMATS_IN):
        assert f" {name} (" in out and " ".join(HOLDS[name].split()) in out
    assert "FULL_OPENCV (k1..k6), OPENCV_FISHEYE (kannala-brandt, rays in front of the camera only)" in out


def test_export_to_colmap_text_and_binary_and_back(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    status, out, _ = _run(capsys, src, "--format", "colmap", "--json")
    assert status == 0
    written = tmp_path / "calibration.colmap.txt"
    summary = json.loads(out)
    assert summary["written"] == [str(written)]
    assert {c["kind"] for c in summary["cameras"].values()} == {"FULL_OPENCV"}
    assert "rig's camera poses are not written" in summary["notes"][0]
    line = written.read_text().splitlines()[4].split()
    assert line[:4] == ["1", "FULL_OPENCV", "640", "480"] and float(line[6]) == 322.4 + 0.5
    status, _, _ = _run(capsys, written, "--format", "colmap", "--out", tmp_path / "cameras.bin")
    assert status == 0 and (tmp_path / "cameras.bin").stat().st_size == 8 + 2 * (24 + 12 * 8)
    status, out, _ = _run(capsys, tmp_path / "cameras.bin", "--format", "rigcal", "--out", tmp_path / "b.yaml",
                          "--json")
    assert status == 0 and json.loads(out)["from"] == "colmap"
    back = read_calibration(tmp_path / "b.yaml")
    assert back.cameras["camera2"].model.param("cx") == 322.4


def test_export_a_pair_to_mrcal_and_back(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    status, out, _ = _run(capsys, src, "--format", "mrcal", "--json")
    assert status == 0
    folder = tmp_path / "calibration.mrcal"
    assert json.loads(out)["written"] == [str(folder / "left.cameramodel"), str(folder / "right.cameramodel")]
    assert json.loads(out)["cameras"]["left"]["kind"] == "LENSMODEL_OPENCV5"
    status, out, _ = _run(capsys, folder / "left.cameramodel", folder / "right.cameramodel", "--format", "rigcal",
                          "--out", tmp_path / "back.yaml", "--json")
    assert status == 0 and json.loads(out)["from"] == "mrcal"
    back, orig = read_calibration(tmp_path / "back.yaml"), _cal()
    assert back.cameras["right"].model.params.tobytes() == orig.cameras["right"].model.params.tobytes()
    assert np.max(np.abs(back.cameras["right"].T_rig_cam - orig.cameras["right"].T_rig_cam)) < 1e-15
    status, out, _ = _run(capsys, src, "--format", "mrcal", "--camera", "right", "--out", tmp_path / "r.cameramodel")
    assert status == 0 and "'lensmodel':  'LENSMODEL_OPENCV5'" in (tmp_path / "r.cameramodel").read_text()


def test_export_to_opencv_xml_reads_back_in_cv2(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(), src)
    status, _, _ = _run(capsys, src, "--format", "opencv", "--out", tmp_path / "stereo.xml")
    assert status == 0
    fs = cv2.FileStorage(str(tmp_path / "stereo.xml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("M2").mat().tobytes() == _cal().cameras["right"].model.K().tobytes()
    assert fs.getNode("camera_name_2").string() == "right"
    status, out, _ = _run(capsys, tmp_path / "stereo.xml", "--format", "json", "--out", tmp_path / "c.json", "--json")
    assert status == 0 and json.loads(out)["from"] == "opencv"


def test_export_to_orbslam3_and_vins_and_back(tmp_path, capsys):
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal(distortion=("k1", "k2", "p1", "p2")), src)
    status, out, _ = _run(capsys, src, "--format", "orbslam3", "--json")
    assert status == 0 and json.loads(out)["written"] == [str(tmp_path / "calibration.orbslam3.yaml")]
    fs = cv2.FileStorage(str(tmp_path / "calibration.orbslam3.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("Camera.type").string() == "PinHole" and fs.getNode("Camera2.cx").real() == 322.4
    status, out, _ = _run(capsys, src, "--format", "vins", "--json")
    folder = tmp_path / "calibration.vins"
    assert status == 0 and sorted(p.name for p in folder.iterdir()) == ["left.yaml", "right.yaml", "vins_config.yaml"]
    status, out, _ = _run(capsys, folder / "vins_config.yaml", "--format", "rigcal", "--out", tmp_path / "b.yaml",
                          "--json")
    assert status == 0 and json.loads(out)["from"] == "vins"
    back, orig = read_calibration(tmp_path / "b.yaml"), _cal(distortion=("k1", "k2", "p1", "p2"))
    assert back.cameras["right"].T_rig_cam.tobytes() == orig.cameras["right"].T_rig_cam.tobytes()
    assert back.cameras["right"].model.params.tobytes() == orig.cameras["right"].model.params.tobytes()
