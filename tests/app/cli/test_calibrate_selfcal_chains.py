"""``rigcal calibrate --method selfcal --chain paper|full`` and the named stages, on a session the
selfcal simulator rendered (the three-face object, 4 positions): the paper's chain (Horaud,
Csurka & Demirdjian 2000) is what the core computes for it, the stages that ran are recorded and
printed, and ``--no-bundle`` means no bundle of any kind."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from rigcal.app.capture.detections import find_images
from rigcal.app.cli import main
from rigcal.app.demos.selfcal import capture
from rigcal.app.methods.options import SelfcalMethodOptions
from rigcal.app.methods.registry import MethodInput
from rigcal.app.methods.selfcal import corner_tracks
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.selfcal import SelfCalOptions, self_calibrate
from rigcal.calib.trace import NULL_TRACE


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """3 general motions of the rig before the three faces (640 x 480), rendered once."""
    return capture(tmp_path_factory.mktemp("selfcal_chains") / "s", "general", 3, seed=5)


def _true_K(session: Path) -> dict[str, np.ndarray]:
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    out = {}
    for cam, c in truth["cameras"].items():
        p = c["intrinsics"] if "intrinsics" in c else c["params"]
        out[cam] = np.array([[p["fx"], 0, p["cx"]], [0, p["fy"], p["cy"]], [0, 0, 1.0]])
    return out


def _run(capsys, *argv: str) -> tuple[int, dict]:
    status = main([*argv, "--json"])
    return status, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_chain_paper_is_the_core_s_paper_chain_and_says_so(session, capsys, tmp_path):
    status, s = _run(capsys, "calibrate", str(session), "--method", "selfcal", "--chain", "paper",
                     "--known-baseline", "0.12", "--out", str(tmp_path / "paper.yaml"))
    assert s["chain"]["name"] == "paper" and s["chain"]["stages"] == []
    assert s["chain"]["skipped"] == ["reweighting", "affine bundle", "projective bundle", "all pairs", "bundle"]
    cal = read_calibration(tmp_path / "paper.yaml")
    assert cal.solve["chain"] == "paper" and cal.extra["chain"]["name"] == "paper"
    assert [(m["from"], m["to"]) for m in cal.extra["motions"]] == [(0, 1), (1, 2), (2, 3)]
    # no bundle ran: the linear K is the result, and the core's paper chain on the same corners agrees
    inp = MethodInput(SelfcalMethodOptions(chain="paper"), None, {}, {"cam0": (640, 480), "cam1": (640, 480)},
                      NULL_TRACE, session, "s", find_images(str(session)))
    _, views = corner_tracks(inp)
    r = self_calibrate(views, (640, 480), (640, 480), SelfCalOptions.for_chain("paper", camera_model="p4"))
    K = cal.cameras["cam0"].model.K()
    assert np.allclose(K, r.K_left, rtol=1e-9) and np.allclose(np.asarray(cal.extra["linear"]["cam0"]), K, rtol=1e-12)
    truth = _true_K(session)
    err = np.abs(K - truth["cam0"])[[0, 1, 0, 1], [0, 1, 2, 2]] / truth["cam0"][0, 0]
    assert err.max() < 0.05, err  # 1.1 % seen (fy): the linear chain at the renderer's noise, 3 motions
    assert status in (0, 1) and s["ok"] == (status == 0)
    # the printout names the chain
    main(["calibrate", str(session), "--method", "selfcal", "--chain", "paper", "--known-baseline", "0.12",
          "--out", str(tmp_path / "p2.yaml"), "--no-progress"])
    assert "chain paper (Horaud, Csurka & Demirdjian 2000 exactly" in capsys.readouterr().out


def test_no_bundle_means_none_of_the_three(session, capsys, tmp_path):
    status, s = _run(capsys, "calibrate", str(session), "--method", "selfcal", "--no-bundle",
                     "--known-baseline", "0.12", "--out", str(tmp_path / "nb.yaml"))
    assert s["chain"]["name"] == "paper + reweighting + all pairs"
    assert s["chain"]["stages"] == ["reweighting", "all pairs"]
    assert "affine bundle" in s["chain"]["skipped"] and "projective bundle" in s["chain"]["skipped"]
    cal = read_calibration(tmp_path / "nb.yaml")
    assert len(cal.extra["motions"]) == 6  # all pairs of 4 positions
    assert np.allclose(np.asarray(cal.extra["linear"]["cam0"]), cal.cameras["cam0"].model.K(), rtol=1e-12)
    status, s = _run(capsys, "calibrate", str(session), "--method", "selfcal", "--no-bundle", "--affine-bundle",
                     "--out", str(tmp_path / "x.yaml"))
    assert status == 2 and "--no-bundle means no bundle at all" in s["error"]


@pytest.mark.parametrize("flag,name,motions", [
    ("--reweight", "reweighting", 3), ("--affine-bundle", "affine bundle", 3),
    ("--projective-bundle", "projective bundle", 3), ("--all-pairs", "all pairs", 6), ("--bundle", "bundle", 3)])
def test_each_stage_over_the_paper_chain(session, capsys, tmp_path, flag, name, motions):
    status, s = _run(capsys, "calibrate", str(session), "--method", "selfcal", "--chain", "paper", flag,
                     "--known-baseline", "0.12", "--out", str(tmp_path / "st.yaml"))
    assert s["chain"]["name"] == f"paper + {name}" and s["chain"]["stages"] == [name]
    cal = read_calibration(tmp_path / "st.yaml")
    assert cal.solve["stages"] == [name] and len(cal.extra["motions"]) == motions
    bundled = not np.allclose(np.asarray(cal.extra["linear"]["cam0"]), cal.cameras["cam0"].model.K(), rtol=1e-12)
    assert bundled == (name == "bundle")  # only the rig's bundle moves K after the linear K


def test_a_stage_off_the_full_chain(session, capsys, tmp_path):
    status, s = _run(capsys, "calibrate", str(session), "--method", "selfcal", "--no-reweight",
                     "--known-baseline", "0.12", "--out", str(tmp_path / "nr.yaml"))
    assert s["chain"]["name"] == "paper + affine bundle + projective bundle + all pairs + bundle"
    assert s["chain"]["skipped"] == ["reweighting"]
