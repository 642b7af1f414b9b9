"""``rigcal calibrate FOLDER --model pinhole`` on a 200° fisheye the simulator rendered: the input is
fine, the model is wrong, so the run writes its calibration marked failed and exits 1 (never an
input error, exit 2), with a fit check that says the model does not fit the lens and what to use
instead (``--model auto`` or a wide model).

Two detections of the same six-view scene: the detector's (whole boards only, as the chessboard
detector finds them) and the simulator's exact corners with 0.05 px noise, which also keep the
boards' parts past 90° off the axis. On the latter Zhang's closed form finds no positive focal
length with the principal point free; the pinhole start then fixes it at the image centre
(``calib/init.py``) and the bundle's fit is what the verdict judges.
"""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError
from rigcal.calib.init import _intrinsics_with_centre_fixed, _v_rows
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.rig_from_boards import planar_homographies
from rigcal.testing.cli import run_json
from rigcal.testing.wide_sessions import WIDE_TARGET, wide_corner_views, write_wide_images

#: the scene whose exact corners give Zhang's closed form no positive focal length (found by a
#: scan over the simulator's 200° scenes: 6 views, seed 4)
KIND, VIEWS, SEED = "kannala-brandt", 6, 4


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("fisheye-200")
    write_wide_images(d, KIND, VIEWS, seed=SEED, fov_deg=200.0)
    return d


def check(s: dict, name: str, camera: str = "cam0") -> dict:
    return next(c for c in s["verdict"]["checks"] if c["name"] == name and c["camera"] == camera)


def assert_model_named_wrong(rc: int, s: dict, out) -> None:
    assert rc == 1 and s["ok"] is False
    assert s["verdict"]["status"] == "fail" and s["verdict"]["line"].startswith("NOT TRUSTWORTHY: fit[cam0]")
    fit = check(s, "fit")
    assert not fit["pass"] and fit["value"] > 5 * fit["limit"], fit  # far beyond the noise
    assert "does not fit the lens" in fit["action"]
    assert "--model auto" in fit["action"] and "fisheye" in fit["action"]
    cal = read_calibration(out)  # written, marked failed
    assert cal.verdict is not None and not cal.verdict.passed
    assert cal.cameras["cam0"].model.name == "pinhole-opencv"


def test_a_pinhole_on_the_rendered_fisheye_frames_is_written_marked_failed(folder, tmp_path):
    out = tmp_path / "pinhole.yaml"
    rc, s = run_json(["calibrate", str(folder), "--target", WIDE_TARGET, "--model", "pinhole", "--out", str(out)])
    assert_model_named_wrong(rc, s, out)


def test_a_pinhole_that_zhangs_closed_form_cannot_start_is_written_marked_failed(folder, tmp_path, monkeypatch):
    import rigcal.app.services.calibrate as service

    _, exact, sizes = wide_corner_views(KIND, VIEWS, seed=SEED, fov_deg=200.0, noise_px=0.05)
    dets = [d for d in exact["cam0"].values() if len(d.ids) >= 6]
    H = planar_homographies(dets).H
    # the closed form with the centre free gives no positive focal length on these views
    w, h = sizes["cam0"]
    s_ = 2.0 / (w + h)
    N = np.array([[s_, 0, -s_ * (w - 1) / 2], [0, s_, -s_ * (h - 1) / 2], [0, 0, 1.0]])
    Hn = N @ H
    Hn /= np.linalg.norm(Hn[:, :, :2], axis=(1, 2))[:, None, None]
    b = np.linalg.svd(_v_rows(Hn))[2][-1]
    b = -b if b[0] < 0 else b
    assert b[1] <= 0 or b[4] - b[2] ** 2 / b[0] - b[3] ** 2 / b[1] <= 0
    monkeypatch.setattr(service, "detect_views", lambda *a, **k: (exact, sizes))
    out = tmp_path / "pinhole-exact.yaml"
    rc, s = run_json(["calibrate", str(folder), "--target", WIDE_TARGET, "--model", "pinhole", "--out", str(out)])
    assert_model_named_wrong(rc, s, out)


def test_no_focal_length_from_any_view_is_still_an_input_error():
    # every view's constraints asking for a negative 1/f²: nothing to start from
    V = np.zeros((4, 5))
    V[:, 0] = V[:, 1] = 1.0
    V[:, 4] = 1.0
    with pytest.raises(DegenerateInputError, match="--model auto"):
        _intrinsics_with_centre_fixed(V)


def _normalised_rows(H: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    s = 2.0 / (w + h)
    N = np.array([[s, 0, -s * (w - 1) / 2], [0, s, -s * (h - 1) / 2], [0, 0, 1.0]])
    Hn = N @ H
    Hn /= np.linalg.norm(Hn[:, :, :2], axis=(1, 2))[:, None, None]
    return _v_rows(Hn), N


def test_the_centre_fixed_start_recovers_a_centred_pinholes_focal_lengths():
    """Homographies of a pinhole whose principal point is the image centre: the centre-fixed form
    gives its fx and fy exactly; with every other view replaced by a fisheye-like one whose rows
    ask for a negative 1/f², the median of the views' own focal lengths still lands on the truth."""
    from rigcal.calib.geometry import T_from_rvec_tvec

    size = (640, 480)
    K = np.array([[500.0, 0, 319.5], [0, 480.0, 239.5], [0, 0, 1]])
    rng = np.random.default_rng(0)
    H = []
    for _ in range(6):
        T = T_from_rvec_tvec(np.radians(rng.uniform(-40, 40, 3)) * [1, 1, 0.3], [-0.1, -0.08, 0.6])
        H.append(K @ T[:3, [0, 1, 3]])
    V, N = _normalised_rows(np.array(H), size)
    Kn = _intrinsics_with_centre_fixed(V)
    np.testing.assert_allclose(np.linalg.solve(N, Kn), K, rtol=1e-9, atol=1e-9)
    # 5 of 9 views asking for a negative 1/f² (the least squares then fails); the 4 good ones, f = fx = fy
    K2 = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    V2, N2 = _normalised_rows(np.array([K2 @ np.linalg.solve(K, h) for h in H[:4]]), size)
    bad = np.tile(np.array([[1.0, 1.0, 0, 0, 50.0], [0.5, -0.5, 0, 0, 0.0]]), (5, 1))
    rows = np.concatenate([V2, bad])
    assert not np.all(np.linalg.lstsq(rows[:, :2], -rows[:, 4], rcond=None)[0] > 0)
    K_start = np.linalg.solve(N2, _intrinsics_with_centre_fixed(rows))
    assert K_start[0, 0] == pytest.approx(500.0, rel=1e-6) and K_start[1, 1] == pytest.approx(500.0, rel=1e-6)
