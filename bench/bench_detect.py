"""Detection throughput: our pipeline (detect) against the raw OpenCV calls on the same frames;
batch detection in a process pool against one process, on the simulator's frames."""

from __future__ import annotations

import glob
import time
from pathlib import Path

import cv2
import numpy as np

from rigcal.calib.detect import detect
from rigcal.calib.targets import load_target

from .common import best_time

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "opencv_stereo_chessboard_9x6"


def run() -> dict[str, list[dict]]:
    return {"chessboard, OpenCV's stereo sample": chessboard_rows(), "batch": batch_rows(), "live view": live_rows()}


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


#: the live-view sequence: the turntable sweeping the board past the stereo head, degrees
LIVE_ANGLES = tuple(float(a) for a in range(-30, 31, 5))


def _full_frame_live(target, image):
    """The live view's work per stream before tracking: full detection, measures on the whole frame."""
    from rigcal.app.capture.gates import edge_sigma_px, exposure_measures, to_gray
    from rigcal.calib.detect import detect

    d = detect(target, image)
    gray = to_gray(image)
    exposure_measures(gray, d.q)
    edge_sigma_px(gray, d.q)
    return d


def live_rows() -> list[dict]:
    """The live view's detection and measures per stereo frame (both cameras) on the simulator's
    1280×800 ChArUco sweep: tracked (search window, measures on the board's region) against the
    full search on the whole frame, side by side; the median rate over the sequence (wall clock,
    and per CPU second of this process, which other processes' load does not change)."""
    from rigcal.app.gui_state.live import measure
    from rigcal.calib.tracking import BoardTracker
    from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world

    world = turntable_stereo_world(seed=0, render_options=RenderOptions(supersample=1))
    cams = world.camera_names()
    seq = [{c: world.render(c, A_deg=a) for c in cams} for a in LIVE_ANGLES]
    target = world.target
    times: dict[str, list[float]] = {"tracked": [], "full": [], "tracked_cpu": []}
    worst = 0.0
    for _ in range(2):
        trackers = {c: BoardTracker(target) for c in cams}
        for frame in seq:
            t0, c0 = time.perf_counter(), time.process_time()
            tracked = {c: trackers[c].detect(im) for c, im in frame.items()}
            for c, im in frame.items():
                measure(c, im, tracked[c])
            t1 = time.perf_counter()
            times["tracked_cpu"].append(time.process_time() - c0)
            full = {c: _full_frame_live(target, im) for c, im in frame.items()}
            t2 = time.perf_counter()
            times["tracked"].append(t1 - t0)
            times["full"].append(t2 - t1)
            for c in cams:
                if np.array_equal(tracked[c].ids, full[c].ids) and len(full[c]):
                    worst = max(worst, float(np.max(np.abs(tracked[c].q - full[c].q))))
                else:
                    worst = float("inf")
    med = {k: float(np.median(v)) for k, v in times.items()}
    return [{"bench": "live view 1280x800 ChArUco stereo, tracked vs full search", "frames": len(seq),
             "tracked_fps": 1.0 / med["tracked"], "full_fps": 1.0 / med["full"],
             # CPU seconds of this process (all its threads) per frame: a rate a loaded machine does not halve
             "tracked_fps_per_cpu_s": 1.0 / med["tracked_cpu"],
             "time_ratio": med["tracked"] / med["full"], "max_corner_diff_px": worst}]
