"""Detection that follows the board from frame to frame, for live views.

A full detection searches the whole image; in a live view the board is where it was a frame ago,
give or take its motion. :class:`BoardTracker` therefore detects

1. in a *search window* around the last detection: the bounding box of the whole board's
   corners where the last detection's homography (board plane -> pixels) puts them (so a board
   seen in part is searched whole), grown by :data:`WINDOW_GROWTH` of its size plus
   :data:`WINDOW_MARGIN_PX`, which holds the markers and squares beyond the outer corners and the
   motion between frames; the corners are shifted back by the window's origin;
2. when there is no last detection or the window lost the board (fewer than
   :data:`KEEP_FRACTION` of its corners found again): a *downscaled first pass* on the image
   halved (:data:`COARSE_SCALE`), whose corners give the window of a full-resolution detection;
3. when the coarse pass finds nothing: the full image at full resolution.

Every corner comes from the full-resolution detector on full-resolution pixels (a window is a
view of the image, not a resampled copy), so a window that holds the whole board gives the
corners of the full detection: sub-pixel refinement only reads a few pixels around each corner.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .detect import Detection, detect
from .targets import Target

#: the search window: the last corners' bounding box grown by this fraction of its size on every
#: side (an 11 × 8 ChArUco's outer squares lie one square, a tenth of the box, beyond its corners)
WINDOW_GROWTH = 0.25
#: and by this many pixels (sub-pixel windows, and motion of a board that fills little of the image)
WINDOW_MARGIN_PX = 32
#: the window keeps the board when it finds at least this fraction of the last detection's corners
KEEP_FRACTION = 0.5
#: the downscaled first pass works on the image resized by this factor
COARSE_SCALE = 0.5

Detector = Callable[[Target, np.ndarray], Detection]


def _default_detector(target: Target, image: np.ndarray) -> Detection:
    return detect(target, image)


def window_of(q: np.ndarray, shape: tuple[int, ...], growth: float = WINDOW_GROWTH,
              margin_px: float = WINDOW_MARGIN_PX) -> tuple[int, int, int, int]:
    """The search window (x0, y0, x1, y1), end exclusive, around corners ``q`` (N, 2) px in an
    image of ``shape`` (H, W, …), clipped to the image."""
    lo, hi = q.min(axis=0), q.max(axis=0)
    pad = growth * (hi - lo) + margin_px
    h, w = shape[:2]
    # an even origin: OpenCV's ChArUco corners on a window at an odd offset differed from the
    # whole image's by up to 0.43 px (one corner in a thousand on the simulator's frames), at an
    # even one by its float32 rounding only
    x0, y0 = (max(int(np.floor(v)) // 2 * 2, 0) for v in lo - pad)
    x1, y1 = int(min(np.ceil(hi[0] + pad[0]) + 1, w)), int(min(np.ceil(hi[1] + pad[1]) + 1, h))
    return x0, y0, x1, y1


def _shifted(d: Detection, x0: int, y0: int) -> Detection:
    if not len(d):
        return d
    fields = dict(d.__dict__)
    fields["q"] = d.q + np.array([x0, y0], dtype=np.float64)
    return Detection(**fields)


class BoardTracker:
    """Detects ``target`` frame after frame, searching where the board was (see the module text).

    ``detector(target, image) -> Detection`` is the full-resolution detector (default
    :func:`~rigcal.calib.detect.detect`). ``mode`` says how the last frame was searched:
    ``"window"``, ``"coarse"`` (downscaled first pass, then its window), ``"full"`` or ``""``.
    """

    def __init__(self, target: Target, detector: Detector | None = None) -> None:
        self.target = target
        self.detector = detector or _default_detector
        self.last: Detection | None = None
        self.mode = ""

    def reset(self) -> None:
        """Forget the board: the next frame is searched whole."""
        self.last, self.mode = None, ""

    def _board_pixels(self, d: Detection, q: np.ndarray) -> np.ndarray:
        """Where every corner of the board lies when the corners ``d.ids`` are at ``q`` (N, 2) px:
        through their homography, board plane -> pixels (``q`` itself for fewer than 4 corners,
        a non-planar target or a degenerate fit)."""
        import cv2

        p = d.p_board
        if len(q) < 4 or np.ptp(p[:, 2]) > 0:
            return q
        H, _ = cv2.findHomography(p[:, :2], q, 0)
        if H is None or not np.all(np.isfinite(H)):
            return q
        allp = self.target.corners()[1][:, :2]
        x = np.c_[allp, np.ones(len(allp))] @ H.T
        if np.any(x[:, 2] <= 0):  # part of the board behind the camera: the homography says little
            return q
        return np.vstack([q, x[:, :2] / x[:, 2:]])

    def _in_window(self, image: np.ndarray, d: Detection, q: np.ndarray) -> Detection:
        x0, y0, x1, y1 = window_of(self._board_pixels(d, q), image.shape)
        if x1 - x0 < 8 or y1 - y0 < 8:  # the board is predicted off the image
            return Detection.empty()
        return _shifted(self.detector(self.target, image[y0:y1, x0:x1]), x0, y0)

    def detect(self, image: np.ndarray) -> Detection:
        """The target's corners in ``image`` (full-resolution pixels), empty when it is not seen."""
        last = self.last
        if last is not None and len(last):
            d = self._in_window(image, last, last.q)
            if len(d) >= KEEP_FRACTION * len(last):
                self.last, self.mode = d, "window"
                return d
        d = self._search(image)
        self.last = d if len(d) else None
        return d

    def _search(self, image: np.ndarray) -> Detection:
        import cv2

        small = cv2.resize(image, None, fx=COARSE_SCALE, fy=COARSE_SCALE, interpolation=cv2.INTER_AREA)
        coarse = self.detector(self.target, small)
        if len(coarse):
            # a coarse pixel centre u maps to (u + 0.5) / s − 0.5 at full resolution
            d = self._in_window(image, coarse, (coarse.q + 0.5) / COARSE_SCALE - 0.5)
            if len(d) >= len(coarse):
                self.mode = "coarse"
                return d
        self.mode = "full"
        return self.detector(self.target, image)


def tracker_detector(target: Target, detector: Detector | None = None) -> Callable[[Any, np.ndarray], Detection]:
    """A ``detector(target, image)`` callable that tracks ``target`` across the calls (one stream)."""
    tracker = BoardTracker(target, detector)
    return lambda _target, image: tracker.detect(image)
