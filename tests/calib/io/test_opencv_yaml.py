"""OpenCV FileStorage YAML: cv2 reads ours to the last bit, we read cv2's, stereo matrices agree with OpenCV."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.geometry import invert_T
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.opencv_yaml import opencv_text, read_opencv, write_opencv
from rigcal.calib.models.tsai import TsaiModel


def _fs(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.isOpened()
    return fs


def test_cv2_reads_a_mono_file_to_the_last_bit(tmp_path, mono_cal):
    path = tmp_path / "cam.yml"
    write_opencv(mono_cal, path)
    assert path.read_text().startswith("%YAML:1.0\n---\n")
    m = mono_cal.cameras["cam0"].model
    fs = _fs(path)
    assert fs.getNode("camera_matrix").mat().tobytes() == m.K().tobytes()
    D = fs.getNode("distortion_coefficients").mat()
    assert D.shape == (5, 1) and D.ravel().tobytes() == m.dist_coeffs().tobytes()
    assert int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("image_height").real()) == 480
    assert int(fs.getNode("fisheye_model").real()) == 0
    assert fs.getNode("avg_reprojection_error").real() == mono_cal.cameras["cam0"].rms_px
    assert fs.getNode("camera_name").string() == "cam0"


def test_cv2_reads_awkward_numbers_exactly(tmp_path, make, rng):
    # Denormals, huge values and a negative zero survive the text to the last bit.
    m = make.pinhole(rng, ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4"))
    values = m.params.copy()
    values[4:] = [5e-324, -0.0, 1e-300, 1.5e-17, 1 / 3, 2e-308, -1e-5, 7.0, 1e17 / 3, 0.1, 0.2, 0.3]
    m = type(m)(m.image_size, values, m.distortion_names)
    cal = make.calibration([m], rng)
    write_opencv(cal, tmp_path / "c.yml")
    fs = _fs(tmp_path / "c.yml")  # the nodes live as long as the storage
    D = fs.getNode("distortion_coefficients").mat().ravel()
    assert D.tobytes() == values[4:].tobytes()
    assert np.signbit(D[1])
    back = read_opencv(tmp_path / "c.yml").cameras["cam0"].model
    assert back.params.tobytes() == values.tobytes()


def test_cv2_reads_a_stereo_file_and_its_matrices_match_opencv(tmp_path, stereo_cal):
    path = tmp_path / "stereo.yml"
    write_opencv(stereo_cal, path)
    fs = _fs(path)
    c0, c1 = stereo_cal.cameras["cam0"], stereo_cal.cameras["cam1"]
    T_c1_c0 = invert_T(c1.T_rig_cam)
    assert fs.getNode("M1").mat().tobytes() == c0.model.K().tobytes()
    assert fs.getNode("M2").mat().tobytes() == c1.model.K().tobytes()
    assert fs.getNode("D2").mat().ravel().tobytes() == c1.model.dist_coeffs().tobytes()
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat()
    assert R.tobytes() == T_c1_c0[:3, :3].tobytes() and T.ravel().tobytes() == T_c1_c0[:3, 3].tobytes()
    # R1 R2 P1 P2 Q are what cv2.stereoRectify gives on the same input, to the bit.
    ref = cv2.stereoRectify(
        c0.model.K(),
        c0.model.dist_coeffs(),
        c1.model.K(),
        c1.model.dist_coeffs(),
        (640, 480),
        R,
        T,
        flags=cv2.CALIB_ZERO_DISPARITY,
        alpha=0.0,
    )
    for key, want in zip(("R1", "R2", "P1", "P2", "Q"), ref[:5]):
        assert fs.getNode(key).mat().tobytes() == want.tobytes(), key
    # E and F satisfy the epipolar constraint for a scene point seen by both cameras.
    E, F = fs.getNode("E").mat(), fs.getNode("F").mat()
    X0 = np.array([0.05, -0.03, 1.2])
    X1 = T_c1_c0[:3, :3] @ X0 + T_c1_c0[:3, 3]
    assert abs(X1 @ E @ X0) < 1e-15
    u0 = c0.model.K() @ (X0 / X0[2])
    u1 = c1.model.K() @ (X1 / X1[2])
    assert abs(u1 @ F @ u0) < 1e-9
    P2 = fs.getNode("P2").mat()
    baseline = np.linalg.norm(T)
    assert P2[0, 3] == pytest.approx(-P2[0, 0] * baseline, rel=1e-12)


def test_round_trip_is_exact_for_every_opencv_distortion_set(tmp_path, make, rng):
    for terms in [
        ("k1", "k2", "p1", "p2"),
        ("k1", "k2", "p1", "p2", "k3"),
        ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
        ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4"),
    ]:
        cal = make.calibration([make.pinhole(rng, terms), make.pinhole(rng, terms)], rng)
        write_opencv(cal, tmp_path / "c.yml")
        back = read_opencv(tmp_path / "c.yml")
        for name in ("cam0", "cam1"):
            a, b = cal.cameras[name].model, back.cameras[name].model
            assert b.distortion_names == terms
            assert a.params.tobytes() == b.params.tobytes()
        # The pose goes through OpenCV's inverse direction (T_c2_c1): exact up to one rounding.
        d = back.cameras["cam1"].T_rig_cam - cal.cameras["cam1"].T_rig_cam
        assert np.array_equal(d[:3, :3], np.zeros((3, 3)))
        assert np.max(np.abs(d[:3, 3])) <= 4 * np.finfo(float).eps * 0.1


def test_fisheye_mono_and_pair(tmp_path, make, rng):
    cal = make.calibration([make.kannala_brandt(rng), make.kannala_brandt(rng)], rng, baseline=0.12)
    write_opencv(cal, tmp_path / "fish.yml")
    fs = _fs(tmp_path / "fish.yml")
    assert int(fs.getNode("fisheye_model").real()) == 1
    m0, m1 = cal.cameras["cam0"].model, cal.cameras["cam1"].model
    assert fs.getNode("D1").mat().ravel().tobytes() == m0.dist_coeffs().tobytes()
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat()
    ref = cv2.fisheye.stereoRectify(
        m0.K(),
        m0.dist_coeffs().reshape(4, 1),
        m1.K(),
        m1.dist_coeffs().reshape(4, 1),
        (1024, 1024),
        R,
        T,
        flags=cv2.fisheye.CALIB_ZERO_DISPARITY,
        balance=0.0,
        fov_scale=1.0,
    )
    assert fs.getNode("P2").mat().tobytes() == ref[3].tobytes()
    back = read_opencv(tmp_path / "fish.yml")
    assert type(back.cameras["cam1"].model).__name__ == "KannalaBrandt"
    assert back.cameras["cam1"].model.params.tobytes() == m1.params.tobytes()
    # cv2.fisheye projects with what we wrote exactly as our model does.
    p = np.array([[0.3, -0.2, 0.5], [-1.0, 0.4, 0.2]])
    q_cv, _ = cv2.fisheye.projectPoints(
        p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), fs.getNode("M2").mat(), fs.getNode("D2").mat().reshape(4, 1)
    )
    assert np.max(np.abs(q_cv.reshape(-1, 2) - m1.project(p))) < 1e-9


def test_reads_files_that_cv2_filestorage_wrote(tmp_path):
    K = np.array(
        [[535.915733961632, 0.0, 342.28315473308373], [0.0, 535.915733961632, 235.57082909788173], [0.0, 0.0, 1.0]]
    )
    D = np.array(
        [[-0.26637260909660682], [-0.038588898922304653], [0.0017831947042852964], [-0.00028122100441115472], [1e17]]
    )
    fs = cv2.FileStorage(str(tmp_path / "cv.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.write("avg_reprojection_error", 0.39259098975581364)
    fs.release()
    text = (tmp_path / "cv.yml").read_text()
    assert "1e+17" in text  # an OpenCV spelling that YAML 1.1 would take for text
    for header in (text.splitlines()[0], "%YAML:1.0"):  # what OpenCV 5 writes, and OpenCV 3/4
        (tmp_path / "h.yml").write_text(header + "\n" + text.split("\n", 1)[1])
        cam = read_opencv(tmp_path / "h.yml").cameras["cam0"]
        assert cam.model.K().tobytes() == K.tobytes()
        assert cam.model.dist_coeffs().tobytes() == D.ravel().tobytes()
        assert cam.rms_px == 0.39259098975581364


def test_reads_the_reference_calibration_opencv_ships(shared_data):
    cal = read_opencv(shared_data / "opencv_stereo_chessboard_9x6" / "left_intrinsics.yml")
    cam = cal.cameras["cam0"]
    # OpenCV samples/data/left_intrinsics.yml, as published.
    assert cam.model.params_dict() == {
        "fx": 5.3591573396163199e02,
        "fy": 5.3591573396163199e02,
        "cx": 3.4228315473308373e02,
        "cy": 2.3557082909788173e02,
        "k1": -2.6637260909660682e-01,
        "k2": -3.8588898922304653e-02,
        "p1": 1.7831947042852964e-03,
        "p2": -2.8122100441115472e-04,
        "k3": 2.3839153080878486e-01,
    }
    assert cam.model.image_size == (640, 480)
    assert cal.residuals.views == 13 and cal.residuals.rms_px == 3.9259098975581364e-01


def test_stereo_intrinsics_and_extrinsics_files_are_merged(tmp_path, shared_data):
    src = shared_data / "opencv_stereo_chessboard_9x6" / "intrinsics.yml"
    with pytest.raises(FileFormatError, match=r"intrinsics\.yml: R: missing; a stereo pair needs .*extrinsics\.yml"):
        read_opencv(src, image_size=(640, 480))
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    T = np.array([[-0.0998], [0.0012], [-0.0004]])
    fs = cv2.FileStorage(str(tmp_path / "extrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("R", R)
    fs.write("T", T)
    fs.release()
    cal = read_opencv([src, tmp_path / "extrinsics.yml"], image_size=(640, 480))
    assert cal.cameras["cam0"].model.param("k1") == 2.9589439552724328e-01
    assert cal.cameras["cam1"].model.param("cx") == 3.3455744527912015e02
    T_c1_c0 = invert_T(cal.cameras["cam1"].T_rig_cam)
    assert np.max(np.abs(T_c1_c0[:3, :3] - R)) < 1e-15 and np.max(np.abs(T_c1_c0[:3, 3] - T.ravel())) < 1e-16
    assert cal.baseline_m == pytest.approx(float(np.linalg.norm(T)), rel=1e-14)


def test_one_camera_of_a_rig_and_too_many_cameras(make, rng):
    cal = make.calibration([make.pinhole(rng) for _ in range(3)], rng)
    # three or more cameras take the N-camera layout (tests/calib/io/test_opencv_xml.py)
    assert "camera_count: 3" in opencv_text(cal)[0]
    text, report = opencv_text(cal, ["cam2"])
    assert "camera_matrix" in text and "M1" not in text and report.held[0].camera == "cam2"
    with pytest.raises(InputError, match=r"--camera cam9: no such camera"):
        opencv_text(cal, ["cam9"])


def test_a_model_opencv_cannot_hold_is_refused_unless_approximate(tmp_path, make, rng):
    tsai = TsaiModel.example()
    cal = make.calibration([tsai], rng)
    with pytest.raises(LossyConversionError, match=r"cam0: OpenCV cannot hold this tsai camera exactly.*--approximate"):
        write_opencv(cal, tmp_path / "t.yml")
    assert not (tmp_path / "t.yml").exists()
    report = write_opencv(cal, tmp_path / "t.yml", approximate=True)
    fit = report.held[0].refit
    # Tsai's radial model is the inverse of a polynomial; OpenCV's terms come within a hundredth of a pixel.
    assert fit is not None and 0 < fit.max_px <= 0.01 and fit.rms_px < fit.max_px
    back = read_opencv(tmp_path / "t.yml").cameras["cam0"].model
    assert back.distortion_names == report.held[0].kind.terms
    w, h = tsai.image_size
    q = np.random.default_rng(5).uniform([0, 0], [w - 1, h - 1], size=(500, 2))
    _, d = tsai.unproject(q)
    assert np.max(np.linalg.norm(back.project(d) - q, axis=1)) <= 2 * fit.max_px


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 2\n   dt: d\n"
            "   data: [1., 0., 0., 1., 0., 0.]\n",
            r"camera_matrix: expected 3x3, got 3x2",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [1., 0., 0., 1., 0., 0.]\n",
            r"camera_matrix\.data: 3x3 needs 9 numbers, got 6",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [500., 0., .Nan, 0., 500., 240., 0., 0., 1.]\n",
            r"camera_matrix\.data\[2\]: expected a finite number, got nan",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [500., 0., abc, 0., 500., 240., 0., 0., 1.]\n",
            r"camera_matrix\.data\[2\]: expected a number, got text 'abc'",
        ),
        (
            "image_width: 640\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [500., 0., 320., 0., 500., 240., 0., 0., 1.]\n",
            r"image_height: missing",
        ),
        ("image_width: 640\nimage_height: 480\n", r"camera_matrix: missing \(nor M1/M2"),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [500., 3., 320., 0., 500., 240., 0., 0., 1.]\n",
            r"camera_matrix, distortion_coefficients: .*no skew",
        ),
        ("a: &x [1, 2]\nb: *x\n", r"line 3: a: YAML anchors and aliases"),
    ],
)
def test_malformed_files_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.yml"
    path.write_text("%YAML:1.0\n---\n" + text)
    with pytest.raises(FileFormatError, match=r"bad\.yml: .*" + message):
        read_opencv(path)
