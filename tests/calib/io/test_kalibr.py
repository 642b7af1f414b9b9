"""Kalibr camchain: the documented examples read, our files keep Kalibr's layout, chains round-trip."""

from __future__ import annotations

import copy
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from rigcal.calib.errors import FileFormatError
from rigcal.calib.geometry import T_from_rvec_tvec, invert_T
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.kalibr import kalibr_text, read_kalibr, write_kalibr
from rigcal.calib.io.refit import pixel_grid
from rigcal.calib.models.double_sphere import DoubleSphere
from rigcal.calib.models.eucm import EUCM
from rigcal.calib.models.omnidir import Omnidir

FIXTURES = Path(__file__).parent / "fixtures"
WIKI_T_C1_C0 = np.array(
    [
        [0.99998854, 0.00216014, 0.00427195, -0.11003785],
        [-0.00221074, 0.99992702, 0.01187697, 0.00045792],
        [-0.00424598, -0.01188627, 0.99992034, -0.00064487],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def test_equidistant_stereo_example_reads_exactly():
    cal = read_kalibr(FIXTURES / "kalibr_equidistant_stereo.yaml")
    assert list(cal.cameras) == ["cam0", "cam1"]
    c0, c1 = cal.cameras["cam0"].model, cal.cameras["cam1"].model
    assert c0.name == "kannala-brandt" and c0.image_size == (752, 480)
    assert c1.params.tolist() == [458.655, 457.296, 367.215, 248.375, -0.01353, 0.05274, -0.04979, 0.01355]
    T_c1_c0 = invert_T(cal.cameras["cam1"].T_rig_cam)
    assert np.max(np.abs(T_c1_c0[:3, 3] - [-0.11016, 0.00007, 0.00025])) < 1e-15
    assert cal.baseline_m == pytest.approx(0.110160, abs=1e-5)
    assert cal.extra["kalibr"]["cam1"]["timeshift_cam_imu"] == -8.0e-05


def test_wiki_example_with_an_omni_camera_reads_exactly_as_cv2_omnidir():
    cal = read_kalibr(FIXTURES / "kalibr_wiki_chain.yaml")
    c0 = cal.cameras["cam0"].model
    assert c0.params_dict() == {
        "fx": 461.629,
        "fy": 460.152,
        "cx": 362.680,
        "cy": 246.049,
        "k1": -0.27695497,
        "k2": 0.06712482,
        "p1": 0.00087538,
        "p2": 0.00011556,
    }
    # cam1 = cam0 point -> cam1 by T_cn_cnm1; the rig is cam0.
    T = cal.cameras["cam1"].T_rig_cam
    assert np.max(np.abs(T @ WIKI_T_C1_C0 - np.eye(4))) < 1e-7
    c1 = cal.cameras["cam1"].model
    assert c1.name == "omnidir" and "refit" not in cal.extra
    assert c1.params_dict() == {"xi": 0.80065662, "fx": 833.006, "fy": 830.345, "cx": 373.850, "cy": 253.749,
                                "k1": -0.33518750, "k2": 0.13211436, "p1": 0.00055967, "p2": 0.00057686}
    # Kalibr's omni-radtan is cv2.omnidir's projection with K = [[fu, 0, pu], [0, fv, pv], [0, 0, 1]].
    _, d = c1.unproject(pixel_grid((752, 480), 25, offset=0.25))
    d = d[np.all(np.isfinite(d), axis=1)]
    K = np.array([[833.006, 0, 373.850], [0, 830.345, 253.749], [0, 0, 1]])
    D = np.array([[-0.33518750, 0.13211436, 0.00055967, 0.00057686]])
    q_cv, _ = cv2.omnidir.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, 0.80065662, D)
    assert np.max(np.abs(q_cv.reshape(-1, 2) - c1.project(d))) < 1e-9
    assert cal.extra["kalibr"]["cam0"]["T_cam_imu"][1][0] == -0.9998017


def _wide_models() -> list:
    omni = Omnidir.example()
    return [omni, DoubleSphere(omni.image_size, DoubleSphere.example().params),
            EUCM(omni.image_size, EUCM.example().params)]


def test_omni_ds_and_eucm_cameras_write_as_kalibr_names_them_and_round_trip_exactly(tmp_path, make, rng):
    cal = make.calibration(_wide_models(), rng)
    report = write_kalibr(cal, tmp_path / "camchain.yaml")
    d = yaml.safe_load((tmp_path / "camchain.yaml").read_text())
    assert [(d[k]["camera_model"], d[k]["distortion_model"]) for k in d] == [
        ("omni", "radtan"), ("ds", "none"), ("eucm", "none")]
    v = [m.params_dict() for m in _wide_models()]
    assert d["cam0"]["intrinsics"] == [v[0][n] for n in ("xi", "fx", "fy", "cx", "cy")]
    assert d["cam0"]["distortion_coeffs"] == [v[0][n] for n in ("k1", "k2", "p1", "p2")]
    assert d["cam1"]["intrinsics"] == [v[1][n] for n in ("xi", "alpha", "fx", "fy", "cx", "cy")]
    assert d["cam2"]["intrinsics"] == [v[2][n] for n in ("alpha", "beta", "fx", "fy", "cx", "cy")]
    assert d["cam1"]["distortion_coeffs"] == [] and d["cam2"]["distortion_coeffs"] == []
    summary = report.summary()["cameras"]
    assert [summary[c]["kind"] for c in ("cam0", "cam1", "cam2")] == ["omni-radtan", "ds-none", "eucm-none"]
    assert all(s["exact"] for s in summary.values())
    back = read_kalibr(tmp_path / "camchain.yaml")
    for name, c in cal.cameras.items():
        b = back.cameras[name].model
        assert (b.name, b.params.tobytes(), b.param_names) == (c.model.name, c.model.params.tobytes(),
                                                               c.model.param_names)
        assert np.max(np.abs(back.cameras[name].T_rig_cam - c.T_rig_cam)) < 1e-15


def test_a_skewed_omnidir_camera_is_refused_naming_the_formats_that_hold_it(make, rng):
    omni = Omnidir.example()
    skewed = Omnidir.from_values(omni.image_size, omni.params_dict() | {"s": 0.4})
    with pytest.raises(LossyConversionError, match=r"Kalibr cannot hold this omnidir camera exactly.*"
                                                   r"formats that hold it: .*opencv-omnidir"):
        kalibr_text(make.calibration([skewed], rng))


def test_written_camchain_has_kalibrs_layout(make, rng):
    models = [make.pinhole(rng, ("k1", "k2", "p1", "p2")) for _ in range(3)]
    cal = make.calibration(models, rng)
    text, report = kalibr_text(cal)
    d = yaml.safe_load(text)
    assert list(d) == ["cam0", "cam1", "cam2"]
    assert list(d["cam0"]) == [
        "cam_overlaps",
        "camera_model",
        "distortion_coeffs",
        "distortion_model",
        "intrinsics",
        "resolution",
        "rostopic",
    ]
    assert list(d["cam1"])[0] == "T_cn_cnm1"
    assert d["cam1"]["camera_model"] == "pinhole" and d["cam1"]["distortion_model"] == "radtan"
    assert d["cam2"]["resolution"] == [640, 480] and d["cam2"]["rostopic"] == "/cam2/image_raw"
    assert d["cam0"]["cam_overlaps"] == [1, 2]
    m1 = cal.cameras["cam1"].model
    assert d["cam1"]["intrinsics"] == [m1.param(n) for n in ("fx", "fy", "cx", "cy")]
    # T_cn_cnm1 takes cam1 points into cam2 coordinates.
    T21 = np.array(d["cam2"]["T_cn_cnm1"])
    p1 = np.array([0.1, 0.2, 1.5])
    p_rig = cal.cameras["cam1"].T_rig_cam[:3, :3] @ p1 + cal.cameras["cam1"].T_rig_cam[:3, 3]
    p2 = invert_T(cal.cameras["cam2"].T_rig_cam)
    assert np.allclose(T21[:3, :3] @ p1 + T21[:3, 3], p2[:3, :3] @ p_rig + p2[:3, 3], atol=1e-15)


def test_chain_round_trip(tmp_path, make, rng):
    models = [make.pinhole(rng, ("k1", "k2", "p1", "p2")), make.kannala_brandt(rng, (752, 480)), make.pinhole(rng, ())]
    cal = make.calibration(models, rng)
    cal.cameras = {"left": cal.cameras["cam0"], "right": cal.cameras["cam1"], "aux": cal.cameras["cam2"]}
    cal.views = []
    write_kalibr(cal, tmp_path / "camchain.yaml")
    back = read_kalibr(tmp_path / "camchain.yaml")
    assert list(back.cameras) == ["left", "right", "aux"]
    for name, c in cal.cameras.items():
        b = back.cameras[name]
        assert b.model.params.tobytes() == c.model.params.tobytes()
        assert b.model.param_names == c.model.param_names
        assert np.max(np.abs(b.T_rig_cam - c.T_rig_cam)) < 1e-15
    assert yaml.safe_load((tmp_path / "camchain.yaml").read_text())["cam2"]["distortion_model"] == "none"


def test_k3_is_refused_for_radtan_unless_zero_or_approximate(tmp_path, make, rng):
    m = make.pinhole(rng)  # k1 k2 p1 p2 k3, k3 != 0
    cal = make.calibration([m], rng)
    with pytest.raises(LossyConversionError, match=r"Kalibr cannot hold .*k3.*--approximate"):
        kalibr_text(cal)
    text, report = kalibr_text(cal, approximate=True)
    assert report.held[0].kind.name == "radtan" and 0 < report.held[0].refit.max_px < 0.5
    # k3 = 0 exactly: the same camera, held exactly.
    zero = type(m)(m.image_size, np.concatenate([m.params[:8], [0.0]]), m.distortion_names)
    text, report = kalibr_text(make.calibration([zero], rng))
    assert (
        report.held[0].refit is None and yaml.safe_load(text)["cam0"]["distortion_coeffs"] == zero.params[4:8].tolist()
    )


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["cam1"].pop("T_cn_cnm1"), r"cam1\.T_cn_cnm1: missing"),
        (lambda d: d["cam1"].update(T_cn_cnm1=d["cam1"]["T_cn_cnm1"][:3]), r"cam1\.T_cn_cnm1: expected 4x4, got 3x4"),
        (lambda d: d["cam0"].update(intrinsics=[461.6, 460.1, 362.6]), r"cam0\.intrinsics: expected 4 numbers, got 3"),
        (
            lambda d: d["cam0"]["distortion_coeffs"].__setitem__(0, float("nan")),
            r"cam0\.distortion_coeffs\[0\]: expected a finite number, got nan",
        ),
        (lambda d: d["cam0"].update(camera_model="mei"), r"cam0\.camera_model: 'mei': rigcal reads pinhole, omni, ds"),
        (lambda d: d["cam0"].update(camera_model="ds"),
         r"cam0\.distortion_model: ds cameras take none, not equidistant"),
        (lambda d: d["cam0"].update(resolution="752x480"), r"cam0\.resolution: expected a list of numbers"),
        (
            lambda d: d.update(cam3=copy.deepcopy(d["cam1"])),
            r"cam3: unexpected key; a camchain has cam0, cam1, \.\.\. in sequence",
        ),
    ],
)
def test_malformed_files_name_the_key(tmp_path, edit, message):
    d = yaml.safe_load((FIXTURES / "kalibr_equidistant_stereo.yaml").read_text())
    edit(d)
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(FileFormatError, match=r"bad\.yaml: " + message):
        read_kalibr(tmp_path / "bad.yaml")


def test_kalibr_rotation_must_be_a_rotation(tmp_path):
    d = yaml.safe_load((FIXTURES / "kalibr_equidistant_stereo.yaml").read_text())
    d["cam1"]["T_cn_cnm1"] = T_from_rvec_tvec([0.1, 0, 0], [0.1, 0, 0]).tolist()
    d["cam1"]["T_cn_cnm1"][0][0] = 1.1
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(d))
    with pytest.raises(FileFormatError, match=r"cam1\.T_cn_cnm1: the rotation part is not a rotation"):
        read_kalibr(tmp_path / "bad.yaml")
