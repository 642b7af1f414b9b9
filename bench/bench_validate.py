"""``make bench`` rows for validation: projection difference and uncertainty against the same
computations done with OpenCV (``cv2.undistortPoints`` / ``cv2.projectPoints`` and its
Jacobian) on the same inputs, and the turntable validation of a simulated sweep.

Each row gives our time, OpenCV's, their ratio and the largest disagreement (best of
``repeats`` runs in this process).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from rigcal.calib.compare import PixelGrid, projection_difference
from rigcal.calib.geometry import make_T, rotation_from_rvec
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.uncertainty import ParameterCovariance, projection_uncertainty

from .common import best_time

NAMES = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]


def _pinhole(**changes: float) -> PinholeOpenCV:
    v = {"fx": 1050.0, "fy": 1049.0, "cx": 642.7, "cy": 398.2, "k1": -0.121, "k2": 0.052, "p1": 3.1e-4,
         "p2": -2.2e-4, "k3": -0.011}
    v.update(changes)
    return PinholeOpenCV.from_values((1280, 800), v)


def _dist(m: PinholeOpenCV) -> np.ndarray:
    return np.array([m.param(n) for n in NAMES[4:]])


def difference_row(repeats: int) -> dict:
    a, b = _pinhole(), _pinhole(k1=-0.118, fx=1051.0)
    grid = PixelGrid.over(a.image_size, 8.0)
    q = grid.points()
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

    def opencv() -> np.ndarray:
        xn = cv2.undistortPoints(q.reshape(-1, 1, 2), a.K(), _dist(a), None, None, None, crit).reshape(-1, 2)
        p = np.column_stack([xn, np.ones(len(xn))])
        qb, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), b.K(), _dist(b))
        return np.linalg.norm(qb.reshape(-1, 2) - q, axis=1)

    t_ours, ours = best_time(lambda: projection_difference(a, b, fit="none", grid_step_px=8.0), repeats)
    t_cv, ref = best_time(opencv, repeats)
    return {"row": f"projection difference, no fit, {q.shape[0]} pixels", "ours_s": t_ours, "opencv_s": t_cv,
            "ratio": t_ours / t_cv, "max_abs_diff": float(np.nanmax(np.abs(ours.diff_px.ravel() - ref)))}


def uncertainty_row(repeats: int) -> dict:
    m = _pinhole()
    rng = np.random.default_rng(0)
    A = rng.normal(size=(9, 9)) * np.array([0.2, 0.2, 0.4, 0.3, 3e-3, 5e-2, 6e-5, 1e-4, 0.2])
    cov = ParameterCovariance(NAMES, A @ A.T, {})
    u = projection_uncertainty(m, cov, mode="rig", distance_m=1.0, grid_step_px=8.0)
    q = u.grid.points()
    _, d = m.unproject(q)

    def opencv() -> np.ndarray:
        _, jac = cv2.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), m.K(), _dist(m))
        J = jac[:, 6:15].reshape(-1, 2, 9)
        return np.einsum("nai,ij,nbj->nab", J, cov.matrix, J)

    t_ours, ours = best_time(lambda: projection_uncertainty(m, cov, mode="rig", distance_m=1.0,
                                                            grid_step_px=8.0), repeats)
    t_cv, ref = best_time(opencv, repeats)
    rel = np.abs(ours.cov_px.reshape(-1, 2, 2) - ref).max() / np.abs(ref).max()
    return {"row": f"projection covariance J Σ Jᵀ, {q.shape[0]} pixels", "ours_s": t_ours, "opencv_s": t_cv,
            "ratio": t_ours / t_cv, "max_rel_diff": float(rel)}


def turntable_row(repeats: int) -> dict:
    from rigcal.calib.turntable import validate_turntable
    from rigcal.drivers.sim.world import turntable_stereo_world

    world = turntable_stereo_world()
    commanded = np.arange(-50.0, 50.1, 5.0)
    true = commanded + 0.1 * np.arange(len(commanded))  # 0.1 deg over-travel per move
    rng = np.random.default_rng(1)
    poses = [make_T(rotation_from_rvec(rng.normal(0, 1e-4, 3)), rng.normal(0, 1e-4, 3)) @ world.T_rig_board(a)
             for a in true]
    p = world.target.corners()[1]
    t, tv = best_time(lambda: validate_turntable(poses, p, np.radians(commanded)), repeats)
    cos = min(1.0, abs(float(tv.axis.direction @ world.T_rig_stage[:3, 2])))
    return {"row": f"turntable validation, {len(poses)} poses x {len(p)} points", "ours_s": t,
            "overtravel_deg": math.degrees(tv.overtravel_rad), "circle_rms_percent": tv.circle_rms_percent,
            "axis_error_deg": math.degrees(math.acos(cos))}


def run(repeats: int = 3) -> list[dict]:
    return [difference_row(repeats), uncertainty_row(repeats), turntable_row(repeats)]


if __name__ == "__main__":
    from .common import markdown_table

    print(markdown_table(run()))
