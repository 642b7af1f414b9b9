"""Quality gates: each measure against a known truth, and the verdicts they lead to."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.app.capture.gates import GateConfig, edge_sigma_px, evaluate_shot, exposure_measures, motion_px, to_gray
from rigcal.calib.errors import InputError
from rigcal.testing.capture_fakes import Board, Detection, board_pose, project, render  # noqa: E402

BOARD = Board()
R, T = board_pose({"A": 20}, BOARD)
Q = project(BOARD, R, T)
IDS = np.arange(len(Q))


def _det(q: np.ndarray) -> Detection:
    return Detection(IDS[: len(q)], q, BOARD.corners()[1][: len(q)])


@pytest.mark.parametrize("sigma", [1.0, 2.0, 3.0])
def test_edge_sigma_recovers_the_blur(sigma):
    est = edge_sigma_px(to_gray(render(BOARD, R, T, blur_sigma=sigma)), Q)
    # the measure adds its own ~0.8 px floor (central differences) in quadrature
    assert est == pytest.approx(math.sqrt(sigma**2 + 0.6), rel=0.1)


def test_sharp_image_sits_at_the_floor():
    assert edge_sigma_px(to_gray(render(BOARD, R, T)), Q) < 0.9


def test_exposure_measures_follow_the_gain():
    sat, white, contrast = exposure_measures(to_gray(render(BOARD, R, T)), Q)
    assert sat == 0.0 and white == pytest.approx(215, abs=1) and contrast == pytest.approx(190, abs=2)
    sat2, white2, _ = exposure_measures(to_gray(render(BOARD, R, T, exposure=2.0)), Q)
    # white squares (about half the board region) clip at 255 when the gain doubles
    assert 0.4 < sat2 < 0.6 and white2 == 255
    _, white3, contrast3 = exposure_measures(to_gray(render(BOARD, R, T, exposure=0.15)), Q)
    assert white3 == pytest.approx(215 * 0.15, abs=1.5) and contrast3 == pytest.approx(190 * 0.15, abs=1.5)


def test_motion_between_two_shots_is_the_median_corner_shift():
    rng = np.random.default_rng(4)
    shift = np.array([1.2, -0.5])
    b = Q + shift + rng.normal(0, 0.01, Q.shape)
    assert motion_px(_det(Q), _det(b)) == pytest.approx(np.hypot(*shift), abs=0.02)
    # only shared ids count: the second view sees the first 20 corners only
    assert motion_px(_det(Q), _det(b[:20])) == pytest.approx(np.hypot(*shift), abs=0.02)
    assert motion_px(_det(Q), _det(Q[:0])) is None


def test_verdicts_name_what_failed():
    cfg = GateConfig(min_corners=30)
    good = render(BOARD, R, T)
    ok = evaluate_shot({"cam0": good, "cam1": good}, {"cam0": _det(Q), "cam1": _det(Q)}, 1e-4, cfg)
    assert ok.ok and ok.failed == [] and ok.cameras["cam0"].corners == 54
    blurred = render(BOARD, R, T, blur_sigma=4)
    dark = render(BOARD, R, T, exposure=0.15)
    bright = render(BOARD, R, T, exposure=12.0)  # the black squares clip too
    bad = evaluate_shot({"cam0": blurred, "cam1": dark, "cam2": bright, "cam3": good},
                        {"cam0": _det(Q), "cam1": _det(Q), "cam2": _det(Q), "cam3": _det(Q[:12])}, 0.02, cfg)
    text = "\n".join(bad.failed)
    assert not bad.ok
    assert "cam0: blurred, edge sigma" in text
    assert "cam1: under-exposed, white level 32 < 40" in text
    assert "cam2: over-exposed" in text
    assert "cam3: 12 corners, need 30" in text
    assert "stereo skew 20.00 ms > 5 ms" in text
    missing = evaluate_shot({"cam0": good}, {"cam0": _det(Q[:0])}, 0.0, cfg)
    assert missing.failed == ["cam0: target not found"]
    d = bad.to_dict()
    assert d["ok"] is False and d["cameras"]["cam3"]["corners"] == 12


def test_gate_config_refuses_unknown_and_bad_values():
    assert GateConfig.from_dict({"min_corners": 12, "motion_check": False}).min_corners == 12
    with pytest.raises(InputError, match="unknown gate 'min_corner'"):
        GateConfig.from_dict({"min_corner": 3})
    with pytest.raises(InputError, match="max_skew_s must be a non-negative number"):
        GateConfig.from_dict({"max_skew_s": -1})
    with pytest.raises(InputError, match="motion_check must be true or false"):
        GateConfig.from_dict({"motion_check": 1})
