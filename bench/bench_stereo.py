"""Stereo calibration against cv2.stereoCalibrate / cv2.fisheye.stereoCalibrate on identical
conjugate corners: RMS, baseline, rotation difference, rectified rows, time ratio.

Two tables: the real data sets (the whole stereo calibration with its quality figures), and the
rig bundle on synthetic pairs (20 and 200): :func:`rigcal.calib.rig_from_boards.calibrate_rig` of two
cameras (each camera alone, then the joint bundle of both, their rig transform and every pose)
against ``cv2.calibrateCamera`` of each camera then ``cv2.stereoCalibrate``, timed side by side
in this process (alternately, the faster of two runs each). ``joint_bundle_s`` is the joint rig
bundle alone within our run. Absolute times depend on the machine's load; read the ratios.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from rigcal.calib.geometry import T_from_rvec_tvec, invert_T, rotation_angle, transform_points
from rigcal.calib.io.stereo_points import read_niftycal_points, read_opencv_fisheye_stereo
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.stereo import calibrate_stereo, conjugate_pairs, opencv_stereo
from rigcal.testing.shared_data import SHARED_DATA

from .bench_bundle import Det, side_by_side
from .common import best_time

PINHOLE5 = {"distortion": ["k1", "k2", "p1", "p2", "k3"]}


def _common_only(dets):
    """Both cameras restricted to their shared corners, so that OpenCV and we see the same input."""
    pairs = conjugate_pairs(dets["cam0"], dets["cam1"])
    from rigcal.calib.detect import Detection

    return {"cam0": {p.view: Detection(p.ids, p.q0, p.p_board) for p in pairs},
            "cam1": {p.view: Detection(p.ids, p.q1, p.p_board) for p in pairs}}, pairs


def _chessboard():
    from rigcal.app.capture.detections import detect_views, find_images
    from rigcal.calib.targets import load_target

    folder = SHARED_DATA / "opencv_stereo_chessboard_9x6"
    dets, sizes = detect_views(load_target("chessboard:10x7:0.030"), find_images(str(folder), "left*.jpg",
                                                                                 "right*.jpg"), method="classic")
    return dets, sizes


def _row(name, dets, sizes, model, fisheye):
    dets, pairs = _common_only(dets)
    opts = CalibrationOptions(model=model, model_options={} if fisheye else PINHOLE5, outliers="keep")
    t_ours, r = best_time(lambda: calibrate_stereo(dets, sizes, opts, holdout_every=0, approaches=False), repeat=2)
    t_cv, cv = best_time(lambda: opencv_stereo(pairs, sizes["cam0"], fisheye=fisheye), repeat=2)
    B_cv = float(np.linalg.norm(cv["T"]))
    return {
        "data": name, "views": len(pairs), "rms_px": r.calibration.residuals.rms_px, "rms_cv_px": cv["rms"],
        "baseline_mm": r.baseline_m * 1e3, "baseline_cv_mm": B_cv * 1e3,
        "rot_diff_deg": float(np.degrees(rotation_angle(r.T_c1_c0[:3, :3] @ cv["R"].T))),
        "row_mean_px": r.quality.row_mean_px, "time_s": t_ours, "time_ratio_cv": t_ours / t_cv,
    }


SIZE = (1280, 800)
RIG_PAIRS = (20, 200)


def synthetic_pairs(n: int, seed: int = 1) -> tuple[dict[str, dict[int, Det]], np.ndarray]:
    """n views of a 10 × 7 board (30 mm) seen by two cameras 120 mm apart, 0.3 px noise, float32;
    and the true T_rig_cam1 (4, 4)."""
    rng = np.random.default_rng(seed)
    m0 = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                              p1=0.0008, p2=-0.0004, k3=-0.015))
    m1 = PinholeOpenCV.from_values(SIZE, dict(fx=995.0, fy=997.0, cx=633.0, cy=405.5, k1=-0.19, k2=0.07,
                                              p1=-0.0005, p2=0.0006, k3=-0.01))
    T_rig_cam1 = T_from_rvec_tvec(np.r_[0.01, -0.04, 0.005], np.r_[0.12, 0.002, -0.001])
    gx, gy = np.meshgrid(np.arange(10), np.arange(7))
    P = np.c_[gx.ravel() * 0.03, gy.ravel() * 0.03, np.zeros(gx.size)]
    centre = P.mean(axis=0)
    dets: dict[str, dict[int, Det]] = {"cam0": {}, "cam1": {}}
    while len(dets["cam0"]) < n:
        T = T_from_rvec_tvec(rng.normal(0.0, 0.3, 3), np.zeros(3))
        z = rng.uniform(0.6, 0.9)
        T[:3, 3] = -T[:3, :3] @ centre + np.r_[0.06 + rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z]
        qs = [m.project(transform_points(Tc, P)) for m, Tc in ((m0, T), (m1, invert_T(T_rig_cam1) @ T))]
        if not all(np.all((q > 0) & (q < np.array(SIZE) - 1)) for q in qs):
            continue  # both cameras see the whole board
        v = len(dets["cam0"])
        for c, q in zip(("cam0", "cam1"), qs):
            q = q + rng.normal(0.0, 0.3, q.shape)
            dets[c][v] = Det(np.arange(P.shape[0]), q.astype(np.float32).astype(float),
                             P.astype(np.float32).astype(float))
    return dets, T_rig_cam1


class _Clock:
    """A trace that notes when calibrate_rig starts the joint refinement and when it is done."""

    def __init__(self) -> None:
        self.marks: dict[str, float] = {}

    def stage(self, name: str, **data: Any) -> None:
        pass

    def scalar(self, name: str, value: float, step: int) -> None:
        pass

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.marks[message] = time.perf_counter()

    def cancelled(self) -> bool:
        return False


def rig_rows() -> list[dict]:
    rows = []
    opts = CalibrationOptions(model_options=PINHOLE5, outliers="keep")
    for n in RIG_PAIRS:
        dets, T_true = synthetic_pairs(n)
        pairs = conjugate_pairs(dets["cam0"], dets["cam1"])
        clock = _Clock()
        t, out = side_by_side({
            "ours": lambda d=dets, k=clock: calibrate_rig(d, {"cam0": SIZE, "cam1": SIZE}, opts, trace=k),
            "opencv": lambda p=pairs: opencv_stereo(p, SIZE),
        })
        cal, cv = out["ours"], out["opencv"]
        T = cal.cameras["cam1"].T_rig_cam  # T_rig_cam1 = T_c0_c1; OpenCV's R, T map camera 0 into camera 1
        T_c1_c0 = invert_T(T)
        diffs, in_sigma = [], []
        for c, K, D in (("cam0", cv["K0"], cv["D0"]), ("cam1", cv["K1"], cv["D1"])):
            cam = cal.cameras[c]
            want = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], D[:5]]
            d = np.abs(cam.model.params - want)
            diffs.append(np.max(d / np.abs(want)))
            in_sigma.append(np.max(d / np.array([cam.sigma[k] for k in cam.model.param_names])))
        rows.append({
            "bench": "rig bundle vs cv2.stereoCalibrate",
            "pairs": n,
            "ours_s": t["ours"],
            "opencv_s": t["opencv"],
            "time_ratio": t["ours"] / t["opencv"],
            "joint_bundle_s": clock.marks["done"] - clock.marks["joint refinement of the rig"],
            "rms_px": cal.residuals.rms_px,
            "rms_diff_px": abs(cal.residuals.rms_px - cv["rms"]),
            "baseline_diff_mm": abs(np.linalg.norm(T[:3, 3]) - np.linalg.norm(cv["T"])) * 1e3,
            "baseline_err_mm": abs(np.linalg.norm(T[:3, 3]) - np.linalg.norm(T_true[:3, 3])) * 1e3,
            "rot_diff_deg": float(np.degrees(rotation_angle(T_c1_c0[:3, :3] @ cv["R"].T))),
            "max_rel_param_diff": float(max(diffs)),
            "max_param_diff_sigma": float(max(in_sigma)),
        })
    return rows


def run() -> dict[str, list[dict]]:
    return {"real data": real_rows(), "rig bundle, synthetic pairs": rig_rows()}


def real_rows() -> list[dict]:
    rows = []
    dets, sizes = _chessboard()
    rows.append(_row("opencv chessboard 9x6", dets, sizes, "pinhole-opencv", False))
    sp = read_opencv_fisheye_stereo(SHARED_DATA / "opencv_fisheye_stereo_points_calib3_JY")
    rows.append(_row("opencv fisheye JY", sp.detections, {"cam0": (1280, 800), "cam1": (1280, 800)},
                     "kannala-brandt", True))
    sp = read_niftycal_points(SHARED_DATA / "niftycal_laparoscope_stereo_points")
    rows.append(_row("niftycal laparoscope", sp.detections, {"cam0": (1920, 1080), "cam1": (1920, 1080)},
                     "pinhole-opencv", False))
    return rows
