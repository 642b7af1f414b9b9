"""COLMAP cameras.txt / cameras.bin: pycolmap reads ours and projects like our models, half a pixel apart."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.colmap import PIXEL_SHIFT, colmap_text, read_colmap, write_colmap
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.models.double_sphere import DoubleSphere

pycolmap = pytest.importorskip("pycolmap")

FIXTURES = Path(__file__).parent / "fixtures"


def _pycolmap_cameras(path: Path, tmp_path: Path) -> dict:
    """The cameras pycolmap reads from ``path`` (a sparse model folder needs images and points files)."""
    model = tmp_path / f"model_{path.suffix[1:]}"
    model.mkdir()
    shutil.copy(path, model / f"cameras{path.suffix}")
    if path.suffix == ".bin":
        (model / "images.bin").write_bytes(b"\0" * 8)
        (model / "points3D.bin").write_bytes(b"\0" * 8)
    else:
        (model / "images.txt").write_text("")
        (model / "points3D.txt").write_text("")
    rec = pycolmap.Reconstruction()
    rec.read(str(model))
    return dict(rec.cameras)


def _points_in_view(model, rng, n=1000):
    """``n`` points whose pixels lie inside the image, in front of the camera (z > 0: COLMAP
    projects no others, a fisheye's rays beyond 90° included), metres."""
    w, h = model.image_size
    q = np.stack([rng.uniform(0, w - 1, 4 * n), rng.uniform(0, h - 1, 4 * n)], axis=1)
    _, d = model.unproject(q)
    d = d[np.all(np.isfinite(d), axis=1) & (d[:, 2] > 0.05)][:n]
    assert d.shape == (n, 3)
    return d * rng.uniform(0.5, 5.0, (n, 1))


def _rig(make, rng):
    """A pinhole with k3 (FULL_OPENCV), one without (OPENCV), one without distortion (PINHOLE), a fisheye."""
    return make.calibration(
        [
            make.pinhole(rng),
            make.pinhole(rng, ("k1", "k2", "p1", "p2")),
            make.pinhole(rng, ()),
            make.kannala_brandt(rng),
        ],
        rng,
    )


@pytest.mark.parametrize("suffix", [".txt", ".bin"])
def test_pycolmap_projects_1000_points_within_1e9_px_of_our_models(tmp_path, make, rng, suffix):
    cal = _rig(make, rng)
    path = tmp_path / f"cameras{suffix}"
    report = write_colmap(cal, path)
    assert [h.kind.name for h in report.held] == ["FULL_OPENCV", "OPENCV", "PINHOLE", "OPENCV_FISHEYE"]
    assert all(h.refit is None for h in report.held)
    cams = _pycolmap_cameras(path, tmp_path)
    assert sorted(cams) == [1, 2, 3, 4]
    worst = 0.0
    for cid, name in enumerate(cal.cameras, start=1):
        ours = cal.cameras[name].model
        theirs = cams[cid]
        assert (theirs.width, theirs.height) == ours.image_size
        # COLMAP's principal point is ours + 0.5 (its pixel origin is the top-left corner)
        assert theirs.principal_point_x == ours.param("cx") + 0.5
        assert theirs.principal_point_y == ours.param("cy") + 0.5
        p = _points_in_view(ours, rng)
        diff = theirs.img_from_cam(p) - (ours.project(p) + PIXEL_SHIFT)
        assert np.all(np.isfinite(diff)), name
        worst = max(worst, float(np.abs(diff).max()))
    assert worst < 1e-9


def test_half_pixel_shift_is_colmaps_convention(tmp_path, make, rng):
    # The optical axis lands on cx in rigcal's pixels and on cx + 0.5 in COLMAP's.
    cal = make.calibration([make.pinhole(rng, ())], rng)
    write_colmap(cal, tmp_path / "cameras.txt")
    cam = _pycolmap_cameras(tmp_path / "cameras.txt", tmp_path)[1]
    m = cal.cameras["cam0"].model
    axis = cam.img_from_cam(np.array([[0.0, 0.0, 1.0]]))[0]
    assert axis.tolist() == [m.param("cx") + 0.5, m.param("cy") + 0.5]
    assert m.project(np.array([[0.0, 0.0, 1.0]]))[0].tolist() == [m.param("cx"), m.param("cy")]


def test_text_layout_follows_colmaps_documentation(tmp_path, make, rng):
    cal = _rig(make, rng)
    text, _ = colmap_text(cal)
    doc = (FIXTURES / "colmap_doc_cameras.txt").read_text().splitlines()
    lines = text.splitlines()
    assert lines[:2] == doc[:2]
    assert lines[2] == "# Number of cameras: 4"
    assert lines[3] == '# Camera names: ["cam0", "cam1", "cam2", "cam3"]'
    first = lines[4].split()
    assert first[:4] == ["1", "FULL_OPENCV", "640", "480"] and len(first) == 4 + 12
    assert lines[7].split()[:4] == ["4", "OPENCV_FISHEYE", "1024", "1024"]


@pytest.mark.parametrize("suffix", [".txt", ".bin"])
def test_round_trip_through_our_reader(tmp_path, make, rng, suffix):
    cal = _rig(make, rng)
    write_colmap(cal, tmp_path / f"cameras{suffix}")
    back = read_colmap(tmp_path / f"cameras{suffix}")
    names = list(cal.cameras) if suffix == ".txt" else ["camera1", "camera2", "camera3", "camera4"]
    assert list(back.cameras) == names
    for a, b in zip(cal.cameras.values(), back.cameras.values()):
        assert type(a.model) is type(b.model)
        values = a.model.params_dict()
        got = b.model.params_dict()
        # k3 = 0 terms absent from OPENCV are dropped; every other value is the same number
        for k, v in got.items():
            assert abs(v - values.get(k, 0.0)) <= (1e-13 if k in ("cx", "cy") else 0.0), k


def test_reads_the_documentation_example_with_pycolmap_and_ourselves(tmp_path):
    cal = read_colmap(FIXTURES / "colmap_doc_cameras.txt")
    assert list(cal.cameras) == ["camera1", "camera2", "camera3"]
    m3 = cal.cameras["camera3"].model
    assert m3.params_dict() == {"fx": 2559.69, "fy": 2559.69, "cx": 1535.5, "cy": 1151.5, "k1": -0.0218531}
    cams = _pycolmap_cameras(FIXTURES / "colmap_doc_cameras.txt", tmp_path)
    rng = np.random.default_rng(3)
    for cid, c in enumerate(cal.cameras.values(), start=1):
        m = c.model
        p = _points_in_view(m, rng, 200)
        diff = cams[cid].img_from_cam(p) - (m.project(p) + 0.5)
        assert np.all(np.isfinite(diff)) and np.abs(diff).max() < 1e-9


def test_a_camera_colmap_cannot_hold_is_refused_then_approximated(tmp_path, rng):
    ds = DoubleSphere.example()
    cal = Calibration("mono", {"fish": CameraResult(ds)}, Residuals(0.3, 1, 1))
    with pytest.raises(LossyConversionError, match="COLMAP cannot hold this double-sphere camera exactly"):
        write_colmap(cal, tmp_path / "cameras.txt")
    assert not (tmp_path / "cameras.txt").exists()
    report = write_colmap(cal, tmp_path / "cameras.txt", approximate=True)
    assert report.held[0].kind.name == "OPENCV_FISHEYE" and report.held[0].refit.max_px < 1.0


def test_malformed_files_name_the_line(tmp_path):
    bad = tmp_path / "cameras.txt"
    bad.write_text("1 PINHOLE 640 480 500 500 320\n")
    with pytest.raises(FileFormatError, match="line 1: PINHOLE takes 4 parameters, got 3"):
        read_colmap(bad)
    bad.write_text("1" * 5000 + " PINHOLE 640 480 500 500 320 240\n")
    with pytest.raises(FileFormatError, match="line 1: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS"):
        read_colmap(bad)
    bad.write_text("1 FOV 640 480 500 500 320 240 0.9\n")
    with pytest.raises(FileFormatError, match="line 1: COLMAP model 'FOV'"):
        read_colmap(bad)
    bad.write_text("1 PINHOLE 640 480 500 500 320 240\n1 PINHOLE 640 480 500 500 320 240\n")
    with pytest.raises(FileFormatError, match="camera id 1 is given twice"):
        read_colmap(bad)
    binary = tmp_path / "cameras.bin"
    write_colmap(read_colmap(FIXTURES / "colmap_doc_cameras.txt"), binary)
    binary.write_bytes(binary.read_bytes()[:-3])
    with pytest.raises(FileFormatError):
        read_colmap(binary)
