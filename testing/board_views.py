"""Synthetic views of a chessboard through a known camera, aimed over a chosen share of the image,
with Gaussian corner noise: the verdict's tests and its σ study (``bench/bench_verdict_sigma.py``)."""

from __future__ import annotations

import numpy as np

from rigcal.calib.detect import Detection
from rigcal.calib.geometry import T_from_rvec_tvec
from rigcal.calib.models.pinhole import PinholeOpenCV

SIZE = (640, 480)
#: the camera of the views: k1 and k2, no k3, no tangential terms
TRUTH = PinholeOpenCV(SIZE, np.array([500.0, 502.0, 321.0, 238.0, -0.25, 0.08, 0.0, 0.0, 0.0]))
COLS, ROWS, SQUARE = 10, 7, 0.03
GRID = np.array([[i * SQUARE, j * SQUARE, 0.0] for j in range(ROWS) for i in range(COLS)])
CENTRE = GRID.mean(axis=0)


def board_views(model, *, n: int, spread: float, noise_px: float, seed: int,
                distance_m: float = 0.55) -> dict[str, dict[str, Detection]]:
    """``{"cam0": {view: Detection}}``: ``n`` views of the 10 × 7 board (30 mm squares) with its
    centre aimed at pixels spread over ``spread`` of the image (1: the whole image, 0.2: its
    centre), tilted up to 35°, ``distance_m`` away (± 15 %); corners outside the image dropped
    (a view keeps 20 at least); noise ``noise_px`` per coordinate."""
    rng = np.random.default_rng(seed)
    w, h = model.image_size
    out = {}
    for k in range(n * 4):
        if len(out) == n:
            break
        target = np.array([(w - 1) / 2, (h - 1) / 2]) + spread * (rng.uniform(-0.5, 0.5, 2) * [w, h])
        ray = model.unproject(target[None])[1][0]
        rv = np.radians(rng.uniform(-35, 35, 3)) * [1, 1, 0.3]
        T = T_from_rvec_tvec(rv, np.zeros(3))
        T[:3, 3] = ray / ray[2] * distance_m * rng.uniform(0.85, 1.15) - T[:3, :3] @ CENTRE
        p = GRID @ T[:3, :3].T + T[:3, 3]
        q = model.project(p)
        keep = np.all(np.isfinite(q), axis=1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (
            q[:, 1] <= h - 1)
        if keep.sum() < 20:
            continue
        qn = q[keep] + rng.normal(0.0, noise_px, (int(keep.sum()), 2))
        out[f"{k:03d}"] = Detection(np.flatnonzero(keep).astype(np.int64), qn, GRID[keep])
    return {"cam0": out}
