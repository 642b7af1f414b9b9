"""Wide-angle calibration on 200° lenses (corners past 90°): the z-scores of every wide model
against its own truth over 20 seeds, mono and stereo — on exact corners and on corners detected
in rendered frames — and Mei's model against ``cv2.omnidir.calibrate`` on the same corners (same
optimum, time ratio).

Exact corners are projections plus N(0, 0.05²) px per coordinate (``testing/wide_sessions.py``).
Rendered corners come from frames the simulator draws through a circular 200° lens
(``drivers/sim/wide_lens.py``: blur 0.6 px, read noise 2 grey levels, 480 x 480, 24 views per
seed, a stereo head whose first camera alone is the mono row) and are found by the command line's
detector, calibrated with its outlier rejection; their noise is measured against the truth
projection (σ per coordinate, and the mean radial error, which a detector biased by the lens's
curvature would move off zero). Each lens is fitted with its own model, the one model of the
four that represents it exactly. A calibration whose σ are right gives z = (estimate − truth) / σ
of unit spread: the tables give the spread over every parameter and seed, which should lie in
[0.7, 1.4], and the share beyond 3 (0.27 % for a unit normal); the RMS is set against the RMS
the measured detector noise leaves after the fit's degrees of freedom.

What the rendered study shows beyond the exact one: the detector places the corners of a 200°
lens's compressed squares slightly outwards (the mean radial error grows from 0 on the axis to
some 0.03 px at 75–100° off it; through a pinhole camera the same renderer and detector show
none, and neither the renderer's supersampling, the texture's resolution nor the blur changes
it), so part of its error is systematic: the parameters absorb it (RMS below the noise's
prediction) and a model whose focal length trades against its shape terms (EUCM) carries a bias
of about one σ in f.

``python -m bench.bench_wide [zscores|rendered|omnidir]`` prints one table; ``run()`` returns all.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.calib.geometry import transform_points
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.drivers.sim.wide_lens import camera_pose
from rigcal.testing.wide_sessions import WIDE_TARGET, wide_corner_views, write_wide_images

from .common import markdown_table

MODELS = ("kannala-brandt", "omnidir", "double-sphere", "eucm")
SEEDS = 20
NOISE_PX = 0.05
VIEWS = 24
#: the rendered study's frames: small enough to render and detect 24 views in seconds
RENDER_SIZE = (480, 480)
#: a detected corner further than this (px) from the truth is counted as misplaced, not as noise
OFF_PX = 0.2


def _dof_rms(noise_px: float, n: int, p: int) -> float:
    """The RMS of the residual norm that N(0, noise_px²) per coordinate leaves after a fit of
    ``p`` parameters to ``n`` corners (2n coordinates)."""
    return noise_px * np.sqrt(2.0 * (2 * n - p) / (2 * n))


def rendered_session(kind: str, stereo: bool, seed: int, folder: Path):
    """Render ``VIEWS`` frames (per camera) of a circular 200° ``kind`` lens into ``folder`` and
    detect them as ``rigcal calibrate`` does: (truth, detections[cam][view], image sizes)."""
    from rigcal.app.capture.detections import detect_views, find_images
    from rigcal.calib.targets import load_target

    truth = write_wide_images(folder, kind, VIEWS, stereo=stereo, seed=seed, image_size=RENDER_SIZE)
    views = find_images(str(folder), "left*.png", "right*.png") if stereo else find_images(str(folder))
    dets, sizes = detect_views(load_target(WIDE_TARGET), views, workers=1)
    # the view names of the folder (``view07``, ``left07``) to the truth's view order
    return truth, {c: {v: d for v, d in dv.items() if d is not None and len(d)} for c, dv in dets.items()}, sizes


def _detector_errors(truth, dets) -> np.ndarray:
    """(N, 2) detected minus true corner pixel of every detected corner, and (N,) its radial part."""
    out, radial = [], []
    for c, dv in dets.items():
        m = truth.models[c]
        centre = np.array([m.param("cx"), m.param("cy")])
        for v, d in dv.items():
            k = int("".join(ch for ch in str(v) if ch.isdigit()))
            q = m.project(transform_points(camera_pose(truth.T_rig_cam[c], truth.T_rig_board[k]), d.p_board))
            e = np.asarray(d.q) - q
            u = (q - centre) / np.linalg.norm(q - centre, axis=1, keepdims=True)
            out.append(e)
            radial.append(np.sum(e * u, axis=1))
    return np.concatenate(out), np.concatenate(radial)


class _Tally:
    """The figures of one (model, rig) row of the rendered study, seed by seed."""

    def __init__(self) -> None:
        self.z: list[float] = []
        self.z_of: dict[str, list[float]] = {}
        self.worst = ("", 0.0)
        self.rms: list[float] = []
        self.rms_ratio: list[float] = []
        self.noise: list[float] = []
        self.bias: list[float] = []
        self.off: list[int] = []
        self.views: list[int] = []
        self.angle: list[float] = []
        self.failed: list[str] = []

    def add(self, seed: int, truth, dets, cal) -> None:
        err, radial = _detector_errors(truth, dets)
        # the detector's noise on the corners it places well: a few corners at the rim (their
        # window reaching into the dark beyond the field stop) are off by pixels and the bundle
        # rejects them; they are counted apart
        good = np.linalg.norm(err, axis=1) < OFF_PX
        sigma_det = float(np.sqrt(np.mean(err[good] ** 2)))
        self.noise.append(sigma_det)
        self.bias.append(float(np.mean(radial[good])))
        self.off.append(int((~good).sum()))
        for c, r in cal.cameras.items():
            for n, s in r.sigma.items():
                zi = (r.model.param(n) - truth.models[c].param(n)) / s
                self.z.append(zi)
                self.z_of.setdefault(f"{c} {n}", []).append(zi)
                if abs(zi) > abs(self.worst[1]):
                    self.worst = (f"{c} {n} seed {seed}", zi)
            for d in dets[c].values():
                _, rays = truth.models[c].unproject(np.asarray(d.q))
                self.angle.append(float(np.degrees(np.arccos(np.clip(rays[:, 2], -1, 1))).max()))
        n = cal.residuals.points
        p = sum(len(r.sigma) for r in cal.cameras.values()) + 6 * cal.residuals.views + 6 * (len(cal.cameras) - 1)
        self.rms.append(cal.residuals.rms_px)
        self.rms_ratio.append(cal.residuals.rms_px / _dof_rms(sigma_det, n, p))
        self.views.append(cal.residuals.views)

    def row(self, kind: str, rig: str, seeds: int) -> dict[str, Any]:
        z = np.array(self.z)
        za = np.abs(z)
        spread = float(np.std(z)) if z.size else float("nan")
        nan = float("nan")
        # a bias shows as one parameter's z away from zero over the seeds (its mean's own σ is
        # 1/√seeds): the parameter whose mean is furthest from zero
        means = {k: float(np.mean(v)) for k, v in self.z_of.items()}
        biased = max(means, key=lambda k: abs(means[k])) if means else ""
        return {
            "model": kind, "rig": rig, "seeds": seeds - len(self.failed),
            "views_min": min(self.views) if self.views else 0,
            "corner_angle_max_deg": max(self.angle) if self.angle else nan,
            "z_mean": float(z.mean()) if z.size else nan, "z_std": spread,
            "z_std_in_0.7_1.4": bool(0.7 <= spread <= 1.4),
            "share_abs_z_over_3": float(np.mean(za > 3)) if z.size else 0.0,
            "max_abs_z": float(za.max()) if z.size else nan, "max_abs_z_at": self.worst[0],
            "param_mean_z_furthest": f"{biased} {means[biased]:+.2f}" if biased else "",
            "rms_px_max": max(self.rms) if self.rms else nan,
            "detector_sigma_px": float(np.median(self.noise)) if self.noise else nan,
            "detector_radial_bias_px": float(np.median(self.bias)) if self.bias else nan,
            "corners_off_over_0.2px": sum(self.off),
            "rms_over_noise_median": float(np.median(self.rms_ratio)) if self.rms_ratio else nan,
            "failed_seeds": "; ".join(self.failed) or "none",
        }


def rendered_zscores(seeds: int = SEEDS, models: tuple[str, ...] = MODELS, *, on_row=None) -> list[dict[str, Any]]:
    """The z-score study on corners detected in rendered frames (see the module text). Each seed
    renders one stereo head; the mono row calibrates its first camera's frames alone (the same
    lens and views as a mono session of that seed), the stereo row both. ``on_row`` is called
    with each row as it is done."""
    rows = []
    for kind in models:
        tallies = {"mono": _Tally(), "stereo": _Tally()}
        for seed in range(seeds):
            with tempfile.TemporaryDirectory() as tmp:
                truth, dets, sizes = rendered_session(kind, True, seed, Path(tmp))
            for rig, cams in (("mono", ["cam0"]), ("stereo", ["cam0", "cam1"])):
                d = {c: dets[c] for c in cams}
                try:
                    cal = calibrate_rig(d, {c: sizes[c] for c in cams},
                                        CalibrationOptions(model=kind, outliers="reject"))
                except Exception as e:  # a seed that fails is counted and named, not hidden
                    tallies[rig].failed.append(f"{seed}: {type(e).__name__}: {str(e)[:60]}")
                    continue
                tallies[rig].add(seed, truth, d, cal)
        for rig, t in tallies.items():
            rows.append(t.row(kind, rig, seeds))
            if on_row is not None:
                on_row(rows[-1])
    return rows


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
    return {"z-scores against the truth (20 seeds, exact corners)": zscores(),
            "z-scores against the truth (20 seeds, corners detected in rendered frames)": rendered_zscores(),
            "omnidir against cv2.omnidir.calibrate": omnidir()}


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else ""
    if which in ("", "zscores"):
        print(markdown_table(zscores()))
    if which in ("", "rendered"):
        wanted = tuple(a for a in sys.argv[2:] if a in MODELS) or MODELS
        n_seeds = int(next((a for a in sys.argv[2:] if a.isdigit()), SEEDS))
        print(markdown_table(rendered_zscores(n_seeds, wanted, on_row=lambda r: print(r, flush=True))))
    if which in ("", "omnidir"):
        print(markdown_table(omnidir()))
