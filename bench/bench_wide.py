"""Wide-angle calibration on 200° lenses (corners past 90°): the z-scores of every wide model
against its own truth over 20 seeds, mono and stereo, and Mei's model against
``cv2.omnidir.calibrate`` on the same corners (same optimum, time ratio).

Corners are exact projections plus N(0, 0.05²) px per coordinate (``testing/wide_sessions.py``).
A calibration whose σ are right gives z = (estimate − truth) / σ of unit spread: the table
gives the spread over every parameter and seed, which should lie in [0.7, 1.4], and the share
beyond 3 (0.27 % for a unit normal).

``python -m bench.bench_wide [zscores|omnidir]`` prints one table; ``run()`` returns both.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.testing.wide_sessions import wide_corner_views

from .common import markdown_table

MODELS = ("kannala-brandt", "omnidir", "double-sphere", "eucm")
SEEDS = 20
NOISE_PX = 0.05
VIEWS = 24


def zscores(seeds: int = SEEDS) -> list[dict[str, Any]]:
    rows = []
    for kind in MODELS:
        for stereo in (False, True):
            z, rms_ratio, seconds, skipped, failed = [], [], [], 0, []
            for seed in range(seeds):
                truth, dets, sizes = wide_corner_views(kind, VIEWS, stereo=stereo, seed=seed, noise_px=NOISE_PX)
                t0 = time.perf_counter()
                try:
                    cal = calibrate_rig(dets, sizes, CalibrationOptions(model=kind, outliers="keep"))
                except Exception as e:  # a seed that fails is counted and named, not hidden
                    failed.append(f"{seed}: {type(e).__name__}")
                    continue
                seconds.append(time.perf_counter() - t0)
                skipped += len(cal.extra.get("skipped_views", []))
                for c, r in cal.cameras.items():
                    z += [(r.model.param(n) - truth.models[c].param(n)) / s for n, s in r.sigma.items()]
                n = cal.residuals.points
                p = (sum(len(r.sigma) for r in cal.cameras.values()) + 6 * cal.residuals.views
                     + 6 * (len(cal.cameras) - 1))
                rms_ratio.append(cal.residuals.rms_px / (NOISE_PX * np.sqrt(2.0 * (2 * n - p) / (2 * n))))
            za = np.abs(np.array(z))
            spread = float(np.std(z)) if z else float("nan")
            rows.append({
                "model": kind, "rig": "stereo" if stereo else "mono", "seeds": seeds - len(failed),
                "z_mean": float(np.mean(z)) if z else float("nan"), "z_std": spread,
                "z_std_in_0.7_1.4": bool(0.7 <= spread <= 1.4),
                "share_abs_z_over_3": float(np.mean(za > 3)) if z else 0.0,
                "max_abs_z": float(za.max()) if z else float("nan"),
                "rms_over_noise_median": float(np.median(rms_ratio)) if rms_ratio else float("nan"),
                "views_skipped": skipped, "failed_seeds": "; ".join(failed) or "none",
                "seconds_median": float(np.median(seconds)) if seconds else float("nan"),
            })
    return rows


def omnidir(seeds: int = 5) -> list[dict[str, Any]]:
    """Ours and ``cv2.omnidir.calibrate`` (CALIB_FIX_SKEW) on the views OpenCV keeps, in one process."""
    import cv2

    rows = []
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-12)
    for seed in range(seeds):
        _, dets, sizes = wide_corner_views("omnidir", 20, seed=seed, noise_px=NOISE_PX)
        d = {k: v for k, v in dets["cam0"].items() if len(v) >= 6}
        keys = list(d)
        obj = [d[k].p_board.reshape(1, -1, 3) for k in keys]
        img = [d[k].q.reshape(1, -1, 2) for k in keys]
        t0 = time.perf_counter()
        try:
            _, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, sizes["cam0"], None, None, None,
                                                                   cv2.omnidir.CALIB_FIX_SKEW, criteria)
        except cv2.error as e:
            rows.append({"seed": seed, "opencv": f"failed: {str(e).splitlines()[0][:80]}"})
            continue
        t_cv2 = time.perf_counter() - t0
        used = [keys[i] for i in idx.ravel()]
        cost_cv2 = 0.0
        for i, r, t in zip(idx.ravel(), rvecs, tvecs):
            q, _ = cv2.omnidir.projectPoints(obj[i], r, t, K, float(xi.ravel()[0]), D)
            cost_cv2 += float(np.sum((q.reshape(-1, 2) - img[i].reshape(-1, 2)) ** 2))
        t0 = time.perf_counter()
        cal = calibrate_rig({"cam0": {k: d[k] for k in used}}, sizes,
                            CalibrationOptions(model="omnidir", outliers="keep"))
        t_ours = time.perf_counter() - t0
        cost_ours = cal.residuals.rms_px**2 * cal.residuals.points
        m, sigma = cal.cameras["cam0"].model, cal.cameras["cam0"].sigma
        theirs = dict(xi=float(xi.ravel()[0]), fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2],
                      **dict(zip(("k1", "k2", "p1", "p2"), D.ravel())))
        worst = max(abs(theirs[n] - m.param(n)) / s for n, s in sigma.items())
        rows.append({
            "seed": seed, "views_opencv_kept": len(used), "of": len(keys),
            "cost_opencv_over_ours": cost_cv2 / cost_ours,
            "max_param_difference_sigma": worst, "same_optimum": bool(worst < 0.1),
            "time_ours_over_opencv": t_ours / t_cv2,
        })
    return rows


def run() -> dict[str, list[dict[str, Any]]]:
    return {"z-scores against the truth (20 seeds)": zscores(), "omnidir against cv2.omnidir.calibrate": omnidir()}


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else ""
    if which in ("", "zscores"):
        print(markdown_table(zscores()))
    if which in ("", "omnidir"):
        print(markdown_table(omnidir()))
