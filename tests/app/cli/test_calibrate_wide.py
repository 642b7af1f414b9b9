"""``rigcal calibrate DIR --model fisheye`` (and the other wide models) on frames the simulator
rendered through 220° full-frame lenses: the board's corners reach past 90°, one frame in the folder is
another camera's, and the run names it, leaves it out and calibrates the lens from the rest.

The renderer's frames (blur 0.6 px, read noise 2 grey levels) leave the detector about 0.03 px
per coordinate (``tests/calib/test_detect_on_rendered_views.py`` measures it at 1280x800); the
RMS bound 0.15 px is the issue's demand, and parameters are held to 4 σ of the truth.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rigcal.testing.cli import calibrate_keeping_detections, run_json
from rigcal.testing.wide_sessions import WIDE_TARGET, assert_within_sigma, write_wide_images

#: a three-term Kannala–Brandt lens: a four-term one's k3 and k4 correlate beyond 0.99 on any
#: 200° data, which the verdict refuses (drop k4), so the test lens has none and k4 is held at 0
THREE_TERMS = {"k4": 0.0}


#: small frames and few views keep the renderer and the detector to seconds
SIZE = (480, 480)
#: full-frame lenses whose image corners see 110° off axis: the chessboard detector needs the
#: whole board in the frame, and in the frame's corners the board's corners then reach past 90°
#: (circular lenses: tests/app/cli/test_calibrate_circular_fisheye.py)
FOV_DEG = 220.0


@pytest.fixture(scope="module")
def mono_folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("wide-mono")
    truth = write_wide_images(d, "kannala-brandt", 12, rim="diagonal", fov_deg=FOV_DEG, shape=THREE_TERMS,
                              foreign_view=True, seed=1, image_size=SIZE)
    return d, truth


@pytest.fixture(scope="module")
def mono_run(mono_folder, tmp_path_factory):
    """``rigcal calibrate FOLDER --model fisheye --fix k4 --json``: exit status, the printed
    object, the file written, and the detections the run made (reused by the next test)."""
    folder, _ = mono_folder
    out = tmp_path_factory.mktemp("wide-mono-out") / "cal.yaml"
    rc, s, detections = calibrate_keeping_detections([str(folder), "--target", WIDE_TARGET, "--model", "fisheye",
                                                      "--fix", "k4", "--out", str(out)])
    return rc, s, out, detections


@pytest.fixture(scope="module")
def stereo_folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("wide-stereo")
    truth = write_wide_images(d, "double-sphere", 12, rim="diagonal", fov_deg=FOV_DEG, stereo=True, seed=2,
                              image_size=SIZE)
    return d, truth


def test_a_foreign_frame_is_left_out_and_named_and_the_rest_calibrate(mono_folder, mono_run):
    _, truth = mono_folder
    rc, s, out, _ = mono_run
    assert rc == 0, s.get("verdict", s)
    assert s["ok"] is True
    assert [(v["camera"], v["view"]) for v in s["skipped_views"]] == [("cam0", "99")]
    assert "do not fit the lens" in s["skipped_views"][0]["reason"]
    assert s["views"] >= 10
    cam = s["cameras"]["cam0"]
    assert cam["model"] == "kannala-brandt"
    assert cam["rms_px"] <= 0.15
    assert_within_sigma(cam["params"], cam["sigma"], truth.models["cam0"], 4.0, fixed=("k4",))
    stored = yaml.safe_load(out.read_text())
    assert stored["extra"]["skipped_views"] == s["skipped_views"]


def test_the_corners_used_reach_past_90_degrees(mono_folder, mono_run):
    _, truth = mono_folder
    *_, (detections, _) = mono_run
    lens = truth.models["cam0"]
    worst = 0.0
    for view, d in detections["cam0"].items():
        if view == "99" or not len(d):
            continue
        _, rays = lens.unproject(d.q)
        worst = max(worst, float(np.degrees(np.arccos(rays[:, 2])).max()))
    assert worst > 90.0


def test_a_fit_stopped_before_convergence_exits_1_with_the_reason(mono_folder, mono_run, tmp_path, monkeypatch):
    """The same frames with the solver held to two iterations (as a lens the start misjudges
    would leave it far from the optimum): the result is written marked failed, never ok."""
    import rigcal.app.methods.board as board
    import rigcal.app.services.calibrate as service

    folder, _ = mono_folder
    *_, detected = mono_run
    real = board.calibration_options

    def two_iterations(options):
        o = real(options)
        o.max_iterations = 2
        return o

    monkeypatch.setattr(board, "calibration_options", two_iterations)
    monkeypatch.setattr(service, "detect_views", lambda *a, **k: detected)  # the frames' corners, found once
    rc, s = run_json(["calibrate", str(folder), "--target", WIDE_TARGET, "--model", "fisheye", "--fix", "k4",
                      "--out", str(tmp_path / "cal.yaml")])
    assert rc == 1
    assert s["ok"] is False
    (check,) = [c for c in s["verdict"]["checks"] if c["name"] == "convergence"]
    assert check["pass"] is False
    assert check["detail"].startswith("the bundle did not converge: iteration limit reached")
    assert "convergence" in s["verdict"]["line"]


def test_a_wide_stereo_head_calibrates_from_rendered_frames(stereo_folder, tmp_path):
    folder, truth = stereo_folder
    rc, s = run_json(["calibrate", str(folder), "--left", "left*.png", "--right", "right*.png",
                      "--target", WIDE_TARGET, "--model", "double-sphere", "--out", str(tmp_path / "c.yaml")])
    assert rc == 0, s.get("verdict", s)
    assert s["views"] >= 10
    for cam in ("cam0", "cam1"):
        c = s["cameras"][cam]
        assert c["rms_px"] <= 0.15
        assert_within_sigma(c["params"], c["sigma"], truth.models[cam], 4.0)
    assert s["baseline_m"] == pytest.approx(np.linalg.norm(truth.T_rig_cam["cam1"][:3, 3]), abs=1e-3)


@pytest.mark.slow
def test_the_wide_fisheye_demo_names_the_foreign_frame_and_recovers_the_lens(tmp_path):
    rc, s = run_json(["demo", "--scenario", "wide-fisheye", "--out", str(tmp_path / "demo")])
    assert rc == 0, s
    assert s["ok"] is True
    assert [v["view"] for v in s["skipped_views"]] == ["99"]
    assert s["rms_px"] <= 0.15
    assert s["validation"]["max_abs_z"] < 4.0
    assert s["verdict"]["status"] == "pass"
    assert s["demo_lines"] == ["calibration: TRUSTWORTHY"]  # the printout says the verdict, as every demo's does
