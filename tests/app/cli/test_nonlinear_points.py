"""``rigcal calibrate --method nonlinear`` (Jain, Kasturi & Schunck 1995, §10.4) through ``main``:
calibration.yaml holds the method's own model (``jks-nonlinear``) and σ; ``--start tsai`` and
``--start initial-conditions`` on a simulated session, a synthetic point file and OpenCV's
calib1.dat; ``rigcal export`` of that model states its loss, which OpenCV itself measures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.points import read_calib1_reference
from rigcal.calib.io.refit import pixel_grid
from rigcal.calib.models.jks_nonlinear import JKSNonlinear
from rigcal.testing.report_sessions import shared_session


def run_json(capsys, *argv: str) -> tuple[int, dict]:
    status = main([*map(str, argv), "--json"])
    return status, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def calib1(shared_data) -> Path:
    return shared_data / "opencv_testdata_calib1_points" / "calib1.dat"


@pytest.fixture(scope="module")
def calib1_tsai_start(calib1, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("calib1") / "calibration.yaml"
    status = main(["calibrate", "--method", "nonlinear", "--points", str(calib1), "--out", str(out), "--json"])
    # calib1's 7 views do not support κ2, κ3 (the verdict's identifiability check): exit 1, written
    assert status == 1 and out.is_file()
    return out, read_calib1_reference(calib1)


def test_calibration_yaml_holds_the_methods_model_and_sigma(calib1_tsai_start):
    out, ref = calib1_tsai_start
    cal = read_calibration(out)
    cam = cal.cameras["cam0"]
    assert isinstance(cam.model, JKSNonlinear) and cal.extra["start"] == "tsai"
    assert set(cam.sigma) == {"f", "xp", "yp", "kappa1", "kappa2", "kappa3", "sx"}
    K = cam.model.K()
    for k, v in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        assert abs(v - ref[k]) < 3.0 * ref["sigma"][k], (k, v, ref[k])  # Bouguet's values and σ
    # σ of the camera constant (pixel units: f = fy) is of the order of Bouguet's σ of fy (8.8 px)
    assert 0.25 * ref["sigma"]["fy"] < cam.sigma["f"] < 2.0 * ref["sigma"]["fy"]
    checks = {c.label: c for c in cal.verdict.checks}
    assert checks["fit[cam0]"].passed and not checks["identifiability[cam0]"].passed
    assert "kappa3" in checks["identifiability[cam0]"].action


def _opencv_difference(exported: Path, model: JKSNonlinear) -> float:
    """The largest distance (px) between OpenCV's projection with the exported K, D and the pixels
    of the §10.4 model, over the rays of the refit's two grids."""
    fs = cv2.FileStorage(str(exported), cv2.FILE_STORAGE_READ)
    K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    q = np.concatenate([pixel_grid(model.image_size), pixel_grid(model.image_size, offset=0.5)])
    _, d = model.unproject(q)
    ok = np.all(np.isfinite(d), axis=1)
    proj, _ = cv2.projectPoints(d[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    return float(np.max(np.linalg.norm(proj.reshape(-1, 2) - q[ok], axis=1)))


def test_export_states_the_loss_that_opencv_measures(calib1_tsai_start, capsys, tmp_path):
    out, _ = calib1_tsai_start
    model = read_calibration(out).cameras["cam0"].model
    status, s = run_json(capsys, "export", out, "--format", "opencv")
    assert status == 2 and "cannot hold this jks-nonlinear camera exactly" in s["error"]
    exported = tmp_path / "c.yml"
    status, s = run_json(capsys, "export", out, "--format", "opencv", "--approximate", "--out", exported)
    cam = s["cameras"]["cam0"]
    assert cam["conversion"] == "lossy" and cam["exact"] is False
    measured = _opencv_difference(exported, model)
    assert abs(cam["max_px"] - measured) < 1e-6 * max(1.0, measured)
    # more than the detector's noise apart: written, marked failed, exit 1
    assert measured > 0.1 and status == 1 and s["ok"] is False and exported.is_file()
    check = s["verdict"]["checks"][0]
    assert (check["name"], check["camera"], check["value"], check["limit"]) == \
        ("conversion_loss", "cam0", cam["max_px"], 0.1)
    # the printout says it too; a tolerance that admits the loss passes
    tolerance = f"{np.ceil(measured * 10) / 10:g}"
    assert main(["export", str(out), "--format", "opencv", "--approximate", tolerance, "--out", str(exported)]) == 0
    text = capsys.readouterr().out
    assert f"largest difference {measured:.4f} px" in text and "lossy" in text
    assert "conversion: TRUSTWORTHY" in text and "the calibration itself is marked NOT TRUSTWORTHY" in text


def test_the_texts_initial_conditions_on_calib1_do_not_reach_the_optimum(calib1, calib1_tsai_start, capsys,
                                                                          tmp_path):
    """The text's initial conditions hold when the camera looks straight at the target with its
    axes parallel to the target's (§10.4); calib1's views are tilted by up to 38° and turned by up to
    95° about the optical axis, so from them (with f = 800 px, Bouguet's fc is 810 and 807 px) the
    regression runs to a camera infinitely far away (f → 10¹⁰): the fit check fails it."""
    out, _ = calib1_tsai_start
    status, s = run_json(capsys, "calibrate", "--method", "nonlinear", "--points", calib1, "--start",
                         "initial-conditions", "--focal-length", "800", "--out", tmp_path / "ic.yaml")
    assert status == 1 and s["ok"] is False
    fit = {c["name"]: c for c in s["verdict"]["checks"]}["fit"]
    tsai_rms = read_calibration(out).residuals.rms_px
    assert not fit["pass"] and fit["value"] > 100 * tsai_rms
    assert read_calibration(tmp_path / "ic.yaml").extra["start"] == "initial-conditions"


def test_initial_conditions_need_the_focal_length(calib1, capsys, tmp_path):
    status, s = run_json(capsys, "calibrate", "--method", "nonlinear", "--points", calib1, "--start",
                         "initial-conditions", "--out", tmp_path / "x.yaml")
    assert status == 2 and "--focal-length" in s["error"] and not (tmp_path / "x.yaml").exists()
    status, s = run_json(capsys, "calibrate", "--method", "tsai", "--points", calib1, "--start",
                         "initial-conditions", "--focal-length", "800", "--out", tmp_path / "y.yaml")
    assert status == 2 and "goes with --method nonlinear" in s["error"]


def _write_csv(path: Path) -> JKSNonlinear:
    """A point file (x,y,z,u,v,view; metres, pixels) of four views of a 11 x 8 grid, tilted 10–22°
    with the grid's axes near the camera's, seen by a §10.4 camera in pixel units, 0.1 px noise."""
    from rigcal.calib.geometry import make_T, rotation_from_rvec

    model = JKSNonlinear((640, 480), np.array([800.0, 0.6, -0.4, 3.0e-7, -2.0e-13, 1.0e-19, 1.004]))
    gx, gy = np.meshgrid(np.arange(11) * 0.02, np.arange(8) * 0.02)
    p = np.stack([gx.ravel() - 0.1, gy.ravel() - 0.07, np.zeros(gx.size)], axis=1)
    rng = np.random.default_rng(5)
    rows = ["x,y,z,u,v,view"]
    for i, (rv, t) in enumerate((([0.3, -0.1, 0.03], [0.01, 0.0, 0.45]), ([-0.25, 0.28, -0.04], [-0.02, 0.01, 0.5]),
                                 ([0.1, 0.32, 0.02], [0.0, -0.015, 0.42]), ([-0.3, -0.2, 0.05], [0.015, 0.01, 0.48]))):
        T = make_T(rotation_from_rvec(rv), np.array(t))
        q = model.project(p @ T[:3, :3].T + T[:3, 3]) + rng.normal(0.0, 0.1, (len(p), 2))
        rows += [",".join(repr(float(x)) for x in (*row, *uv)) + f",{i}" for row, uv in zip(p, q)]
    path.write_text("\n".join(rows) + "\n")
    return model


def _params_and_sigma(path: Path) -> tuple[JKSNonlinear, dict[str, float]]:
    cam = read_calibration(path).cameras["cam0"]
    return cam.model, cam.sigma


def test_both_starts_reach_the_same_optimum_on_a_point_file(capsys, tmp_path):
    truth = _write_csv(tmp_path / "points.csv")
    verdicts = []
    for start in ("tsai", "initial-conditions"):
        status, s = run_json(capsys, "calibrate", "--method", "nonlinear", "--points", tmp_path / "points.csv",
                             "--image-size", "640x480", "--start", start, "--focal-length", "700",
                             "--out", tmp_path / f"{start}.yaml")
        verdicts.append((status, s["verdict"]["line"]))
    # the same optimum, the same verdict (the grid covers only the middle of the image: κ3 unsupported)
    assert verdicts[0] == verdicts[1] and verdicts[0][0] == 1 and "kappa3" in verdicts[0][1]
    a, sa = _params_and_sigma(tmp_path / "tsai.yaml")
    b, _ = _params_and_sigma(tmp_path / "initial-conditions.yaml")
    for name, sigma in sa.items():
        assert abs(a.param(name) - b.param(name)) < 1e-4 * sigma, name
        assert abs(a.param(name) - truth.param(name)) < 4.0 * sigma, name  # and both are the truth


def test_both_starts_reach_the_same_optimum_on_a_simulated_session(capsys, tmp_path):
    """The shared captured session (8 turntable poses, the board's axes near the camera's): the text's
    initial conditions from f = 0.9 × the true focal length reach Tsai's optimum."""
    shared = shared_session(poses=8)
    fy = shared["world"].truth_dict()["cameras"]["cam0"]["intrinsics"]["fy"]
    verdicts = []
    for start in ("tsai", "initial-conditions"):
        status = main(["calibrate", str(shared["session"]), "--method", "nonlinear", "--start", start,
                       "--focal-length", f"{0.9 * fy:.1f}", "--out", str(tmp_path / f"{start}.yaml"),
                       "--recording", str(tmp_path / f"{start}.rrd"), "--json"])
        verdicts.append((status, json.loads(capsys.readouterr().out.strip().splitlines()[-1])["verdict"]["line"]))
    # the same optimum, the same verdict: one sweep leaves the image's outer regions uncovered, and
    # the model's yp, kappa3 unsupported (exit 1, written)
    assert verdicts[0] == verdicts[1] and verdicts[0][0] == 1 and "uncertainty[cam0]" in verdicts[0][1]
    a, sa = _params_and_sigma(tmp_path / "tsai.yaml")
    b, _ = _params_and_sigma(tmp_path / "initial-conditions.yaml")
    assert read_calibration(tmp_path / "initial-conditions.yaml").extra["start"] == "initial-conditions"
    for name, sigma in sa.items():
        assert abs(a.param(name) - b.param(name)) < 1e-4 * sigma, name
    assert abs(a.param("f") - fy) < 3.0 * sa["f"]  # pixel units: the camera constant is fy
