"""Basalt calibration JSON: Basalt's own files read exactly, ours keep their structure, cameras round-trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.errors import FileFormatError
from rigcal.calib.geometry import invert_T
from rigcal.calib.io.basalt import IMU_DEFAULTS, basalt_text, read_basalt, write_basalt
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.formats import detect_format
from rigcal.calib.models.double_sphere import DoubleSphere
from rigcal.calib.models.eucm import EUCM
from rigcal.calib.models.omnidir import Omnidir

FIXTURES = Path(__file__).parent / "fixtures"
DS_FILE = FIXTURES / "basalt_euroc_ds_calib.json"
KB4_FILE = FIXTURES / "basalt_t265_kb4_calib.json"
EUCM_FILE = FIXTURES / "basalt_euroc_eucm_calib.json"


def test_basalts_double_sphere_file_reads_exactly():
    cal = read_basalt(DS_FILE)
    assert detect_format(DS_FILE) == "basalt"
    c0, c1 = cal.cameras["cam0"].model, cal.cameras["cam1"].model
    assert c0.name == "double-sphere" and c0.image_size == (752, 480)
    assert c0.params_dict() == {"fx": 349.7560023050409, "fy": 348.72454229977037, "cx": 365.89440762590149,
                                "cy": 249.32995565708704, "xi": -0.2409573942178872, "alpha": 0.566996899163044}
    assert c1.params_dict()["alpha"] == 0.5767008625037023
    # cam0 is the rig: cam1's position in it is the IMU-frame difference, turned into cam0's frame
    p0 = np.array([-0.016774788924641534, -0.068938940687127, 0.005139123188382424])
    p1 = np.array([-0.01507436282032619, 0.0412627204046637, 0.00316287258752953])
    assert cal.baseline_m == pytest.approx(np.linalg.norm(p1 - p0), abs=1e-15)
    assert cal.baseline_m == pytest.approx(0.1102, abs=1e-4)  # EuRoC's stereo baseline


@pytest.mark.parametrize(("path", "model"), [(KB4_FILE, "kannala-brandt"), (EUCM_FILE, "eucm")])
def test_basalts_kb4_and_eucm_files_read_exactly(path, model):
    cal = read_basalt(path)
    src = json.loads(path.read_text())["value0"]
    for i, c in enumerate(cal.cameras.values()):
        assert c.model.name == model
        assert c.model.params_dict() == src["intrinsics"][i]["intrinsics"]
        assert list(c.model.image_size) == src["resolution"][i]


def test_a_basalt_file_written_back_is_basalts_file(tmp_path):
    src = json.loads(KB4_FILE.read_text())
    write_basalt(read_basalt(KB4_FILE), tmp_path / "calib.json")
    out = json.loads((tmp_path / "calib.json").read_text())
    assert list(out) == ["value0"] and set(out["value0"]) == set(src["value0"])
    for key in src["value0"]:
        if key != "T_imu_cam":
            assert out["value0"][key] == src["value0"][key], key
    for a, b in zip(out["value0"]["T_imu_cam"], src["value0"]["T_imu_cam"]):
        assert max(abs(a[k] - b[k]) for k in b) < 1e-15


def test_wide_cameras_round_trip_with_basalts_keys(tmp_path, make, rng):
    ds = DoubleSphere.example()
    models = [ds, EUCM(ds.image_size, EUCM.example().params), make.kannala_brandt(rng)]
    cal = make.calibration(models, rng)
    report = write_basalt(cal, tmp_path / "calib.json")
    assert [report.summary()["cameras"][c]["kind"] for c in cal.cameras] == ["ds", "eucm", "kb4"]
    assert all(s["conversion"] == "lossless" for s in report.summary()["cameras"].values())
    assert "basalt::Calibration's defaults" in report.notes[0]
    out = json.loads((tmp_path / "calib.json").read_text())["value0"]
    assert set(out) == set(json.loads(KB4_FILE.read_text())["value0"])
    assert {k: out[k] for k in IMU_DEFAULTS} == IMU_DEFAULTS
    assert out["intrinsics"][0] == {"camera_type": "ds", "intrinsics": {
        n: ds.params_dict()[n] for n in ("fx", "fy", "cx", "cy", "xi", "alpha")}}
    back = read_basalt(tmp_path / "calib.json")
    for name, c in cal.cameras.items():
        b = back.cameras[name]
        assert (b.model.name, b.model.params.tobytes()) == (c.model.name, c.model.params.tobytes())
        assert np.max(np.abs(b.T_rig_cam - c.T_rig_cam)) < 1e-15
    # T_imu_cam is each camera's pose in the rig (= IMU) frame
    T1 = out["T_imu_cam"][1]
    assert np.allclose([T1["px"], T1["py"], T1["pz"]], cal.cameras["cam1"].T_rig_cam[:3, 3], atol=1e-16)


def test_omnidir_is_refused_naming_the_formats_that_hold_it_or_refitted_into_kb4(make, rng):
    cal = make.calibration([Omnidir.example()], rng)
    with pytest.raises(LossyConversionError, match=r"Basalt cannot hold this omnidir .*kalibr \(omni-radtan"):
        basalt_text(cal)
    _, report = basalt_text(cal, approximate=True)
    s = report.summary()["cameras"]["cam0"]
    assert (s["kind"], s["conversion"]) == ("kb4", "lossy") and 0 < s["max_px"] < 2.0


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda v: v["T_imu_cam"][1].update(qw=0.8), r"value0\.T_imu_cam\[1\]: the quaternion .* has length"),
        (lambda v: v["intrinsics"].pop(), r"value0: T_imu_cam, intrinsics and resolution differ in length"),
        (lambda v: v["intrinsics"][0].update(camera_type="fov"),
         r"value0\.intrinsics\[0\]\.camera_type: 'fov': rigcal reads Basalt's ds"),
        (lambda v: v["intrinsics"][0]["intrinsics"].pop("alpha"), r"value0\.intrinsics\[0\]\.intrinsics\.alpha"),
        (lambda v: v["intrinsics"][0]["intrinsics"].update(alpha=1.5),
         r"value0\.intrinsics\[0\]\.intrinsics: double-sphere alpha must lie in"),
    ],
)
def test_malformed_files_name_the_key(tmp_path, edit, message):
    d = json.loads(DS_FILE.read_text())
    edit(d["value0"])
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(FileFormatError, match=r"bad\.json: " + message):
        read_basalt(tmp_path / "bad.json")


def test_cam1_pose_is_relative_to_cam0(tmp_path):
    cal = read_basalt(DS_FILE)
    assert np.array_equal(cal.cameras["cam0"].T_rig_cam, np.eye(4))
    T = np.array(cal.extra["basalt"]["T_imu_cam0"]) @ cal.cameras["cam1"].T_rig_cam
    p1 = [-0.01507436282032619, 0.0412627204046637, 0.00316287258752953]
    assert np.max(np.abs(T[:3, 3] - p1)) < 1e-15
    assert np.max(np.abs(invert_T(T) @ T - np.eye(4))) < 1e-15
