"""VINS-Fusion: camodocal camera files laid out as VINS-Fusion's own, a config with body_T_camN, exact round trips."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.formats import detect_format
from rigcal.calib.io.vins import read_vins, vins_texts, write_vins
from rigcal.calib.models.double_sphere import DoubleSphere
from rigcal.calib.models.omnidir import Omnidir

FIXTURES = Path(__file__).parent / "fixtures"
PINHOLE = FIXTURES / "vins_euroc_cam0_pinhole.yaml"
MEI = FIXTURES / "vins_euroc_cam0_mei.yaml"
CONFIG = FIXTURES / "vins_euroc_stereo_config.yaml"


def _tree(path: Path) -> list[tuple[str, list[str]]]:
    """Top-level keys and the keys of each mapping below them, as cv2.FileStorage reads them."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    return [(k, list(fs.getNode(k).keys()) if fs.getNode(k).isMap() else []) for k in fs.root().keys()]


def _write_one(tmp_path, cal):
    texts, report = vins_texts(cal)
    (name,) = [n for n in texts if n != "vins_config.yaml"]
    (tmp_path / name).write_text(texts[name])
    return tmp_path / name, report


def test_reads_vins_fusions_euroc_cameras():
    m = read_vins(PINHOLE).cameras["camera"].model
    assert m.name == "pinhole-opencv" and m.image_size == (752, 480)
    assert m.params.tolist() == [4.6115862106007575e02, 4.5975286598073296e02, 3.6265929181685937e02,
                                 2.4852105668448124e02, -2.9545645106987750e-01, 8.6623215640186171e-02,
                                 2.0132892276082517e-06, 1.3924531371276508e-05]
    mei = read_vins(MEI).cameras["camera"].model
    assert mei.name == "omnidir"
    assert mei.params_dict() == {"xi": 3.6313355285286337, "fx": 2138.7619122017772, "fy": 2131.5886210259278,
                                 "cx": 361.19856633263799, "cy": 248.27644773395667, "k1": 1.1757726639872075,
                                 "k2": 15.491281051140213, "p1": -8.1237172954550494e-04,
                                 "p2": 6.7297684030310243e-04}
    assert detect_format(PINHOLE) == detect_format(MEI) == detect_format(CONFIG) == "vins"


@pytest.mark.parametrize("fixture", [PINHOLE, MEI])
def test_our_camera_files_reproduce_the_fixtures_layout_and_values(tmp_path, fixture):
    ours, report = _write_one(tmp_path, read_vins(fixture))
    assert _tree(ours) == _tree(fixture)
    a = cv2.FileStorage(str(ours), cv2.FILE_STORAGE_READ)
    b = cv2.FileStorage(str(fixture), cv2.FILE_STORAGE_READ)
    for key, sub in _tree(fixture):
        for k in sub:
            assert a.getNode(key).getNode(k).real() == b.getNode(key).getNode(k).real(), (key, k)
    assert a.getNode("model_type").string() == b.getNode("model_type").string()
    assert a.getNode("camera_name").string() == "camera"


def test_kannala_brandt_is_camodocals_layout_with_shifted_names(tmp_path, make, rng):
    kb = make.kannala_brandt(rng)
    ours, report = _write_one(tmp_path, make.calibration([kb], rng))
    assert report.held[0].kind.name == "KANNALA_BRANDT"
    # camodocal's EquidistantCamera::writeToYamlFile: k2 k3 k4 k5 mu mv u0 v0 under projection_parameters
    assert _tree(ours) == [("model_type", []), ("camera_name", []), ("image_width", []), ("image_height", []),
                           ("projection_parameters", ["k2", "k3", "k4", "k5", "mu", "mv", "u0", "v0"])]
    fs = cv2.FileStorage(str(ours), cv2.FILE_STORAGE_READ)
    proj = fs.getNode("projection_parameters")
    assert [proj.getNode(k).real() for k in ("k2", "k3", "k4", "k5")] == kb.params[4:].tolist()
    assert [proj.getNode(k).real() for k in ("mu", "mv", "u0", "v0")] == kb.params[:4].tolist()


@pytest.mark.parametrize("kind", ["pinhole", "fisheye", "mei"])
def test_a_stereo_rig_round_trips_through_the_config(tmp_path, make, rng, kind):
    if kind == "pinhole":
        models = [make.pinhole(rng, ("k1", "k2", "p1", "p2")), make.pinhole(rng, ("k1", "k2", "p1", "p2"))]
    elif kind == "fisheye":
        models = [make.kannala_brandt(rng), make.kannala_brandt(rng)]
    else:
        models = [Omnidir.example(), Omnidir.example().with_params(Omnidir.example().params * 1.001)]
    cal = make.calibration(models, rng)
    report = write_vins(cal, tmp_path / "vins")
    assert sorted(Path(p).name for p in report.written) == ["cam0.yaml", "cam1.yaml", "vins_config.yaml"]
    fs = cv2.FileStorage(str(tmp_path / "vins" / "vins_config.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("cam1_calib").string() == "cam1.yaml" and int(fs.getNode("num_of_cam").real()) == 2
    assert fs.getNode("body_T_cam0").mat().tobytes() == np.eye(4).tobytes()
    assert fs.getNode("body_T_cam1").mat().tobytes() == cal.cameras["cam1"].T_rig_cam.tobytes()
    back = read_vins(tmp_path / "vins" / "vins_config.yaml")
    assert list(back.cameras) == ["cam0", "cam1"]
    for n, c in cal.cameras.items():
        assert back.cameras[n].model.name == c.model.name
        assert back.cameras[n].model.params.tobytes() == c.model.params.tobytes()
        assert back.cameras[n].T_rig_cam.tobytes() == c.T_rig_cam.tobytes()


def test_the_config_keys_are_vins_fusions(tmp_path, make, rng):
    texts, _ = vins_texts(make.calibration([make.pinhole(rng, ("k1", "k2", "p1", "p2"))] * 2, rng))
    (tmp_path / "c.yaml").write_text(texts["vins_config.yaml"])
    ours = [k for k, _ in _tree(tmp_path / "c.yaml")]
    theirs = [k for k, _ in _tree(CONFIG)]
    assert ours == ["imu", "num_of_cam", "cam0_calib", "cam1_calib", "image_width", "image_height",
                    "body_T_cam0", "body_T_cam1"]
    assert all(k in theirs for k in ours)


def test_reading_the_euroc_config_puts_the_rig_at_cam0(tmp_path):
    for n in ("cam0_mei.yaml", "cam1_mei.yaml"):
        (tmp_path / n).write_text(MEI.read_text())
    (tmp_path / "config.yaml").write_text(CONFIG.read_text())
    cal = read_vins(tmp_path / "config.yaml")
    assert list(cal.cameras) == ["camera", "camera_1"]
    fs = cv2.FileStorage(str(CONFIG), cv2.FILE_STORAGE_READ)
    T_b_c0, T_b_c1 = fs.getNode("body_T_cam0").mat(), fs.getNode("body_T_cam1").mat()
    expected = np.linalg.inv(T_b_c0) @ T_b_c1
    assert np.max(np.abs(cal.cameras["camera_1"].T_rig_cam - expected)) < 1e-6  # the example's 12 digits
    assert abs(np.linalg.norm(expected[:3, 3]) - 0.110) < 1e-3


def test_what_camodocal_cannot_hold_is_refused(tmp_path, make, rng):
    eight = make.calibration([make.pinhole(rng)], rng)  # k3 != 0
    with pytest.raises(LossyConversionError, match="VINS-Fusion \\(camodocal\\) cannot hold"):
        vins_texts(eight)
    ds = Calibration("mono", {"c": CameraResult(DoubleSphere.example())}, Residuals(0.3, 1, 1))
    _, report = vins_texts(ds, approximate=True)
    assert report.held[0].kind.name == "KANNALA_BRANDT" and report.held[0].refit.max_px < 1.0
    bad = tmp_path / "config.yaml"
    bad.write_text('%YAML:1.0\nnum_of_cam: 1\ncam0_calib: "../x.yaml"\n')
    with pytest.raises(FileFormatError, match="beside the config only"):
        read_vins(bad)
    scaramuzza = tmp_path / "s.yaml"
    scaramuzza.write_text("%YAML:1.0\n---\nmodel_type: SCARAMUZZA\nimage_width: 640\nimage_height: 480\n"
                          "projection_parameters:\n   p0: 1.0\n")
    with pytest.raises(FileFormatError, match="'SCARAMUZZA': rigcal reads PINHOLE, KANNALA_BRANDT and MEI"):
        read_vins(scaramuzza)
