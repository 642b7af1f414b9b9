"""ORB-SLAM3 1.0 settings: ORB-SLAM3's own examples read, ours laid out like them and read back exactly."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.formats import detect_format
from rigcal.calib.io.orbslam3 import orbslam3_text, read_orbslam3, write_orbslam3
from rigcal.calib.models.double_sphere import DoubleSphere

FIXTURES = Path(__file__).parent / "fixtures"
TUMVI = FIXTURES / "orbslam3_stereo_TUM-VI.yaml"
EUROC = FIXTURES / "orbslam3_monoinertial_EuRoC.yaml"

#: The calibration keys of ORB-SLAM3's TUM-VI stereo example (KannalaBrandt8), in its order.
TUMVI_KEYS = ["File.version", "Camera.type"] + [
    f"Camera{i}.{k}" for i in (1, 2) for k in ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")
] + ["Stereo.T_c1_c2", "Camera.width", "Camera.height"]


def _calibration_keys(path: Path) -> list[str]:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    keys = fs.root().keys()
    return [k for k in keys if k.split(".")[0] in ("File", "Camera", "Camera1", "Camera2", "Stereo")
            and k not in ("Camera.fps", "Camera.RGB", "Camera.newWidth", "Camera.newHeight", "Stereo.ThDepth")
            and "overlapping" not in k]


def test_reads_orbslam3s_tum_vi_stereo_example():
    cal = read_orbslam3(TUMVI)
    assert list(cal.cameras) == ["cam0", "cam1"]
    m1 = cal.cameras["cam1"].model
    assert m1.name == "kannala-brandt" and m1.image_size == (512, 512)
    assert m1.params.tolist() == [190.44236969414825, 190.4344384721956, 252.59949716835982, 254.91723064636983,
                                  0.0034003170790442797, 0.001766278153469831, -0.00266312569781606,
                                  0.0003299517423931039]
    T = cal.cameras["cam1"].T_rig_cam  # Stereo.T_c1_c2, its rotation made exactly orthonormal
    assert T[:3, 3].tolist() == [0.101063427414194, 0.001946204678584, 0.001015350132563]
    assert abs(T[1, 2] - 0.046895490788700) < 1e-9


def test_reads_orbslam3s_euroc_pinhole_example():
    cal = read_orbslam3(EUROC)
    m = cal.cameras["cam0"].model
    assert m.distortion_names == ("k1", "k2", "p1", "p2")
    assert m.params.tolist() == [458.654, 457.296, 367.215, 248.375, -0.28340811, 0.07395907, 0.00019359,
                                 1.76187114e-05]
    assert detect_format(EUROC) == "orbslam3" and detect_format(TUMVI) == "orbslam3"


def test_our_stereo_file_has_the_layout_of_the_tum_vi_example(tmp_path):
    write_orbslam3(read_orbslam3(TUMVI), tmp_path / "s.yaml")
    assert _calibration_keys(tmp_path / "s.yaml") == _calibration_keys(TUMVI) == TUMVI_KEYS
    ours = cv2.FileStorage(str(tmp_path / "s.yaml"), cv2.FILE_STORAGE_READ)
    theirs = cv2.FileStorage(str(TUMVI), cv2.FILE_STORAGE_READ)
    for k in TUMVI_KEYS:
        a, b = ours.getNode(k), theirs.getNode(k)
        if k == "Stereo.T_c1_c2":
            # both 32-bit, as ORB-SLAM3 reads them; ours is the orthonormalised matrix
            assert a.mat().dtype == b.mat().dtype == np.float32
            assert np.max(np.abs(a.mat() - b.mat())) < 1e-6
        elif a.isString():
            assert a.string() == b.string()
        else:
            assert a.real() == b.real(), k
    # ORB-SLAM3 reads the columns both fisheye cameras see, and its required settings exist
    assert ours.getNode("Camera1.overlappingEnd").real() == 511 == ours.getNode("Camera2.overlappingEnd").real()
    for k in ("Camera.fps", "Camera.RGB", "Stereo.ThDepth", "ORBextractor.nFeatures", "Viewer.ViewpointF"):
        assert not ours.getNode(k).isNone(), k


def test_our_mono_file_has_the_layout_of_the_euroc_example(tmp_path):
    write_orbslam3(read_orbslam3(EUROC), tmp_path / "m.yaml")
    assert _calibration_keys(tmp_path / "m.yaml") == _calibration_keys(EUROC) == [
        "File.version", "Camera.type", "Camera1.fx", "Camera1.fy", "Camera1.cx", "Camera1.cy",
        "Camera1.k1", "Camera1.k2", "Camera1.p1", "Camera1.p2", "Camera.width", "Camera.height"]


@pytest.mark.parametrize("fisheye", [False, True])
def test_a_pair_round_trips_exactly(tmp_path, make, rng, fisheye):
    models = [make.kannala_brandt(rng), make.kannala_brandt(rng)] if fisheye else [make.pinhole(rng),
                                                                                    make.pinhole(rng)]
    cal = make.calibration(models, rng)
    cal.cameras = {"left": cal.cameras["cam0"], "right": cal.cameras["cam1"]}
    report = write_orbslam3(cal, tmp_path / "s.yaml")
    assert {h.kind.name for h in report.held} == {"KannalaBrandt8" if fisheye else "PinHole"}
    back = read_orbslam3(tmp_path / "s.yaml")
    assert list(back.cameras) == ["left", "right"]
    for n in ("left", "right"):
        assert back.cameras[n].model.params.tobytes() == cal.cameras[n].model.params.tobytes()
        assert back.cameras[n].model.name == cal.cameras[n].model.name
    assert back.cameras["right"].T_rig_cam.tobytes() == cal.cameras["right"].T_rig_cam.tobytes()
    text = (tmp_path / "s.yaml").read_text()
    assert ("Camera1.k3: " in text) and ("Camera1.k4: " in text) == fisheye


def test_what_orbslam3_cannot_hold_is_refused(tmp_path, make, rng):
    mixed = make.calibration([make.pinhole(rng), make.kannala_brandt(rng)], rng)
    with pytest.raises(FileFormatError, match="two cameras of one type"):
        orbslam3_text(mixed)
    three = make.calibration([make.pinhole(rng) for _ in range(3)], rng)
    with pytest.raises(InputError, match="at most 2 cameras"):
        orbslam3_text(three)
    rational = make.calibration([make.pinhole(rng, ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"))], rng)
    with pytest.raises(LossyConversionError, match="ORB-SLAM3 cannot hold"):
        orbslam3_text(rational)
    ds = Calibration("mono", {"c": CameraResult(DoubleSphere.example())}, Residuals(0.3, 1, 1))
    text, report = orbslam3_text(ds, approximate=True)
    assert report.held[0].kind.name == "KannalaBrandt8" and 'Camera.type: "KannalaBrandt8"' in text


def test_old_settings_and_rectified_pairs_are_refused(tmp_path):
    old = tmp_path / "old.yaml"
    old.write_text('%YAML:1.0\nCamera.type: "PinHole"\nCamera.fx: 500.0\n')
    with pytest.raises(FileFormatError, match="File.version: missing; rigcal reads ORB-SLAM3's 1.0 settings"):
        read_orbslam3(old)
    rect = tmp_path / "r.yaml"
    rect.write_text('%YAML:1.0\nFile.version: "1.0"\nCamera.type: "Rectified"\nCamera1.fx: 1.0\n')
    with pytest.raises(FileFormatError, match="'Rectified': rigcal reads PinHole and KannalaBrandt8"):
        read_orbslam3(rect)
