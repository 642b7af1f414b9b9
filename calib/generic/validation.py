"""Turntable validation of a generic calibration (seed 002 §5, Table 4).

A grid on a turntable is imaged at several turntable positions. With the calibrated rays
fixed, each image's grid pose is estimated (generalised 3-point pose in RANSAC, refined on
the inliers — the step of §2.2); every grid point then moves on a circle, and the RMS of the
least-squares circle fits (``calib/turntable.py``), relative to the scene size, measures how
well the calibration predicts poses. Central and non-central calibrations of one camera are
compared this way in Table 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..turntable import validate_turntable
from .calibrate import GenericCalibration
from .matches import GenericInputError, GridView, scene_size
from .pose import ransac_pose


def pose_grid(cal: GenericCalibration, grid: GridView, rng: np.random.Generator, *,
              min_rays: int = 8) -> np.ndarray:
    """T_ref_grid (4x4) of a grid image not used in the calibration, from the calibrated rays."""
    ok = np.all(np.isfinite(cal.directions[grid.pixel]), axis=1)
    if cal.centre is None:
        ok &= np.all(np.isfinite(cal.origins[grid.pixel]), axis=1)
    if ok.sum() < min_rays:
        raise GenericInputError(
            f"grid {grid.name!r}: {int(ok.sum())} of its pixels are calibrated; posing it needs {min_rays}"
        )
    px = grid.pixel[ok]
    A = np.broadcast_to(cal.centre, (px.size, 3)) if cal.centre is not None else cal.origins[px]
    # the new image's matches are as noisy as the calibration's, and a non-central line through
    # few points is less certain than its bundle RMS says: a generous gate, then refinement
    thr = max(5.0 * cal.rms_m, 2e-3 * cal.scene_size_m)
    return ransac_pose(np.asarray(A), cal.directions[px], grid.points3()[ok], rng, threshold=thr).T


@dataclass
class CircleValidation:
    """Circle-fit RMS (m and % of the scene size) of a turntable sequence, and the poses used."""

    rms_m: float
    rms_percent: float
    scene_size_m: float
    poses: list[np.ndarray]


def turntable_circles(cal: GenericCalibration, grids: list[GridView], commanded_deg: np.ndarray,
                      p_grid: np.ndarray, rng: np.random.Generator | int = 0) -> CircleValidation:
    """Pose every turntable image with ``cal`` and fit circles to the grid points ``p_grid``
    (M, 3), metres on the grid; Table 4's figure is ``rms_percent``."""
    rng = np.random.default_rng(rng)
    poses = [pose_grid(cal, g, rng) for g in grids]
    v = validate_turntable(poses, p_grid, np.radians(np.asarray(commanded_deg, float)))
    X = np.concatenate([p_grid @ T[:3, :3].T + T[:3, 3] for T in poses])
    size = scene_size(X)
    return CircleValidation(float(v.circle_rms_m), 100.0 * float(v.circle_rms_m) / size, size, poses)
