"""cv2.omnidir FileStorage: what we write is what cv2.FileStorage and cv2.omnidir.projectPoints read."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.formats import detect_format, read_any
from rigcal.calib.io.opencv_omnidir import read_opencv_omnidir, write_opencv_omnidir
from rigcal.calib.io.opencv_yaml import read_opencv
from rigcal.calib.io.refit import pixel_grid
from rigcal.calib.models.double_sphere import DoubleSphere
from rigcal.calib.models.omnidir import Omnidir
from rigcal.calib.models.pinhole import PinholeOpenCV


def _skewed() -> Omnidir:
    m = Omnidir.example()
    return Omnidir.from_values(m.image_size, m.params_dict() | {"s": 0.37})


def _rays(model, columns: int = 30) -> np.ndarray:
    """Unit rays (N, 3) through a pixel grid that covers the model's whole image (corners included)."""
    _, d = model.unproject(pixel_grid(model.image_size, columns, offset=0.5))
    return d[np.all(np.isfinite(d), axis=1)]


def _cv2_projection(path, rays: np.ndarray) -> np.ndarray:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K, D, xi = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat(), fs.getNode("xi").real()
    assert K.shape == (3, 3) and D.shape == (1, 4)
    q, _ = cv2.omnidir.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, xi, D)
    return q.reshape(-1, 2)


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_cv2_reads_k_d_xi_and_projects_as_we_do(tmp_path, make, rng, suffix):
    model = _skewed()
    path = tmp_path / f"omni{suffix}"
    report = write_opencv_omnidir(make.calibration([model], rng), path)
    rays = _rays(model)
    assert rays.shape[0] > 800
    assert np.max(np.abs(_cv2_projection(path, rays) - model.project(rays))) <= 1e-6
    s = report.summary()["cameras"]["cam0"]
    assert (s["conversion"], s["max_px"], s["kind"]) == ("lossless", 0.0, "omnidir")
    back = read_opencv_omnidir(path)
    assert back.cameras["cam0"].model.params.tobytes() == model.params.tobytes()
    assert back.cameras["cam0"].model.param_names == model.param_names
    assert detect_format(path) == "opencv-omnidir"


def test_a_file_with_k_d_and_a_1x1_xi_as_calibrate_returns_them_is_read(tmp_path):
    m = Omnidir.example()
    fs = cv2.FileStorage(str(tmp_path / "cv2.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1024)
    fs.write("image_height", 1024)
    fs.write("K", m.K())
    fs.write("D", m.dist_coeffs().reshape(1, 4))
    fs.write("xi", np.array([[m.xi()]]))
    fs.release()
    cal, fmt = read_any(tmp_path / "cv2.yml")
    assert fmt == "opencv-omnidir" and cal.cameras["cam0"].model.params.tobytes() == m.params.tobytes()
    with pytest.raises(FileFormatError, match=r"xi: a cv2\.omnidir camera .* --from opencv-omnidir"):
        read_opencv(tmp_path / "cv2.yml")


def test_a_pinhole_with_k1_k2_p1_p2_is_held_exactly_as_xi_zero(tmp_path, make, rng):
    pin = make.pinhole(rng, ("k1", "k2", "p1", "p2"))
    write_opencv_omnidir(make.calibration([pin], rng), tmp_path / "pin.yml")
    rays = _rays(pin)
    assert np.max(np.abs(_cv2_projection(tmp_path / "pin.yml", rays) - pin.project(rays))) <= 1e-6
    assert read_opencv_omnidir(tmp_path / "pin.yml").cameras["cam0"].model.xi() == 0.0


def test_other_models_are_refused_or_refitted_with_the_loss_stated(tmp_path, make, rng):
    ds = DoubleSphere.example()
    cal = make.calibration([ds], rng)
    with pytest.raises(LossyConversionError, match=r"cv2\.omnidir cannot hold this double-sphere .*basalt \(ds\)"):
        write_opencv_omnidir(cal, tmp_path / "ds.yml")
    report = write_opencv_omnidir(cal, tmp_path / "ds.yml", approximate=True)
    s = report.summary()["cameras"]["cam0"]
    assert s["conversion"] == "lossy" and 0 < s["max_px"] < 5.0
    # the stated loss bounds the loss measured again on rays of a grid the refit did not use (it is
    # largest at the image corners, which that grid does not reach); measured: 0.14 px stated, 0.039 px here
    fitted = read_opencv_omnidir(tmp_path / "ds.yml").cameras["cam0"].model
    _, d = ds.unproject(pixel_grid(ds.image_size, 23, offset=0.25))
    ok = np.all(np.isfinite(d), axis=1)
    err = np.linalg.norm(fitted.project(d[ok]) - ds.project(d[ok]), axis=1)
    assert 0.01 < np.max(err) <= s["max_px"]
    k3 = PinholeOpenCV.from_values((640, 480), dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, k1=-0.2, k2=0.05,
                                                    p1=0.0, p2=0.0, k3=0.01))
    with pytest.raises(LossyConversionError, match=r"cv2\.omnidir cannot hold this pinhole-opencv"):
        write_opencv_omnidir(make.calibration([k3], rng), tmp_path / "k3.yml")


def test_malformed_files_name_the_key(tmp_path):
    (tmp_path / "bad.yml").write_text("%YAML:1.0\n---\nimage_width: 1024\nimage_height: 1024\n"
                                      "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                                      "   data: [800., 0., 512., 0., 800., 512., 0., 0., 1.]\n"
                                      "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
                                      "   data: [0., 0., 0., 0., 0.]\nxi: 1.1\n")
    with pytest.raises(FileFormatError, match=r"bad\.yml: distortion_coefficients: expected 1x4 or 4x1, got 1x5"):
        read_opencv_omnidir(tmp_path / "bad.yml")
