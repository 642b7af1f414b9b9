"""``rigcal export`` of wide-angle cameras: Kalibr omni/ds, cv2.omnidir, Basalt; lossless or lossy, said so."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rigcal.app import cli
from rigcal.app.cli.commands import COMMANDS
from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.geometry import T_from_rvec_tvec
from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration
from rigcal.calib.models.double_sphere import DoubleSphere
from rigcal.calib.models.omnidir import Omnidir


@pytest.fixture(autouse=True)
def _export_command(monkeypatch):
    monkeypatch.setitem(COMMANDS, "export", ("rigcal.app.cli.export", "write a calibration for other systems"))


def _cal(models) -> Calibration:
    cams = {}
    for i, m in enumerate(models):
        T = np.eye(4) if i == 0 else T_from_rvec_tvec([0.01, -0.02, 0.003], [0.12, 0.001, -0.002])
        cams[f"cam{i}"] = CameraResult(model=m, T_rig_cam=T, rms_px=0.2)
    return Calibration(method="bundle", cameras=cams, residuals=Residuals(rms_px=0.2, views=9, points=500))


def _run(capsys, *argv):
    status = cli.main(["export", *map(str, argv)])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_omnidir_goes_to_kalibr_and_cv2_omnidir_exactly_and_to_basalt_only_approximated(tmp_path, capsys):
    omni = Omnidir.example()
    src = tmp_path / "calibration.yaml"
    write_calibration(_cal([omni]), src)
    status, out, _ = _run(capsys, src, "--format", "kalibr", "--json")
    summary = json.loads(out)
    assert status == 0 and summary["cameras"]["cam0"]["conversion"] == "lossless"
    assert summary["cameras"]["cam0"]["kind"] == "omni-radtan" and summary["cameras"]["cam0"]["max_px"] == 0.0
    status, out, _ = _run(capsys, tmp_path / "calibration.kalibr.yaml", "--format", "rigcal",
                          "--out", tmp_path / "back.yaml")
    assert status == 0
    assert read_calibration(tmp_path / "back.yaml").cameras["cam0"].model.params.tobytes() == omni.params.tobytes()

    status, out, _ = _run(capsys, src, "--format", "opencv-omnidir", "--json")
    assert status == 0 and json.loads(out)["cameras"]["cam0"]["conversion"] == "lossless"
    fs = cv2.FileStorage(str(tmp_path / "calibration.opencv-omnidir.yml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("xi").real() == omni.xi()

    status, _, err = _run(capsys, src, "--format", "basalt")
    assert status == 2 and "Basalt cannot hold this omnidir camera exactly" in err
    assert "formats that hold it: rigcal, json, kalibr (omni-radtan, without skew), opencv-omnidir" in err
    assert not (tmp_path / "calibration.basalt.json").exists()
    status, out, _ = _run(capsys, src, "--format", "basalt", "--approximate", "2", "--json")
    summary = json.loads(out)
    cam = summary["cameras"]["cam0"]
    assert status == 0 and (cam["kind"], cam["conversion"]) == ("kb4", "lossy") and 0 < cam["max_px"] < 2
    assert "basalt::Calibration's defaults" in summary["notes"][0]


def test_a_double_sphere_pair_converts_basalt_to_kalibr_and_back_exactly(tmp_path, capsys):
    ds = DoubleSphere.example()
    models = [ds, DoubleSphere(ds.image_size, ds.params * [1.01, 1.0, 0.99, 1.0, 1.1, 0.98])]
    write_calibration(_cal(models), tmp_path / "calibration.yaml")
    assert _run(capsys, tmp_path / "calibration.yaml", "--format", "basalt")[0] == 0
    status, out, _ = _run(capsys, tmp_path / "calibration.basalt.json", "--format", "kalibr", "--json",
                          "--out", tmp_path / "camchain.yaml")
    summary = json.loads(out)
    assert status == 0 and summary["from"] == "basalt"
    assert [c["kind"] for c in summary["cameras"].values()] == ["ds-none", "ds-none"]
    assert _run(capsys, tmp_path / "camchain.yaml", "--format", "rigcal", "--out", tmp_path / "back.yaml")[0] == 0
    back = read_calibration(tmp_path / "back.yaml")
    for c, m in zip(back.cameras.values(), models):
        assert c.model.params.tobytes() == m.params.tobytes()
    T = back.cameras["cam1"].T_rig_cam
    assert np.max(np.abs(T - T_from_rvec_tvec([0.01, -0.02, 0.003], [0.12, 0.001, -0.002]))) < 1e-15
