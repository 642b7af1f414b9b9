"""mrcal .cameramodel: mrcal's own files read, ours laid out as mrcal writes them and read back exactly."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.errors import FileFormatError
from rigcal.calib.geometry import invert_T, rotation_from_rvec
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.mrcal_model import looks_like_mrcal, mrcal_texts, parse_literal, read_mrcal, write_mrcal

FIXTURES = Path(__file__).parent / "fixtures"
OPENCV8 = FIXTURES / "mrcal_test_cam0.opencv8.cameramodel"
PINHOLE = FIXTURES / "mrcal_doc_pinhole-narrow-yawed-left.cameramodel"


def _keys_in_order(text: str) -> list[str]:
    return [k for k in ast.literal_eval(text)]


def test_reads_mrcals_opencv8_test_model_with_its_numbers():
    cal = read_mrcal(OPENCV8)
    assert list(cal.cameras) == ["mrcal_test_cam0.opencv8"]
    m = cal.cameras["mrcal_test_cam0.opencv8"].model
    assert m.image_size == (4000, 2200)
    assert m.distortion_names == ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    assert m.params.tolist() == [1761.181055, 1761.250444, 1965.706996, 1087.518797, -0.01266096516,
                                 0.03590794372, -0.0002547045941, 0.0005275929652, 0.01968883397,
                                 0.01482863541, -0.0562239888, 0.0500223357]
    # the only camera is the rig frame; mrcal's reference is kept to write it back
    assert np.array_equal(cal.cameras["mrcal_test_cam0.opencv8"].T_rig_cam, np.eye(4))
    assert cal.extra["mrcal"]["rt_rig_ref"] == [2e-2, -3e-1, -1e-2, 1.0, 2.0, -3.0]


def test_our_file_reproduces_the_fixtures_layout_and_values():
    for fixture in (OPENCV8, PINHOLE):
        theirs = ast.literal_eval(fixture.read_text())
        texts, report = mrcal_texts(read_mrcal(fixture))
        ours_text = next(iter(texts.values()))
        ours = ast.literal_eval(ours_text)  # as mrcal.cameramodel reads it
        assert report.held[0].kind.name == theirs["lensmodel"]
        assert _keys_in_order(ours_text) == ["lensmodel", "intrinsics", "rt_cam_ref", "extrinsics", "imagersize"]
        assert ours["lensmodel"] == theirs["lensmodel"]
        assert ours["intrinsics"] == theirs["intrinsics"]
        assert ours["rt_cam_ref"] == ours["extrinsics"] == [float(x) for x in theirs["extrinsics"]]
        assert ours["imagersize"] == theirs["imagersize"]
        assert "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n" in ours_text


def test_a_rig_round_trips_through_a_folder(tmp_path, make, rng):
    models = [
        make.pinhole(rng, ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")),
        make.pinhole(rng, ("k1", "k2", "p1", "p2")),
        make.pinhole(rng),
        make.pinhole(rng, ()),
        make.pinhole(rng, ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")),
    ]
    cal = make.calibration(models, rng)
    report = write_mrcal(cal, tmp_path / "rig")
    assert [h.kind.name for h in report.held] == [
        "LENSMODEL_OPENCV8", "LENSMODEL_OPENCV4", "LENSMODEL_OPENCV5", "LENSMODEL_PINHOLE", "LENSMODEL_OPENCV12"]
    files = [tmp_path / "rig" / f"cam{i}.cameramodel" for i in range(5)]
    assert report.written == [str(f) for f in files]
    back = read_mrcal(files)
    assert list(back.cameras) == list(cal.cameras)
    for name, c in cal.cameras.items():
        assert back.cameras[name].model.params.tobytes() == c.model.params.tobytes()
        assert back.cameras[name].model.distortion_names == c.model.distortion_names
        assert np.max(np.abs(back.cameras[name].T_rig_cam - c.T_rig_cam)) < 1e-15
    # mrcal's extrinsics map rig (reference) points into the camera: rt_cam_ref of T_rig_cam⁻¹
    d = ast.literal_eval(files[1].read_text())
    T_cam_rig = invert_T(cal.cameras["cam1"].T_rig_cam)
    assert np.max(np.abs(rotation_from_rvec(np.array(d["rt_cam_ref"][:3])) - T_cam_rig[:3, :3])) < 1e-15
    assert np.max(np.abs(np.array(d["rt_cam_ref"][3:]) - T_cam_rig[:3, 3])) < 1e-17


def test_mrcals_reference_is_restored_for_every_camera(tmp_path):
    # Read two mrcal models (reference away from both cameras), write them, read them again.
    write_mrcal(read_mrcal([OPENCV8, PINHOLE]), tmp_path / "out")
    again = [ast.literal_eval((tmp_path / "out" / f"{p.name}").read_text()) for p in (OPENCV8, PINHOLE)]
    for p, ours in zip((OPENCV8, PINHOLE), again):
        theirs = ast.literal_eval(p.read_text())
        assert np.max(np.abs(np.subtract(ours["rt_cam_ref"], theirs["extrinsics"]))) < 1e-15


def test_lens_models_rigcal_cannot_represent_are_refused(tmp_path):
    cahvor = tmp_path / "c.cameramodel"
    cahvor.write_text("{'lensmodel': 'LENSMODEL_CAHVOR', 'intrinsics': [1,1,1,1,0,0,0,0,0],"
                      " 'extrinsics': [0,0,0,0,0,0], 'imagersize': [640, 480]}\n")
    with pytest.raises(FileFormatError, match="lensmodel: LENSMODEL_CAHVOR: rigcal has no such model"):
        read_mrcal(cahvor)
    cahvor.write_text(cahvor.read_text().replace("LENSMODEL_CAHVOR", "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3"))
    with pytest.raises(FileFormatError, match="mrcal-convert-lensmodel"):
        read_mrcal(cahvor)


def test_a_fisheye_is_refused_for_mrcal(tmp_path, make, rng):
    cal = Calibration("mono", {"fish": CameraResult(make.kannala_brandt(rng))}, Residuals(0.3, 1, 1))
    with pytest.raises(LossyConversionError, match="mrcal cannot hold this kannala-brandt camera exactly"):
        write_mrcal(cal, tmp_path / "f.cameramodel")
    assert not (tmp_path / "f.cameramodel").exists()


def test_parser_refuses_code_deep_nesting_and_names_the_line(tmp_path):
    with pytest.raises(FileFormatError, match="line 2: unexpected .__import__"):
        parse_literal("{\n__import__('os')}", "m")
    with pytest.raises(FileFormatError, match="nested more than 8 levels"):
        parse_literal("[" * 50 + "]" * 50, "m")
    with pytest.raises(FileFormatError, match="line 3: key 'a' given twice"):
        parse_literal("{'a': 1,\n\n'a': 2}", "m")
    with pytest.raises(FileFormatError, match="a number of 5000 characters"):
        parse_literal("{'a': " + "1" * 5000 + "}", "m")
    assert parse_literal("{'a': [1, 2.5e-3,], # note\n 'b': b'x'}", "m") == {"a": [1, 2.5e-3], "b": b"x"}
    assert looks_like_mrcal(OPENCV8.read_text()) and not looks_like_mrcal("{\"lens\": 1}")
