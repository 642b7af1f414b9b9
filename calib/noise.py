"""The corner detector's own noise level, estimated from the detections alone.

A board's corners lie on rows and columns; the image of the board is a smooth map (projection
and lens distortion), so along a row the third finite difference of four corner pixels (for
equal steps ``d = (−q₀ + 3q₁ − 3q₂ + q₃) / √20``; for unequal steps, as Zhang's squares, the
unit combination orthogonal to 1, x and x²) removes everything up to the map's quadratic term
and leaves the detector's noise: for independent noise of σ per pixel coordinate,
``Var d = σ²``. The
estimate is robust (the median of ``d²``, against the median 0.4549 of χ²₁), so a few bad corners
do not raise it, and it needs no camera model: it is the yardstick a fit's residual is held to
(``calib/assess.py``, check ``fit``). What is left of the map's cubic term over three squares
raises the estimate slightly (a lenient yardstick; it is far below the residual of a model that
cannot fit the lens).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: the median of χ² with one degree of freedom
_MEDIAN_CHI2_1 = 0.45493642311957283
#: fewer third differences than this give no estimate (the median of d² is too rough)
MIN_SAMPLES = 12


@dataclass(frozen=True)
class NoiseEstimate:
    """``sigma_px``: the detector's noise per pixel coordinate (NaN when the corners form no
    runs of four lattice neighbours); ``samples``: how many third differences it rests on."""

    sigma_px: float
    samples: int

    @property
    def known(self) -> bool:
        return bool(np.isfinite(self.sigma_px)) and self.samples >= MIN_SAMPLES


def lattice_indices(p_plane: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The rank of each point (N, 2) of one plane of a target (N, 2) among the plane's distinct
    x and y values, and those values ((N, 2) again: each point's own x and y); None when the points
    do not lie on rows and columns (fewer distinct values than a grid of them would have)."""
    p = np.asarray(p_plane, dtype=float).reshape(-1, 2)
    if p.shape[0] < 4:
        return None
    span = float(np.ptp(p, axis=0).max())
    if not span > 0:
        return None
    # the rows and columns of targets run along their coordinate axes
    key = np.round(p / (span * 1e-6)).astype(np.int64)
    ranks = np.empty_like(key)
    for a in (0, 1):
        _, ranks[:, a] = np.unique(key[:, a], return_inverse=True)
    if (ranks[:, 0].max() + 1) * (ranks[:, 1].max() + 1) > 4 * p.shape[0]:
        return None  # scattered points, not a grid
    return ranks, p


def _planes(p: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The target's planes normal to a coordinate axis: (point mask, the in-plane coordinates).
    A board is the one plane z = 0; a calibration object of several faces has several."""
    for axis in (2, 0, 1):
        level = np.round(p[:, axis], 9)
        values, counts = np.unique(level, return_counts=True)
        keep = [v for v, n in zip(values, counts) if n >= 4]
        if not keep or sum(counts[np.isin(values, keep)]) < 0.5 * p.shape[0]:
            continue
        other = [a for a in range(3) if a != axis]
        return [((level == v), p[level == v][:, other]) for v in keep]
    return []


def _weights(x: np.ndarray) -> np.ndarray:
    """The unit vector (4,) orthogonal to 1, x and x² at the four positions ``x``: its dot product
    with four samples of a smooth map removes the map up to its quadratic term (for equal steps
    it is (−1, 3, −3, 1) / √20, the third difference)."""
    t = (x - x.mean()) / max(float(np.ptp(x)), 1e-300)
    V = np.vstack([np.ones(4), t, t * t])
    w = np.linalg.svd(V)[2][-1]
    return w / np.linalg.norm(w)


def third_differences(views: Iterable[tuple[tuple[np.ndarray, np.ndarray], np.ndarray]]) -> np.ndarray:
    """Normalised third differences (M, 2) along both lattice axes, for views given as
    ((ranks (N, 2), board coordinates (N, 2)), pixels (N, 2)): four neighbours in a row or column
    (a step of one rank, or two for staggered grids), each a sample of σ per coordinate."""
    out: list[np.ndarray] = []
    for (ranks, xy), q in views:
        where = {(int(a), int(b)): i for i, (a, b) in enumerate(ranks)}
        for step in (1, 2):
            found: list[np.ndarray] = []
            for axis in (0, 1):
                delta = (step, 0) if axis == 0 else (0, step)
                for (a, b), i0 in where.items():
                    chain = [i0]
                    for k in (1, 2, 3):
                        j = where.get((a + k * delta[0], b + k * delta[1]))
                        if j is None:
                            break
                        chain.append(j)
                    if len(chain) == 4:
                        found.append(_weights(xy[chain, axis]) @ q[chain])
            if found:
                out.extend(found)
                break
    return np.array(out, dtype=float).reshape(-1, 2)


def detector_noise(views: Mapping[Any, Any]) -> NoiseEstimate:
    """The noise estimate of one camera's detections (view -> an object with ``q`` (N, 2) pixels
    and ``p_board`` (N, 3) board points, as :class:`rigcal.calib.detect.Detection`)."""
    pairs = []
    for det in views.values():
        if det is None:
            continue
        q = np.asarray(det.q, dtype=float).reshape(-1, 2)
        p = np.asarray(det.p_board, dtype=float).reshape(-1, 3)
        if q.shape[0] != p.shape[0]:
            continue
        for on, p2 in _planes(p):
            lat = lattice_indices(p2)
            if lat is not None:
                pairs.append((lat, q[on]))
    d = third_differences(pairs)
    d = d[np.all(np.isfinite(d), axis=1)]
    if d.shape[0] == 0:
        return NoiseEstimate(float("nan"), 0)
    sigma = float(np.sqrt(np.median(d.ravel() ** 2) / _MEDIAN_CHI2_1))
    return NoiseEstimate(sigma, int(d.shape[0]))
