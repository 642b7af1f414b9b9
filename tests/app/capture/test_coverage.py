"""Coverage guidance: the measures against known truths (synthetic and Zhang's real data), and the
claim that capturing the suggested poses lowers the calibrated parameters' σ."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from rigcal.app.capture.coverage import (
    Coverage,
    board_homography,
    estimate_focal,
    pose_from_homography,
    ros_parameters,
    tilt_angles,
)
from rigcal.app.capture.engine import run_plan
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.drivers.protocols import Axis
from rigcal.testing.capture_fakes import (  # noqa: E402,I001
    K0,
    Board,
    Detection,
    FakeStage,
    FakeStereo,
    H,
    W,
    board_pose,
    project,
    rot_x,
    rot_y,
)

BOARD = Board()


def test_ros_parameters_of_a_known_quadrilateral():
    # a fronto-parallel 9 x 6 grid spanning u 100..300, v 50..150 in a 640 x 480 image
    u, v = np.meshgrid(np.linspace(100, 300, 9), np.linspace(50, 150, 6))
    q = np.column_stack([u.ravel(), v.ravel()])
    x, y = np.meshgrid(np.arange(9) * 0.03, np.arange(6) * 0.03)
    p = np.column_stack([x.ravel(), y.ravel(), np.zeros(54)])
    area = 200 * 100
    border = math.sqrt(area)
    expect = [(200 - border / 2) / (640 - border), (100 - border / 2) / (480 - border),
              math.sqrt(area / (640 * 480)), 0.0]
    assert ros_parameters(q, p, (640, 480)) == pytest.approx(expect, abs=1e-12)
    # shear the grid: the top-right corner's angle leaves 90° by atan(0.2); skew = 2 |90° - angle|
    q2 = q.copy()
    q2[:, 0] += 0.2 * (q[:, 1] - 50)
    assert ros_parameters(q2, p, (640, 480))[3] == pytest.approx(2 * math.atan(0.2), rel=1e-9)
    # a partial detection (the board's first three rows) uses its own outer corners
    assert ros_parameters(q[:27], p[:27], (640, 480))[2] == pytest.approx(math.sqrt(200 * 40 / (640 * 480)))


def test_focal_tilt_and_distance_from_synthetic_homographies():
    rng = np.random.default_rng(7)
    Hs, truth = [], []
    K = K0.copy()
    for _ in range(6):
        ax, ay = rng.uniform(-35, 35, 2)
        R = rot_x(math.radians(ax)) @ rot_y(math.radians(ay))
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.4, 0.8)])
        _, p = BOARD.corners()
        q = (K @ (R @ p.T + t[:, None])).T
        q = q[:, :2] / q[:, 2:] + rng.normal(0, 0.05, (len(p), 2))
        Hs.append(board_homography(q, p))
        truth.append((R, t, ax, ay))
    f = estimate_focal(Hs, (K[0, 2], K[1, 2]))
    assert f == pytest.approx(520.0, rel=0.01)
    for Hm, (R, t, _, _) in zip(Hs, truth):
        R2, t2 = pose_from_homography(Hm, K)
        tx, ty = np.degrees(tilt_angles(R2))
        n = R[:, 2]
        assert tx == pytest.approx(math.degrees(math.atan2(-n[1], n[2])), abs=0.3)
        assert ty == pytest.approx(math.degrees(math.atan2(n[0], n[2])), abs=0.3)
        assert np.linalg.norm(t2) == pytest.approx(np.linalg.norm(t), rel=0.01)
    assert estimate_focal([np.diag([500.0, 500.0, 1.0])], (0.0, 0.0)) is None  # fronto-parallel: unknown


def test_focal_and_tilts_on_zhangs_real_data(shared_data):
    d = shared_data / "zhang_1998_msr"
    model = np.loadtxt(d / "Model.txt").reshape(-1, 2) * 0.0254  # inches -> metres
    p = np.column_stack([model, np.zeros(len(model))])
    ref = [float(x) for x in (d / "completecalibration.txt").read_text().split()]
    K = np.array([[ref[0], ref[1], ref[3]], [0, ref[2], ref[4]], [0, 0, 1]])
    Hs = []
    for i in range(5):
        q = np.loadtxt(d / f"data{i + 1}.txt").reshape(-1, 2)
        Hs.append(board_homography(q, p))
    # principal point assumed at the image centre, no distortion: within 4 % of Zhang's alpha = 832.5
    f = estimate_focal(Hs, (319.5, 239.5))
    assert f == pytest.approx(832.5, rel=0.04)
    for i, Hm in enumerate(Hs):
        o = 7 + 12 * i
        R_ref = np.array(ref[o:o + 9]).reshape(3, 3)
        t_ref = np.array(ref[o + 9:o + 12]) * 0.0254
        R, t = pose_from_homography(Hm, K)
        assert np.degrees(tilt_angles(R)) == pytest.approx(np.degrees(tilt_angles(R_ref)), abs=1.5)
        assert np.linalg.norm(t) == pytest.approx(np.linalg.norm(t_ref), rel=0.03)


def test_heatmap_and_regions_count_the_corners():
    cov = Coverage(min_views=1)
    q = np.array([[10.0, 10.0], [630.0, 470.0], [320.0, 240.0], [321.0, 241.0]] * 2)
    p = np.array([[0, 0, 0], [0.1, 0.1, 0], [0.05, 0.05, 0], [0.06, 0.05, 0]] * 2, dtype=float)
    cov.add_view(0, {"cam0": Detection(np.arange(8), q, p)}, {"cam0": (480, 640)})
    rep = cov.report(suggest=False).cameras["cam0"]
    assert rep.heatmap.sum() == 8 and rep.heatmap[0, 0] == 2 and rep.heatmap[-1, -1] == 2 and rep.heatmap[5, 5] == 4
    # 2 corners in the top-left region is below region_min_corners = 4
    assert "no corners in the top-left corner (20 % × 20 %) of cam0" in rep.missing
    assert "no corners in the right 20 % of cam0" in rep.missing


AXES = {"X": ("mm", -150, 150), "Y": ("mm", -100, 100), "Z": ("mm", -150, 250),
        "A": ("deg", -45, 45), "B": ("deg", -45, 45)}


def _plan(poses):
    return load_plan({"schema_version": 1, "target": "chessboard:10x7:0.03", "gates": {"motion_check": False},
                      "stage": {"device": "fake", "axes": {k: {"unit": u, "min": lo, "max": hi}
                                                           for k, (u, lo, hi) in AXES.items()}},
                      "poses": poses})


def _capture(tmp_path, name, poses):
    stage = FakeStage(AXES)
    cam = FakeStereo(stage, streams=("left",))
    session = Session.create(tmp_path / name, meta={})
    dets: dict[int, Detection] = {}

    class Keep:
        def capture_pose(self, i, fs, d, pos, gates):
            dets[i] = (d["cam0"], pos)

    summary = run_plan(_plan(poses), cam, stage, session, recorder=Keep())
    return summary, dets


def _sigma(views):
    P = [d.p_board.astype(np.float32) for d, _ in views if len(d) >= 20]
    Q = [d.q.astype(np.float32) for d, _ in views if len(d) >= 20]
    rms, K, D, _, _, sd, _, _ = cv2.calibrateCameraExtended(P, Q, (W, H), None, None, flags=cv2.CALIB_FIX_K3)
    return dict(zip(("fx", "fy", "cx", "cy", "k1", "k2"), sd.ravel()[:6])), K, D.ravel()


def test_centre_only_plan_is_under_covered_and_the_suggestions_lower_sigma(tmp_path):
    centre = [{"sweep": {"X": [-20, 20, 20], "Y": [-15, 15, 15]}}, {"A": 6}, {"B": -6}, {"Z": 40}]
    summary, centre_views = _capture(tmp_path, "centre", centre)
    cov = summary.coverage
    import yaml

    stored = yaml.safe_load((tmp_path / "centre" / "results" / "coverage.yaml").read_text())
    assert stored["missing"] == cov["missing"] and stored["suggestions"] == cov["suggestions"]
    assert cov["under_covered"]
    for region in ("left 20 %", "right 20 %", "top 20 %", "bottom 20 %", "top-left corner"):
        assert f"no corners in the {region}" in " ".join(cov["missing"]), region
    for sense in ("+", "-"):
        assert any(m.startswith(f"no tilt beyond {sense}20° about x in cam0") for m in cov["missing"])
        assert any(m.startswith(f"no tilt beyond {sense}20° about y in cam0") for m in cov["missing"])
    suggestions = [s["position"] for s in cov["suggestions"]]
    assert 2 <= len(suggestions) <= 8 and cov["unreachable"] == []
    assert all(s["summary"].endswith("(cam0)") for s in cov["suggestions"])
    from rigcal.app.capture.coverage import coverage_text

    text = coverage_text(cov)
    assert "cam0: 12 views" in text and "cam0 still needs: corners in the left 20 %, corners in the right 20 %" in text
    assert text.count("suggested pose X=") == len(suggestions)
    for s in suggestions:  # within the soft limits
        assert all(AXES[k][1] <= v <= AXES[k][2] for k, v in s.items())

    _, guided = _capture(tmp_path, "guided", suggestions)
    rng = np.random.default_rng(11)
    same = [{"X": float(rng.uniform(-20, 20)), "Y": float(rng.uniform(-15, 15)),
             "A": float(rng.uniform(-6, 6)), "B": float(rng.uniform(-6, 6))} for _ in suggestions]
    _, more = _capture(tmp_path, "more", same)
    # every suggested pose shows the whole board
    assert all(len(d) == 54 for d, _ in guided.values())

    # coverage of centre + suggested poses: what was missing is mostly there now
    both = Coverage(axes={k: Axis(k, u, lo, hi) for k, (u, lo, hi) in AXES.items()})
    for i, (d, pos) in [*centre_views.items(), *((100 + i, v) for i, v in guided.items())]:
        both.add_view(i, {"cam0": d}, {"cam0": (H, W)}, pos)
    after = both.report(suggest=False).missing
    assert len(after) <= len(cov["missing"]) // 2, after
    assert not any("tilt" in m for m in after)

    # same number of views, calibrated by OpenCV: the guided ones pin the intrinsics down far better
    s_more, _, _ = _sigma([*centre_views.values(), *more.values()])
    s_guided, K, D = _sigma([*centre_views.values(), *guided.values()])
    assert s_guided["fx"] < 0.4 * s_more["fx"]
    assert s_guided["k1"] < 0.5 * s_more["k1"] and s_guided["k2"] < 0.2 * s_more["k2"]
    assert s_guided["cx"] < s_more["cx"] and s_guided["cy"] < s_more["cy"]
    # and the guided calibration is right: fx within 3 σ (+0.5 px) of the rendered truth
    assert abs(K[0, 0] - K0[0, 0]) < 3 * s_guided["fx"] + 0.5
    print("sigma centre+more", {k: round(float(v), 5) for k, v in s_more.items()})
    print("sigma centre+guided", {k: round(float(v), 5) for k, v in s_guided.items()})


def test_board_pose_helper_matches_projection():
    # the fake rig and the coverage pose agree on what tilt the stage axes make
    R, t = board_pose({"B": 25}, BOARD)
    q = project(BOARD, R, t, D=np.zeros(5))
    R2, _ = pose_from_homography(board_homography(q, BOARD.corners()[1]), K0)
    assert math.degrees(tilt_angles(R2)[0]) == pytest.approx(25, abs=0.05)
