"""Chessboard detection through a 200° fisheye (views rendered by the simulator's ray casting, blur
0.6 px, read noise 2 grey levels): the grid check keeps the curved grid, still drops a wrong corner
and names it, and each detector's recall and accuracy against the truth projection.

Figures measured on the four views (boards 45°, 65°, 72° and 78° off axis, 216 visible corners):
``auto`` finds 216 (the homography-only grid check dropped 5 of them, all within 0.1 px of the
truth), median error 0.037 px, 95th percentile 0.071 px; ``sb`` 216, 0.096 / 0.259 px (its own
sub-pixel estimate, unrefined); ``classic`` misses the 78° board: 162, 0.040 / 0.071 px.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib import detect as detect_module
from rigcal.calib.detect import _grid_outliers, detect
from rigcal.calib.geometry import transform_points
from rigcal.testing.wide_detection import detector_figures, render_views

ANGLES = (45.0, 65.0, 72.0, 78.0)


@pytest.fixture(scope="module")
def wide():
    return render_views(ANGLES)


@pytest.fixture(scope="module")
def figures(wide):
    model, target, views = wide
    return {m: detector_figures(model, target, views, m) for m in ("auto", "sb", "classic")}


def test_the_grid_check_keeps_every_corner_of_boards_far_off_axis(figures):
    auto = figures["auto"]
    assert (auto.found, auto.visible, auto.rejected) == (216, 216, 0)


def test_detector_comparison_on_200_degree_views(figures):
    # bounds: the measured median plus three of its standard errors over 216 corners (about
    # 0.004 px for auto, 0.01 px for sb); the 95th percentiles with the same margin in proportion
    auto, sb, classic = figures["auto"], figures["sb"], figures["classic"]
    for f in (auto, sb, classic):
        print(f"\n{f.method}: {f.found}/{f.visible} corners (recall {f.recall:.3f}), median {f.median_px:.3f} px, "
              f"95th percentile {f.p95_px:.3f} px, {f.seconds:.2f} s")
    assert auto.recall == 1.0 and auto.median_px <= 0.05 and auto.p95_px <= 0.10
    assert sb.recall == 1.0 and sb.median_px <= 0.13 and sb.p95_px <= 0.33
    # cornerSubPix refines SB's estimate to under half its error
    assert auto.median_px < 0.5 * sb.median_px
    # the classic finder misses the board whose far edge is 103° off axis, and only that one
    assert classic.found == 162 and classic.median_px <= 0.05


def _grid(det, target) -> np.ndarray:
    """The detection's corners (rows, cols, 2) in the board's row-major grid."""
    cols, rows = target.inner
    assert np.array_equal(det.ids, np.arange(cols * rows))
    return det.q.reshape(rows, cols, 2).copy()


def test_a_wrong_corner_on_the_curved_grid_is_still_found(wide):
    model, target, views = wide
    view = views[2]  # 72° off axis
    g = _grid(detect(target, view.image), target)
    cols, rows = target.inner
    assert not _grid_outliers(g.reshape(-1, 2), (cols, rows)).any()
    # a corner moved by 0.3 of the local grid step (a corner put on a square's edge is about 0.26)
    for r, c in ((0, 0), (2, 4), (5, 8)):
        bad = g.copy()
        step = min(np.linalg.norm(g[r, c] - g[r, c + (1 if c + 1 < cols else -1)]),
                   np.linalg.norm(g[r, c] - g[r + (1 if r + 1 < rows else -1), c]))
        bad[r, c] += 0.3 * step * np.array([0.6, 0.8])
        flagged = np.flatnonzero(_grid_outliers(bad.reshape(-1, 2), (cols, rows)))
        assert flagged.tolist() == [r * cols + c]


def test_a_rejected_corner_is_counted_and_named(wide, monkeypatch):
    model, target, views = wide
    view = views[1]  # 65° off axis
    truth = detect(target, view.image)
    cols, rows = target.inner
    g = _grid(truth, target)
    step = np.linalg.norm(g[3, 4] - g[3, 5])
    g[3, 4] += [0.45 * step, 0.0]
    found = g.reshape(-1, 1, 2).astype(np.float32)
    # the SB finder reports this grid (in the board's order: the canonical ids are unchanged)
    monkeypatch.setattr(cv2, "findChessboardCornersSB", lambda *a, **k: (True, found))
    d = detect(target, view.image, method="sb")
    assert d.rejected.tolist() == [3 * cols + 4] and len(d) == cols * rows - 1
    assert 3 * cols + 4 not in d.ids
    err = np.linalg.norm(d.q - model.project(transform_points(view.T_cam_board, d.p_board)), axis=1)
    assert err.max() < 0.75
    assert detect_module.Detection.empty().rejected.size == 0
