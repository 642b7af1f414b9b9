"""``rigcal calibrate`` chooses the camera model from the data by default (``--model auto``): on a
session the simulator wrote with a lens without k3 and tangential terms, and on OpenCV's real left
images; an explicit ``--model`` or ``--distortion`` still wins."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from scipy.stats import chi2

from rigcal.app.capture.engine import run_plan
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.app.demos.turntable import demo_plan
from rigcal.calib.identifiability import unsupported_terms
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.uncertainty import camera_covariance
from rigcal.drivers.sim.devices import set_world
from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world
from rigcal.drivers.specs import open_camera, open_stage


def run_json(capsys, *argv: str) -> tuple[int, dict, str]:
    status = main([*argv, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return status, json.loads(out[-1]), "\n".join(out[:-1])


@pytest.fixture(scope="module")
def session_without_k3(tmp_path_factory) -> Path:
    """The simulated stereo turntable session at 640×400 (12 poses), its lenses' k3, p1 and p2 set
    to zero (the rest of the simulated rig's k1, k2 kept); captured and rendered, not calibrated."""
    world = turntable_stereo_world(image_size=(640, 400), render_options=RenderOptions(supersample=1))
    for cam, (m, T) in list(world.cameras.items()):
        values = m.params_dict() | {"k3": 0.0, "p1": 0.0, "p2": 0.0}
        world.cameras[cam] = (PinholeOpenCV.from_values(m.image_size, values), T)
    set_world(world)
    out = tmp_path_factory.mktemp("auto") / "session"
    plan = demo_plan(world, 12)
    session = Session.create(out, meta={"plan": plan, "target": world.target_spec, "camera": "sim:stereo",
                                        "stage": "sim:turntable", "scenario": "model-auto-test"})
    atomic_write_text(session.truth_path, yaml.safe_dump(world.truth_dict(), sort_keys=False))
    run = run_plan(load_plan(plan), open_camera("sim:stereo"), open_stage("sim:turntable"), session,
                   target=world.target)
    assert run.ok, run.to_dict()
    return out


def assert_supported(cal) -> None:
    """No term of the result is one the identifiability rule rejects."""
    for cam, res in cal.cameras.items():
        cov = camera_covariance(cal, cam)
        assert unsupported_terms(cov.names, res.model.params_dict(), cov.matrix) == [], cam


def assert_within_noise_of_the_largest(rec: dict) -> None:
    """The chosen model's sum of squares exceeds the largest model's by no more than the noise
    gives for the terms it leaves out (χ² with that many degrees of freedom, 99.9 %)."""
    by = {c["label"]: c for c in rec["candidates"]}
    ref, chosen = by[rec["reference"]], by[rec["chosen"]]
    sigma2 = max(rec["noise_px"].values()) ** 2
    excess = (chosen["rms_px"] ** 2 - ref["rms_px"] ** 2) * ref["points"] / sigma2
    assert excess < chi2.ppf(0.999, ref["params"] - chosen["params"]), (excess, rec["chosen"])


@pytest.fixture(scope="module")
def auto_run(session_without_k3, tmp_path_factory) -> dict:
    """``rigcal calibrate SESSION`` with every default: its status, printout and calibration."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("auto_run") / "auto.yaml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["calibrate", str(session_without_k3), "--out", str(out)])
    return {"status": status, "text": buf.getvalue(), "cal": read_calibration(out)}


def test_auto_on_a_simulated_session_keeps_neither_k3_nor_tangential_terms(session_without_k3, auto_run):
    """The printout and the file (the --json object is the other tests')."""
    status, text, cal = auto_run["status"], auto_run["text"], auto_run["cal"]
    assert status == (0 if cal.verdict.passed else 1)
    rec = cal.extra["model_selection"]
    # k1 always (the lens' barrel is 2 px at the image corners); k2 (0.05) only where 12 poses of a
    # 640×400 image resolve it; never k3, p1, p2, which the truth lacks
    assert rec["model"] == "pinhole-opencv" and rec["terms"] in (["k1"], ["k1", "k2"]), text
    assert rec["wide"] is None, text  # corners within 60° and the pinhole's RMS at the noise
    assert f"model: {rec['chosen']} chosen by BIC" in text
    # the three closest alternatives, each with its score difference and why it lost
    assert text.count("    rejected pinhole-opencv") == min(3, len(rec["candidates"]) - 1), text
    for cam in cal.cameras.values():
        assert cam.model.distortion_names == tuple(rec["terms"])
    truth = yaml.safe_load((session_without_k3 / "truth.yaml").read_text())["cameras"]
    for name in cal.cameras:  # the session's lenses are the ones the test set
        assert truth[name]["distortion"]["k3"] == truth[name]["distortion"]["p1"] == 0.0
    assert_supported(cal)
    assert_within_noise_of_the_largest(rec)
    # the file says what solving again repeats: the chosen model, not a new choice
    assert cal.solve["model"] == "pinhole-opencv" and cal.solve["model_options"]["distortion"] == rec["terms"]


def test_an_explicit_model_wins(session_without_k3, auto_run, tmp_path, capsys):
    status, s, _ = run_json(capsys, "calibrate", str(session_without_k3), "--model", "pinhole",
                            "--out", str(tmp_path / "pinhole.yaml"))
    assert "model_selection" not in s
    cal = read_calibration(tmp_path / "pinhole.yaml")
    assert {c.model.distortion_names for c in cal.cameras.values()} == {("k1", "k2", "p1", "p2", "k3")}
    assert "model_selection" not in cal.extra
    # where the default chose fewer terms from the same corners
    chosen = auto_run["cal"].extra["model_selection"]["terms"]
    assert {c.model.distortion_names for c in auto_run["cal"].cameras.values()} == {tuple(chosen)} != {
        ("k1", "k2", "p1", "p2", "k3")}


def test_distortion_terms_alone_are_the_pinhole_with_those_terms(session_without_k3, auto_run, tmp_path, capsys):
    _, s, _ = run_json(capsys, "calibrate", str(session_without_k3), "--distortion", "k1,k2",
                       "--out", str(tmp_path / "k1k2.yaml"))
    assert "model_selection" not in s and "model_selection" in auto_run["cal"].extra
    cal = read_calibration(tmp_path / "k1k2.yaml")
    assert {c.model.distortion_names for c in cal.cameras.values()} == {("k1", "k2")}
    assert cal.solve["model_options"]["distortion"] == ["k1", "k2"]


def test_stereo_method_chooses_one_model_for_the_pair(session_without_k3, tmp_path, capsys):
    _, s, text = run_json(capsys, "calibrate", str(session_without_k3), "--method", "stereo",
                          "--out", str(tmp_path / "stereo.yaml"))
    rec = s["model_selection"]
    assert rec["terms"] in (["k1"], ["k1", "k2"]), text
    cal = read_calibration(tmp_path / "stereo.yaml")
    assert cal.method == "stereo" and cal.extra["model_selection"]["chosen"] == rec["chosen"]
    assert {c.model.distortion_names for c in cal.cameras.values()} == {tuple(rec["terms"])}


def test_auto_on_opencvs_left_images(shared_data, tmp_path, capsys):
    """OpenCV's 13 left images: k1 k2 kept, k3 not (its σ exceeds it in every larger model on
    these views), every kept term supported, the fit within the noise of the five-term model's."""
    out = tmp_path / "left.yaml"
    status, s, text = run_json(capsys, "calibrate", str(shared_data / "opencv_stereo_chessboard_9x6" / "left*.jpg"),
                               "--target", "chessboard:10x7:0.030", "--out", str(out))
    assert status == (0 if s["ok"] else 1)
    rec = s["model_selection"]
    assert rec["model"] == "pinhole-opencv" and {"k1", "k2"} <= set(rec["terms"]) and "k3" not in rec["terms"], text
    assert rec["reference"] == "pinhole-opencv k1 k2 p1 p2 k3"
    assert math.isclose(s["cameras"]["cam0"]["rms_px"], s["rms_px"])
    cal = read_calibration(out)
    assert_supported(cal)
    assert_within_noise_of_the_largest(rec)
    for c in rec["candidates"]:  # every candidate scored, and every refusal says why
        assert c["score"] is not None and (c["rejected"] is None or c["rejected"])


def test_auto_on_a_220_degree_lens_chooses_its_fisheye_model(tmp_path, capsys):
    """Frames rendered through a 220° three-term Kannala–Brandt lens (k4 = 0; the corners reach past
    90°, which no pinhole projects): the pinhole fit is far off, the wide models are tried, and the
    lens' own model and terms are chosen — k1 k2 k3 (k4's σ exceeds it), its parameters within 4σ of
    the truth, every pinhole candidate far behind."""
    from rigcal.testing.wide_sessions import WIDE_TARGET, write_wide_images

    truth = write_wide_images(tmp_path / "frames", "kannala-brandt", 12, rim="diagonal", fov_deg=220.0,
                              shape={"k4": 0.0}, seed=1, image_size=(480, 480))
    status, s, _ = run_json(capsys, "calibrate", str(tmp_path / "frames"), "--target", WIDE_TARGET,
                            "--out", str(tmp_path / "wide.yaml"))
    assert status == (0 if s["ok"] else 1)
    rec = s["model_selection"]
    assert rec["wide"] is not None and rec["model"] == "kannala-brandt", rec["chosen"]
    assert rec["terms"] == ["k1", "k2", "k3"]
    cal = read_calibration(tmp_path / "wide.yaml")
    est, lens = cal.cameras["cam0"], truth.models["cam0"]
    assert est.model.param("k4") == 0.0 and cal.solve["fix"] == ["k4"]
    for name in ("fx", "fy", "cx", "cy", "k1", "k2", "k3"):
        assert abs(est.model.param(name) - lens.param(name)) < 4 * est.sigma[name], name
    assert_supported(cal)
    for c in rec["candidates"]:
        if c["family"] == "pinhole":
            assert c["delta"] is None or c["delta"] > 1000, c
