"""Chessboard detection through a 200° fisheye: recall (corners found / visible) and accuracy
(median and 95th-percentile error against the truth projection, px) of each detector, beside
OpenCV's SB finder called raw on the same rendered frames, with the time ratio to it."""

from __future__ import annotations

import time

import cv2
import numpy as np

from rigcal.calib.geometry import transform_points
from rigcal.testing.wide_detection import DETECTORS, detector_figures, render_views

#: boards from the optical axis to 78° off it (their far edge at 103°)
ANGLES = (0.0, 30.0, 45.0, 55.0, 65.0, 72.0, 78.0)


def _raw_sb(model, target, views) -> tuple[int, np.ndarray, float]:
    """OpenCV's SB finder alone (its own sub-pixel estimate): corners found, their errors (each
    matched to the nearest true corner) and the time (s) over all views."""
    _, P = target.corners()
    found, errors, seconds = 0, [], 0.0
    for v in views:
        t0 = time.perf_counter()
        ok, q = cv2.findChessboardCornersSB(v.image, target.inner, flags=cv2.CALIB_CB_NORMALIZE_IMAGE
                                            | cv2.CALIB_CB_ACCURACY)
        seconds += time.perf_counter() - t0
        if not ok:
            continue
        q = np.asarray(q, float).reshape(-1, 2)
        truth = model.project(transform_points(v.T_cam_board, P))
        d = np.linalg.norm(q[:, None] - truth[None], axis=-1)
        found += len(q)
        errors.append(d.min(axis=1))
    return found, np.concatenate(errors) if errors else np.zeros(0), seconds


def run() -> list[dict]:
    model, target, views = render_views(ANGLES)
    found, err, t_ref = _raw_sb(model, target, views)
    visible = detector_figures(model, target, views, "auto").visible
    rows = [{"bench": "200° fisheye, 640x640", "detector": "opencv findChessboardCornersSB (raw)",
             "views": len(views), "recall": found / visible, "median_px": float(np.median(err)),
             "p95_px": float(np.percentile(err, 95)), "time_ratio_vs_opencv_sb": 1.0}]
    for method in DETECTORS:
        f = detector_figures(model, target, views, method)
        rows.append({"bench": "200° fisheye, 640x640", "detector": f"rigcal {method}", "views": len(views),
                     "recall": f.recall, "median_px": f.median_px, "p95_px": f.p95_px,
                     "time_ratio_vs_opencv_sb": f.seconds / t_ref})
    return rows
