"""KLT tracks: sub-pixel following of a known image motion, chained ids, and tracks that end."""

from __future__ import annotations

import cv2
import numpy as np

from rigcal.app.methods.klt_tracks import klt_tracks, new_corners, track_checked
from rigcal.drivers.sim.scenes import random_texture


def _shift(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(img, M, img.shape[::-1], flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def test_a_known_sub_pixel_shift_is_followed_to_a_few_hundredths_of_a_pixel():
    img = random_texture(np.random.default_rng(0), (480, 360))
    pts = new_corners(img, np.zeros((0, 2)))
    assert pts.shape[0] > 100
    q, ok = track_checked(img, _shift(img, 7.3, -2.6), pts)
    inner = (pts[:, 0] > 30) & (pts[:, 0] < 450) & (pts[:, 1] > 30) & (pts[:, 1] < 330)
    assert ok[inner].mean() > 0.95
    d = q[ok & inner] - pts[ok & inner] - [7.3, -2.6]
    assert np.median(np.linalg.norm(d, axis=1)) < 0.05


def test_tracks_keep_their_ids_across_positions_and_end_where_the_texture_is_gone():
    rng = np.random.default_rng(1)
    base = random_texture(rng, (480, 360))
    left = [base, _shift(base, 4.0, 1.5)]
    # the second position's left image loses its left half: the tracks there must end
    left[1] = left[1].copy()
    left[1][:, :200] = 128
    right = [_shift(im, -12.0, 0.0) for im in left]
    (ids0, l0, r0), (ids1, l1, r1) = klt_tracks(left, right)
    assert np.allclose(np.median(r0 - l0, axis=0), [-12.0, 0.0], atol=0.05)
    carried = np.intersect1d(ids0, ids1)
    assert carried.size > 50
    i0 = np.searchsorted(ids0, carried)
    i1 = np.searchsorted(ids1, carried)
    assert np.allclose(np.median(l1[i1] - l0[i0], axis=0), [4.0, 1.5], atol=0.05)
    # no carried track lands on the blank half, and the ids new there are fresh
    assert np.all(l1[i1][:, 0] > 190)
    assert set(ids1) - set(carried) and min(set(ids1) - set(carried)) > ids0.max()
