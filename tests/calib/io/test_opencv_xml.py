"""OpenCV FileStorage XML and the N-camera layout: cv2 reads ours to the last bit, we read them back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import FileFormatError
from rigcal.calib.geometry import invert_T
from rigcal.calib.io.formats import detect_format, read_any
from rigcal.calib.io.opencv_yaml import opencv_entries, read_opencv, write_opencv


def _fs(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    return fs


def _rig(make, rng):
    """Four cameras of three sizes and two kinds: the N-camera layout keeps each one's own."""
    return make.calibration(
        [
            make.pinhole(rng),
            make.pinhole(rng, ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"), size=(1280, 960)),
            make.kannala_brandt(rng),
            make.pinhole(rng, ("k1", "k2", "p1", "p2")),
        ],
        rng,
    )


def test_cv2_reads_a_mono_xml_file_to_the_last_bit(tmp_path, make, rng):
    m = make.pinhole(rng, ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4"))
    values = m.params.copy()
    values[4:] = [5e-324, -0.0, 1e-300, 1.5e-17, 1 / 3, 2e-308, -1e-5, 7.0, 1e17 / 3, 0.1, 0.2, 0.3]
    cal = make.calibration([type(m)(m.image_size, values, m.distortion_names)], rng)
    path = tmp_path / "cam.xml"
    write_opencv(cal, path)
    assert path.read_text().startswith('<?xml version="1.0"?>\n<opencv_storage>\n')
    fs = _fs(path)
    assert fs.getNode("camera_matrix").mat().tobytes() == cal.cameras["cam0"].model.K().tobytes()
    D = fs.getNode("distortion_coefficients").mat()
    assert D.shape == (12, 1) and D.ravel().tobytes() == values[4:].tobytes() and np.signbit(D[1, 0])
    assert fs.getNode("camera_name").string() == "cam0"
    assert int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("fisheye_model").real()) == 0
    assert fs.getNode("avg_reprojection_error").real() == cal.cameras["cam0"].rms_px
    back = read_opencv(path).cameras["cam0"].model
    assert back.params.tobytes() == values.tobytes()


def test_xml_and_yaml_hold_the_same_content_to_the_bit(tmp_path, stereo_cal):
    write_opencv(stereo_cal, tmp_path / "s.yml")
    write_opencv(stereo_cal, tmp_path / "s.xml")
    entries, _ = opencv_entries(stereo_cal)
    fy, fx = _fs(tmp_path / "s.yml"), _fs(tmp_path / "s.xml")
    assert [k for k, _ in entries] == list(fx.root().keys()) == list(fy.root().keys())
    for key, v in entries:
        a, b = fy.getNode(key), fx.getNode(key)
        if isinstance(v, np.ndarray):
            assert b.mat().tobytes() == a.mat().tobytes() == np.atleast_2d(v).astype(float).tobytes(), key
        elif isinstance(v, str):
            assert b.string() == a.string() == v.strip('"')
        else:
            assert b.real() == a.real() == v, key


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_n_cameras_read_back_by_cv2_and_by_us(tmp_path, make, rng, suffix):
    cal = _rig(make, rng)
    path = tmp_path / f"rig{suffix}"
    report = write_opencv(cal, path)
    assert [h.kind.name for h in report.held] == ["opencv-5", "opencv-8", "fisheye", "opencv-4"]
    fs = _fs(path)
    assert int(fs.getNode("camera_count").real()) == 4
    for i, (name, c) in enumerate(cal.cameras.items()):
        assert fs.getNode(f"camera_name_{i}").string() == name
        assert (int(fs.getNode(f"image_width_{i}").real()), int(fs.getNode(f"image_height_{i}").real())) == (
            c.model.image_size)
        assert int(fs.getNode(f"fisheye_model_{i}").real()) == (i == 2)
        assert fs.getNode(f"camera_matrix_{i}").mat().tobytes() == c.model.K().tobytes()
        assert fs.getNode(f"distortion_coefficients_{i}").mat().ravel().tobytes() == (
            np.asarray(c.model.dist_coeffs(), float).tobytes())
        if i == 0:
            assert fs.getNode("R_0").isNone() and fs.getNode("T_0").isNone()
            continue
        T_ci_c0 = invert_T(c.T_rig_cam)  # cam0 is the rig frame
        assert fs.getNode(f"R_{i}").mat().tobytes() == T_ci_c0[:3, :3].tobytes()
        assert fs.getNode(f"T_{i}").mat().ravel().tobytes() == T_ci_c0[:3, 3].tobytes()
    assert detect_format(path) == "opencv"
    back, fmt = read_any(path)
    assert fmt == "opencv" and list(back.cameras) == list(cal.cameras)
    for name, c in cal.cameras.items():
        b = back.cameras[name]
        assert type(b.model) is type(c.model) and b.model.params.tobytes() == c.model.params.tobytes()
        assert np.max(np.abs(b.T_rig_cam - c.T_rig_cam)) < 1e-16
    assert back.residuals.rms_px == cal.residuals.rms_px and back.residuals.views == 4


def test_we_read_an_xml_file_cv2_wrote(tmp_path):
    K = np.array([[5.2130123456789012e02, 0, 3.2240000000000001e02], [0, 5.198e02, 2.381e02], [0, 0, 1]])
    D = np.array([[-0.271, 0.094, 0.0011, -0.0007, -0.013]])
    fs = cv2.FileStorage(str(tmp_path / "c.xml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_name", "left cam")
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.release()
    cal = read_opencv(tmp_path / "c.xml")
    m = cal.cameras["left cam"].model
    assert m.K().tobytes() == K.tobytes() and m.dist_coeffs().tobytes() == D.ravel().tobytes()


def test_xml_document_types_and_malformed_files_are_refused(tmp_path):
    bomb = tmp_path / "b.xml"
    bomb.write_text('<?xml version="1.0"?>\n<!DOCTYPE x [<!ENTITY a "aaaa">]>\n<opencv_storage>&a;</opencv_storage>\n')
    with pytest.raises(FileFormatError, match="document types and entities are not read"):
        read_opencv(bomb)
    bad = tmp_path / "c.xml"
    bad.write_text('<?xml version="1.0"?>\n<opencv_storage><image_width>640</opencv_storage>\n')
    with pytest.raises(FileFormatError, match="not well-formed XML"):
        read_opencv(bad)
    n = tmp_path / "n.xml"
    n.write_text('<?xml version="1.0"?>\n<opencv_storage><camera_count>2</camera_count></opencv_storage>\n')
    with pytest.raises(FileFormatError, match="image_width_0: missing"):
        read_opencv(n)
