"""The chessboard's ``auto`` path: the classic finder first, kept where the grid check verifies it,
the SB finder where it does not; the finder kept is named in the Detection (``finder``).

On the simulator's frames (the stereo head's 1280×800 chessboard, the 200° fisheye's rendered
views) the classic path gives the corners the SB finder refined by the same cornerSubPix gives (both
starts converge to one saddle point), and the SB finder takes the board the classic one misses.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigcal.calib import detect as detect_module
from rigcal.calib.detect import FINDERS, detect
from rigcal.calib.geometry import transform_points
from rigcal.testing.wide_detection import render_views

WIDE_ANGLES = (45.0, 65.0, 72.0, 78.0)


@pytest.fixture(scope="module")
def stereo_frames():
    """The simulated stereo head's chessboard frames at two turntable angles: (target, [(image, truth)])."""
    from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world

    world = turntable_stereo_world(seed=0, target_spec="chessboard:10x7:0.030",
                                   render_options=RenderOptions(supersample=1))
    _, p = world.target.corners()
    frames = []
    for a in (-30.0, 20.0):
        for cam in world.camera_names():
            truth = world.cameras[cam][0].project(transform_points(world.T_cam_board(cam, A_deg=a), p))
            frames.append((world.render(cam, A_deg=a), truth))
    return world.target, frames


@pytest.fixture(scope="module")
def wide():
    return render_views(WIDE_ANGLES)


def _sb_refined(target, image) -> np.ndarray:
    """The SB finder's grid refined by auto's cornerSubPix: what auto kept first before."""
    gray = detect_module.as_gray(image)
    ok, found = cv2.findChessboardCornersSB(gray, target.inner, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert ok
    return detect_module._refine_corners(gray, np.asarray(found, float).reshape(-1, 2), target.inner)


def test_the_classic_finder_verified_gives_the_sb_finders_refined_corners(stereo_frames):
    target, frames = stereo_frames
    for image, truth in frames:
        d = detect(target, image)
        assert d.finder == "classic" and len(d) == 54 and d.rejected.size == 0
        sb = _sb_refined(target, image)
        # each of SB's refined corners against the nearest of auto's: cornerSubPix stops within 1e-3 px
        gap = np.linalg.norm(sb[:, None] - d.q[None], axis=-1).min(axis=1)
        assert gap.max() <= 5e-3
        error = np.linalg.norm(d.q - truth[d.ids], axis=1)
        # rendered with blur 0.7 px and noise σ 2 grey levels: cornerSubPix lands within 0.1 px
        assert np.median(error) <= 0.06 and error.max() <= 0.2


def test_the_sb_finder_takes_the_board_the_classic_one_misses(wide):
    model, target, views = wide
    _, p = target.corners()
    finders = [detect(target, v.image).finder for v in views]
    assert finders == ["classic", "classic", "classic", "sb"] and set(finders) <= set(FINDERS)
    far = views[-1]  # 78° off axis, the far edge at 103°
    assert len(detect(target, far.image, method="classic")) == 0
    d = detect(target, far.image)
    assert len(d) == 54
    error = np.linalg.norm(d.q - model.project(transform_points(far.T_cam_board, d.p_board)), axis=1)
    assert np.median(error) <= 0.05


def test_a_classic_grid_off_the_grid_check_falls_back_to_the_sb_finder(stereo_frames, monkeypatch):
    """The classic finder's grid with a corner on a square's edge (half a step off) fails the grid
    check: the SB finder's grid is kept, every corner where the verified classic path puts it."""
    target, frames = stereo_frames
    image = frames[0][0]
    good = detect(target, image)
    real = cv2.findChessboardCorners

    def one_corner_off(gray, pattern, flags=0):
        ok, c = real(gray, pattern, flags=flags)
        c = c.copy()
        c[20, 0] += 0.5 * np.linalg.norm(c[21, 0] - c[20, 0])
        return ok, c

    monkeypatch.setattr(cv2, "findChessboardCorners", one_corner_off)
    d = detect(target, image)
    assert d.finder == "sb" and np.array_equal(d.ids, good.ids) and d.rejected.size == 0
    assert np.abs(d.q - good.q).max() <= 5e-3
    # the classic method alone keeps its grid and names the corner it dropped
    classic = detect(target, image, method="classic")
    assert classic.finder == "classic" and len(classic) == 53 and classic.rejected.size == 1


def test_nothing_found_names_no_finder():
    from rigcal.calib.targets import load_target

    target = load_target("chessboard:10x7:0.03")
    d = detect(target, np.full((120, 160), 128, np.uint8))
    assert len(d) == 0 and d.finder == ""
