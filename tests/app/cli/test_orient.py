"""``rigcal orient CAL`` through ``main`` (Jain, Kasturi & Schunck 1995, §10.5 task 7): the rig of
the shared simulated session reported in a world frame of known truth, given by surveyed board
corners or by a marked view, and the checks that refuse points that do not fit."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.calib.geometry import make_T, rotation_angle, rotation_from_rvec
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.targets import Target
from rigcal.testing.report_sessions import shared_session

#: the true world frame: rig points into the world (a bench 2 m away, turned 40° about its vertical)
T_WORLD_RIG = make_T(rotation_from_rvec([0.1, 0.7, -0.2]), np.array([1.2, -0.4, 2.0]))
SURVEY_NOISE_M = 2e-4
VIEW = "3"


def run_json(capsys, *argv) -> tuple[int, dict]:
    status = main([*map(str, argv), "--json"])
    return status, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture
def cal_path(tmp_path) -> Path:
    src = shared_session(poses=8)["calibration"]
    dst = tmp_path / "calibration.yaml"
    shutil.copy(src, dst)
    return dst


def _survey(cal_path: Path, path: Path, ids: np.ndarray, noise_m: float, scale: float = 1.0, seed: int = 1) -> None:
    """World coordinates of the board corners ``ids`` at view VIEW's pose, surveyed with noise."""
    cal = read_calibration(cal_path)
    cids, p_board = Target.from_dict(cal.solve["target"]).corners()
    T = T_WORLD_RIG @ {v.name: v for v in cal.views}[VIEW].T_rig_board
    p = p_board[np.searchsorted(cids, ids)] * scale
    w = p @ T[:3, :3].T + T[:3, 3] + np.random.default_rng(seed).normal(0.0, noise_m, (len(ids), 3))
    path.write_text("id,x,y,z\n" + "".join(f"{i},{x!r},{y!r},{z!r}\n" for i, (x, y, z) in zip(ids, w.tolist())))


def test_surveyed_corners_put_the_rig_where_the_world_has_it(cal_path, tmp_path, capsys):
    ids = np.array([0, 9, 60, 69, 22, 27, 42, 47])  # the corners and the middle of the 10 x 7 corners
    _survey(cal_path, tmp_path / "world.csv", ids, SURVEY_NOISE_M)
    status, s = run_json(capsys, "orient", cal_path, "--world-points", tmp_path / "world.csv", "--view", VIEW)
    assert status == 0 and s["ok"] is True and s["points"] == len(ids)
    T = np.array(s["T_world_rig"])
    # eq. (A1)'s errors from the survey's noise σ on N points of a plane at RMS radius r about their
    # centroid: a tilt about an in-plane axis to √2 σ / (r √N), the centroid to σ / √N, and the rig,
    # a distance d from the centroid, to √(σ² / N + (d σ_rot)²); 5σ each
    cal = read_calibration(cal_path)
    cids, p_board = Target.from_dict(cal.solve["target"]).corners()
    T_wb = T_WORLD_RIG @ {v.name: v for v in cal.views}[VIEW].T_rig_board
    pw = p_board[np.searchsorted(cids, ids)] @ T_wb[:3, :3].T + T_wb[:3, 3]
    r = np.sqrt(np.mean(np.sum((pw - pw.mean(axis=0)) ** 2, axis=1)))
    sigma_rot = np.sqrt(2) * SURVEY_NOISE_M / (r * np.sqrt(len(ids)))
    d = np.linalg.norm(pw.mean(axis=0) - T_WORLD_RIG[:3, 3])
    sigma_pos = np.sqrt(SURVEY_NOISE_M**2 / len(ids) + (d * sigma_rot) ** 2)
    assert rotation_angle(T[:3, :3].T @ T_WORLD_RIG[:3, :3]) < 5 * sigma_rot
    assert np.linalg.norm(T[:3, 3] - T_WORLD_RIG[:3, 3]) < 5 * sigma_pos
    # the residual RMS of 3-D noise σ over N points with 6 parameters fitted: σ √(3 (N − 2) / N)
    assert abs(s["rms_m"] / (SURVEY_NOISE_M * np.sqrt(3 * 6 / 8)) - 1) < 0.5
    assert abs(s["scale"] - 1) < 0.01
    cal = read_calibration(cal_path)  # written in place
    cam1 = np.array(cal.extra["world"]["cameras"]["cam1"])
    np.testing.assert_allclose(cam1, T @ cal.cameras["cam1"].T_rig_cam, atol=1e-12)


def test_a_marked_view_is_the_world_and_agrees_with_its_own_corners(cal_path, tmp_path, capsys):
    status, s = run_json(capsys, "orient", cal_path, "--world-view", VIEW, "--out", tmp_path / "v.yaml")
    assert status == 0 and s["points"] == 0
    cal = read_calibration(cal_path)
    T_rig_board = {v.name: v for v in cal.views}[VIEW].T_rig_board
    np.testing.assert_allclose(np.array(s["T_world_rig"]) @ T_rig_board, np.eye(4), atol=1e-12)
    # the board's own corners as world points give the same frame
    ids, p = Target.from_dict(cal.solve["target"]).corners()
    (tmp_path / "board.csv").write_text("".join(f"{i},{x!r},{y!r},{z!r}\n" for i, (x, y, z) in zip(ids, p.tolist())))
    status, s2 = run_json(capsys, "orient", cal_path, "--world-points", tmp_path / "board.csv", "--view", VIEW,
                          "--out", tmp_path / "p.yaml")
    assert status == 0 and s2["rms_m"] < 1e-12
    np.testing.assert_allclose(np.array(s2["T_world_rig"]), np.array(s["T_world_rig"]), atol=1e-12)


def test_points_that_do_not_fit_or_scale_are_marked_failed(cal_path, tmp_path, capsys):
    ids = np.array([0, 9, 60, 69, 22, 27])
    _survey(cal_path, tmp_path / "noisy.csv", ids, 3e-3)  # 3 mm survey noise: RMS ≈ 4 mm, above 1 mm
    status, s = run_json(capsys, "orient", cal_path, "--world-points", tmp_path / "noisy.csv", "--view", VIEW)
    checks = {c["name"]: c for c in s["verdict"]["checks"]}
    assert status == 1 and not checks["world_fit"]["pass"] and checks["world_fit"]["value"] > 1e-3
    _survey(cal_path, tmp_path / "inch.csv", ids, 0.0, scale=1.05)  # a board 5 % larger than the target says
    status, s = run_json(capsys, "orient", cal_path, "--world-points", tmp_path / "inch.csv", "--view", VIEW,
                         "--tolerance", "0.05")
    checks = {c["name"]: c for c in s["verdict"]["checks"]}
    assert status == 1 and not checks["world_scale"]["pass"]
    assert abs(checks["world_scale"]["value"] - 5.0) < 1e-6


def test_bad_input_is_refused_in_one_line(cal_path, tmp_path, capsys):
    (tmp_path / "two.csv").write_text("0,0,0,0\n1,0.1,0,0\n")
    status, s = run_json(capsys, "orient", cal_path, "--world-points", tmp_path / "two.csv")
    assert status == 2 and "at least 3 corners" in s["error"]
    (tmp_path / "far.csv").write_text("0,0,0,0\n1,0.1,0,0\n999,0,0.1,0\n")
    status, s = run_json(capsys, "orient", cal_path, "--world-points", tmp_path / "far.csv")
    assert status == 2 and "corner id 999 is not on the target" in s["error"]
    status, s = run_json(capsys, "orient", cal_path, "--world-view", "nope")
    assert status == 2 and "view 'nope' is not in" in s["error"]
