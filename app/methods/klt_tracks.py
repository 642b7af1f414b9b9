"""KLT tracks for self-calibration: corners followed left→right at every position and through the
left images from one position to the next (pyramidal Lucas–Kanade, OpenCV).

What the paper's stereo tracker does (seed 001 §VI-B, Fig. 1 bottom): interest points are
detected in the left image, matched into the right image of the same position, and tracked over
time. Every Lucas–Kanade step is checked forwards and backwards: a point counts only when
tracking it back lands within ``FB_TOLERANCE_PX`` of where it started, so a track that slipped
(occlusion, a large motion between positions, a repeated texture) ends instead of drifting.
New corners are detected at every position away from the carried ones, so the tracks of one
position overlap those of the next.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

#: Largest forward-backward disagreement (pixels) of an accepted Lucas–Kanade step.
FB_TOLERANCE_PX = 0.5
#: Corners detected per position (Shi–Tomasi), and their least distance apart (pixels).
MAX_CORNERS = 1500
MIN_DISTANCE_PX = 8
_LK = {"winSize": (21, 21), "maxLevel": 5,
       "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)}


def track_checked(a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) of image ``a`` followed into image ``b``: their positions (N, 2) and whether
    each passed the forward-backward check (N,) bool."""
    if pts.shape[0] == 0:
        return pts.reshape(0, 2), np.zeros(0, dtype=bool)
    p0 = pts.astype(np.float32).reshape(-1, 1, 2)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **_LK)
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **_LK)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1)
    ok &= np.linalg.norm((pb - p0).reshape(-1, 2), axis=1) < FB_TOLERANCE_PX
    h, w = b.shape[:2]
    q = p1.reshape(-1, 2).astype(float)
    ok &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return q, ok


def new_corners(img: np.ndarray, avoid: np.ndarray) -> np.ndarray:
    """Shi–Tomasi corners (M, 2), refined to sub-pixel, at least MIN_DISTANCE_PX from ``avoid``."""
    mask = np.full(img.shape[:2], 255, np.uint8)
    for x, y in np.asarray(avoid, float).reshape(-1, 2):
        cv2.circle(mask, (int(round(x)), int(round(y))), MIN_DISTANCE_PX, 0, -1)
    c = cv2.goodFeaturesToTrack(img, MAX_CORNERS, 0.01, MIN_DISTANCE_PX, mask=mask, blockSize=7)
    if c is None:
        return np.zeros((0, 2))
    c = cv2.cornerSubPix(img, c.astype(np.float32), (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01))
    return c.reshape(-1, 2).astype(float)


def klt_tracks(left: Sequence[np.ndarray], right: Sequence[np.ndarray]
               ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per position k of grey images ``left[k]``, ``right[k]`` (uint8): track ids (N,) and their
    left and right pixels (N, 2) — the tracks seen in both images there."""
    if len(left) != len(right):
        raise ValueError(f"{len(left)} left but {len(right)} right images")
    out = []
    ids = np.zeros(0, np.int64)
    q = np.zeros((0, 2))
    next_id = 0
    for k, (L, R) in enumerate(zip(left, right, strict=True)):
        if k > 0:
            q, ok = track_checked(left[k - 1], L, q)
            ids, q = ids[ok], q[ok]
        fresh = new_corners(L, q)
        ids = np.concatenate([ids, np.arange(next_id, next_id + fresh.shape[0])])
        next_id += fresh.shape[0]
        q = np.concatenate([q, fresh])
        qr, ok = track_checked(L, R, q)
        out.append((ids[ok], q[ok], qr[ok]))
    return out
