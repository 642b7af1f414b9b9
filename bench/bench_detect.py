"""Detection throughput: our pipeline (detect) against the raw OpenCV calls on the same frames;
batch detection in a process pool against one process, on the simulator's frames."""

from __future__ import annotations

import glob
from pathlib import Path

import cv2
import numpy as np

from rigcal.calib.detect import detect
from rigcal.calib.targets import load_target

from .common import best_time

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "opencv_stereo_chessboard_9x6"


def run() -> dict[str, list[dict]]:
    return {"chessboard, OpenCV's stereo sample": chessboard_rows(), "batch": batch_rows()}


def chessboard_rows() -> list[dict]:
    files = sorted(glob.glob(str(DATA / "left*.jpg")))
    if not files:
        raise FileNotFoundError(f"the OpenCV stereo sample is not at {DATA}")
    images = [cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in files]
    target = load_target("chessboard:10x7:0.030")

    def ours():
        return [detect(target, im) for im in images]

    def raw_sb():
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        return [cv2.findChessboardCornersSB(im, (9, 6), flags=flags) for im in images]

    def raw_classic():
        out = []
        for im in images:
            ok, c = cv2.findChessboardCorners(im, (9, 6), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            out.append(cv2.cornerSubPix(im, c, (11, 11), (-1, -1),
                                        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)))
        return out

    t_ours, _ = best_time(ours)
    t_sb, _ = best_time(raw_sb)
    t_classic, _ = best_time(raw_classic)
    n = len(images)
    return [
        {"bench": "chessboard detection 640x480", "frames": n, "ours_fps": n / t_ours,
         "opencv_sb_fps": n / t_sb, "ratio_vs_sb": t_ours / t_sb},
        {"bench": "chessboard detection 640x480", "frames": n, "ours_fps": n / t_ours,
         "opencv_classic_fps": n / t_classic, "ratio_vs_classic": t_ours / t_classic},
    ]


#: the batch: this many distinct rendered frames per camera, each written this many times
BATCH_ANGLES = (-40.0, -20.0, 0.0, 20.0, 40.0, 50.0)
BATCH_COPIES = 16


def simulated_frames(out: Path, angles=BATCH_ANGLES, copies: int = 1) -> tuple[object, list[Path]]:
    """The simulated stereo head's 1280×800 ChArUco frames at ``angles`` (degrees), both cameras,
    written as PNG into ``out`` ``copies`` times each; returns the target and the files."""
    from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world

    world = turntable_stereo_world(seed=0, render_options=RenderOptions(supersample=1))
    files = []
    for a in angles:
        for cam in world.camera_names():
            image = world.render(cam, A_deg=a)
            for k in range(copies):
                path = out / f"{cam}_{a:+05.0f}_{k:02d}.png"
                cv2.imwrite(str(path), image)
                files.append(path)
    return world.target, files


def batch_rows() -> list[dict]:
    """Batch detection of the simulated session's frames: the process pool (both cores, its start
    included) against this process alone, side by side; the detections must be identical."""
    import tempfile

    from rigcal.app.capture.detections import detect_images, usable_cores

    from .bench_bundle import side_by_side

    with tempfile.TemporaryDirectory(prefix="rigcal-bench-detect-") as tmp:
        target, files = simulated_frames(Path(tmp), copies=BATCH_COPIES)
        cores = usable_cores()
        t, out = side_by_side({
            "serial": lambda: detect_images(target, files, workers=1),
            "pool": lambda: detect_images(target, files, workers=cores, min_serial_s=0.0),
        })
    same = all(np.array_equal(a.detection.ids, b.detection.ids) and np.array_equal(a.detection.q, b.detection.q)
               for a, b in zip(out["serial"], out["pool"]))
    n = len(files)
    return [{"bench": "batch detection 1280x800 ChArUco, pool vs one process", "frames": n, "cores": cores,
             "serial_fps": n / t["serial"], "pool_fps": n / t["pool"], "speedup": t["serial"] / t["pool"],
             "identical": same}]
