"""Our bundle adjustment against cv2.calibrateCamera on identical detections (20 … 1000 views).

Everything is timed side by side in this process, alternately, the faster of two runs of each
kept. ``ours_s`` is :func:`rigcal.calib.rig_from_boards.calibrate_rig` from the detections (Zhang's
start and every view's pose from the same homographies, batched; the bundle with σ and
covariance of the intrinsics); ``opencv_s`` is
``cv2.calibrateCamera`` (its own start and Levenberg–Marquardt, no σ), ``time_ratio`` theirs.
``opencv_sigma_s`` is ``cv2.calibrateCameraExtended``, which gives stdDeviations by inverting
the whole (9 + 6V)² normal matrix (cubic in the views: 20 s at 400 views), so it is run up to
:data:`EXTENDED_UP_TO` views only; σ are compared there. ``start_s`` is our start alone,
``bundle_s`` / ``sparse_bundle_s`` the bundle alone from that start with the structured solver
(poses eliminated by a Schur complement) and with the previous general sparse solver (up to
:data:`SPARSE_UP_TO` views); ``schur_vs_sparse_*`` how far apart their optima are. Absolute
times depend on the machine and its load; the ratios, measured side by side, are what to read.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rigcal.calib.bundle import BoardObservation, BundleResult, bundle_adjust
from rigcal.calib.geometry import T_from_rvec_tvec, transform_points
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import (
    CalibrationOptions,
    calibrate_rig,
    initial_model,
    initial_poses,
    planar_homographies,
)

SIZE = (1280, 800)
VIEWS = (20, 100, 400, 1000)
#: the general sparse solver is timed up to this many views (beyond, it takes tens of seconds)
SPARSE_UP_TO = 400
#: cv2.calibrateCameraExtended is timed up to this many views (its σ cost grows as the views cubed)
EXTENDED_UP_TO = 100


@dataclass
class Det:
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray


def synthetic_views(n: int, seed: int = 0) -> dict[int, Det]:
    """n views of a 10 × 7 board (30 mm) 0.6–0.9 m away, tilted, 0.3 px noise, in float32 as OpenCV takes it."""
    rng = np.random.default_rng(seed)
    truth = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                                 p1=0.0008, p2=-0.0004, k3=-0.015))
    gx, gy = np.meshgrid(np.arange(10), np.arange(7))
    P = np.c_[gx.ravel() * 0.03, gy.ravel() * 0.03, np.zeros(gx.size)]
    centre = P.mean(axis=0)
    dets = {}
    for v in range(n):
        T = T_from_rvec_tvec(rng.normal(0.0, 0.35, 3), np.zeros(3))
        z = rng.uniform(0.6, 0.9)
        T[:3, 3] = -T[:3, :3] @ centre + np.r_[rng.uniform(-0.28, 0.28) * z, rng.uniform(-0.17, 0.17) * z, z]
        q = truth.project(transform_points(T, P)) + rng.normal(0.0, 0.3, (P.shape[0], 2))
        dets[v] = Det(np.arange(P.shape[0]), q.astype(np.float32).astype(float), P.astype(np.float32).astype(float))
    return dets


CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 500, 1e-16)


def side_by_side(fns: dict[str, Callable[[], Any]], repeat: int = 2) -> tuple[dict[str, float], dict[str, Any]]:
    """Run each function in turn, ``repeat`` rounds; the fastest time of each (s) and its last result."""
    best = {k: float("inf") for k in fns}
    out: dict[str, Any] = {}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            out[k] = fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best, out


def _ours(dets: dict[int, Det]):
    return calibrate_rig({"cam0": dets}, {"cam0": SIZE}, CalibrationOptions(outliers="keep"))


def _opencv(dets: dict[int, Det], sigma: bool = False):
    obj = [d.p_board.astype(np.float32) for d in dets.values()]
    img = [d.q.astype(np.float32) for d in dets.values()]
    if sigma:
        return cv2.calibrateCameraExtended(obj, img, SIZE, None, None, criteria=CRITERIA)
    return cv2.calibrateCamera(obj, img, SIZE, None, None, criteria=CRITERIA)


def _bundle_start(dets: dict[int, Det]):
    """The start calibrate_rig gives its bundle: Zhang's intrinsics, a pose per view."""
    det_list = list(dets.values())
    planar = planar_homographies(det_list)
    m0 = initial_model("pinhole-opencv", {}, SIZE, det_list, planar)
    poses = dict(zip(dets, initial_poses(m0, det_list, planar)))
    obs = [BoardObservation("cam0", v, d.ids, d.q, d.p_board) for v, d in dets.items()]
    return m0, poses, obs


def _bundle(start, solver: str) -> BundleResult:
    m0, poses, obs = start
    return bundle_adjust({"cam0": m0}, {"cam0": np.eye(4)}, poses, obs, outliers="keep", solver=solver)


def run() -> list[dict]:
    rows = []
    for n in VIEWS:
        dets = synthetic_views(n)
        start = _bundle_start(dets)
        fns: dict[str, Callable[[], Any]] = {
            "ours": lambda d=dets: _ours(d),
            "opencv": lambda d=dets: _opencv(d),
            "start": lambda d=dets: _bundle_start(d),
            "bundle": lambda s=start: _bundle(s, "schur"),
        }
        if n <= EXTENDED_UP_TO:
            fns["opencv_sigma"] = lambda d=dets: _opencv(d, sigma=True)
        if n <= SPARSE_UP_TO:
            fns["sparse"] = lambda s=start: _bundle(s, "sparse")
        t, out = side_by_side(fns)
        cal, ref = out["ours"], out["opencv"]
        rms, K, dist = ref[0], ref[1], ref[2].ravel()
        cam = cal.cameras["cam0"]
        names = list(cam.model.param_names)
        ours = cam.model.params
        want = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist[:5]]
        sig = np.array([cam.sigma[k] for k in names])
        row = {
            "bench": "bundle vs cv2.calibrateCamera",
            "views": n,
            "ours_s": t["ours"],
            "opencv_s": t["opencv"],
            "time_ratio": t["ours"] / t["opencv"],
            "opencv_sigma_s": t.get("opencv_sigma", "not run"),
            "time_ratio_sigma": t["ours"] / t["opencv_sigma"] if "opencv_sigma" in t else "",
            "start_s": t["start"],
            "bundle_s": t["bundle"],
            "bundle_ratio": t["bundle"] / t["opencv"],
            "sparse_bundle_s": t.get("sparse", "not run"),
            "max_rel_param_diff": float(np.max(np.abs(ours - want) / np.maximum(np.abs(want), 1e-12))),
            "max_param_diff_sigma": float(np.max(np.abs(ours - want) / sig)),
            "rms_diff_px": abs(cal.residuals.rms_px - rms),
        }
        if "opencv_sigma" in out:
            sd = out["opencv_sigma"][5].ravel()
            sig_cv = np.r_[sd[:4], sd[4:9]]
            row["max_rel_sigma_diff"] = float(np.max(np.abs(sig - sig_cv) / sig_cv))
        if "sparse" in out:
            a, b = out["bundle"], out["sparse"]
            pa, pb = a.models["cam0"].params, b.models["cam0"].params
            sb = np.array([b.sigma["cam0"][k] for k in names])
            row["schur_vs_sparse_rel"] = float(np.max(np.abs(pa - pb) / np.maximum(np.abs(pb), 1e-12)))
            row["schur_vs_sparse_sigma"] = float(np.max(np.abs(pa - pb) / sb))
            row["schur_vs_sparse_rms_px"] = abs(a.rms_total_px - b.rms_total_px)
        rows.append(row)
    return rows
