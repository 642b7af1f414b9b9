"""The live view's board tracking: the tracked corners are the full detection's on a simulated
sweep, a lost board is found again by a full search, and the live measures on the board's region
equal those on the whole frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.detect import detect
from rigcal.calib.io.images import read_image
from rigcal.calib.tracking import BoardTracker, window_of

#: the tracked corners may differ from the full detection's by the sub-pixel refinement's float32
#: rounding (6e-5 px on these frames); 0.05 px is far below the detector's noise (0.1 px)
TOL_PX = 0.05


@pytest.fixture(scope="module")
def sweep():
    """The shared small session's turntable sweep (8 poses, 640×400 ChArUco), per camera in pose order."""
    from rigcal.testing.report_sessions import shared_session

    s = shared_session(0.0)
    frames = {c: [read_image(p) for p in sorted(Path(s["session"], "frames", c).glob("*.png"))]
              for c in ("cam0", "cam1")}
    return s["world"].target, frames


def _assert_same(d, ref) -> None:
    assert np.array_equal(d.ids, ref.ids) and len(ref) > 40
    assert np.max(np.abs(d.q - ref.q)) <= TOL_PX
    assert np.array_equal(d.p_board, ref.p_board)


def test_tracked_corners_are_the_full_detections_along_a_sweep(sweep):
    target, frames = sweep
    for cam, images in frames.items():
        tracker = BoardTracker(target)
        modes = []
        for image in images:
            _assert_same(tracker.detect(image), detect(target, image))
            modes.append(tracker.mode)
        assert modes[0] in ("coarse", "full") and modes[1:] == ["window"] * (len(images) - 1), (cam, modes)
        # the windows are much smaller than the frame: what makes tracking cheaper
        x0, y0, x1, y1 = window_of(tracker.last.q, images[-1].shape)
        assert (x1 - x0) * (y1 - y0) < 0.7 * images[-1].size


def test_a_lost_board_is_found_again_by_a_full_search(sweep):
    target, frames = sweep
    images = frames["cam0"]
    tracker = BoardTracker(target)
    tracker.detect(images[0])
    blank = np.random.default_rng(0).normal(96, 2, images[0].shape).clip(0, 255).astype(np.uint8)
    assert len(tracker.detect(blank)) == 0 and tracker.last is None and tracker.mode in ("coarse", "full")
    again = tracker.detect(images[5])
    assert tracker.mode in ("coarse", "full")
    _assert_same(again, detect(target, images[5]))
    # a board moved beyond the window (here: the window of another frame's board) is searched whole
    tracker.last = type(again)(again.ids[:4], again.q[:4] * 0.1, again.p_board[:4])
    _assert_same(tracker.detect(images[5]), detect(target, images[5]))
    assert tracker.mode in ("coarse", "full")


def test_live_measures_on_the_board_region_equal_the_whole_frames(sweep):
    from rigcal.app.capture.gates import edge_sigma_px, exposure_measures, to_gray
    from rigcal.app.gui_state.live import measure

    target, frames = sweep
    for image in frames["cam1"][:4]:
        d = detect(target, image)
        s = measure("cam1", image, d)
        gray = to_gray(image)
        saturated, white, contrast = exposure_measures(gray, d.q)
        assert (s.saturated, s.white_level, s.contrast) == (saturated, white, contrast)
        assert s.edge_sigma_px == edge_sigma_px(gray, d.q)
