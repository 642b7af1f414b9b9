"""Detection throughput: our pipeline (detect) against the raw OpenCV calls on the same frames;
batch detection in a process pool against one process, on the simulator's frames."""

from __future__ import annotations

import glob
import os
import time
from pathlib import Path

import cv2
import numpy as np

from rigcal.calib.detect import detect
from rigcal.calib.targets import load_target
from rigcal.testing.shared_data import SHARED_DATA

from .common import best_time

DATA = SHARED_DATA / "opencv_stereo_chessboard_9x6"


def run() -> dict[str, list[dict]]:
    return {"chessboard, OpenCV's stereo sample": chessboard_rows(),
            "chessboard on the simulator's frames, against the truth": simulated_chessboard_rows(),
            "batch": batch_rows(), "live view": live_rows()}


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
            flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
            ok, c = cv2.findChessboardCorners(im, (9, 6), flags=flags)
            out.append(cv2.cornerSubPix(im, c, (11, 11), (-1, -1),
                                        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)))
        return out

    t_ours, dets = best_time(ours)
    t_sb, _ = best_time(raw_sb)
    t_classic, _ = best_time(raw_classic)
    n = len(images)
    finders = _finder_counts(dets)
    return [
        {"bench": "chessboard detection 640x480", "frames": n, "ours_fps": n / t_ours, "finders": finders,
         "opencv_sb_fps": n / t_sb, "ratio_vs_sb": t_ours / t_sb},
        {"bench": "chessboard detection 640x480", "frames": n, "ours_fps": n / t_ours, "finders": finders,
         "opencv_classic_fps": n / t_classic, "ratio_vs_classic": t_ours / t_classic},
    ]


def _finder_counts(dets) -> str:
    """How many detections each finder gave, e.g. ``classic 12, sb 1``."""
    names = [d.finder or "none" for d in dets]
    return ", ".join(f"{k} {names.count(k)}" for k in sorted(set(names)))


#: the simulator's chessboard sweep: the turntable's angles (degrees), both cameras
CHESSBOARD_ANGLES = tuple(float(a) for a in range(-50, 51, 10))


def simulated_chessboard_rows() -> list[dict]:
    """A 10x7 chessboard on the simulated stereo head's turntable (1280×800, both cameras, the
    sweep of :data:`CHESSBOARD_ANGLES`): corners found (recall of the visible 54 per frame) and
    their error against the true projection (median, 95th percentile, px) of ``auto`` (classic
    finder first, the SB finder where it does not verify), beside the SB finder refined by the
    same cornerSubPix (what ``auto`` ran first before), and OpenCV's classic finder and SB finder
    called raw; the time of each (CPU, this process) against the raw SB finder's."""
    from rigcal.calib.detect import _refine_corners
    from rigcal.calib.geometry import transform_points
    from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world

    world = turntable_stereo_world(seed=0, target_spec="chessboard:10x7:0.030",
                                   render_options=RenderOptions(supersample=2))
    target = world.target
    _, p_board = target.corners()
    frames = []
    for a in CHESSBOARD_ANGLES:
        for cam in world.camera_names():
            model = world.cameras[cam][0]
            truth = model.project(transform_points(world.T_cam_board(cam, A_deg=a), p_board))
            image = world.render(cam, A_deg=a)
            frames.append((cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image, truth))
    pattern = target.inner
    classic_flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE

    def raw_classic(im):
        ok, c = cv2.findChessboardCorners(im, pattern, flags=classic_flags)
        if not ok:
            return None
        return cv2.cornerSubPix(im, c, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4))

    def raw_sb(im):
        ok, c = cv2.findChessboardCornersSB(im, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY)
        return c if ok else None

    def sb_refined(im):
        ok, c = cv2.findChessboardCornersSB(im, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        return _refine_corners(im, np.asarray(c, float).reshape(-1, 2), pattern) if ok else None

    def ours(im):
        return detect(target, im)

    detectors = {"rigcal auto": ours, "SB finder + rigcal cornerSubPix": sb_refined,
                 "opencv classic + cornerSubPix 11x11 (raw)": raw_classic, "opencv SB (raw)": raw_sb}
    figures = {}
    for name, fn in detectors.items():
        best, found = float("inf"), []
        for _ in range(3):
            c0 = time.process_time()
            found = [fn(im) for im, _ in frames]
            best = min(best, time.process_time() - c0)
        errors = []
        for res, (_, truth) in zip(found, frames):
            if res is None or (hasattr(res, "q") and not len(res)):
                continue
            q = res.q if hasattr(res, "q") else np.asarray(res, float).reshape(-1, 2)
            # each corner against its nearest true corner: the raw finders' order is the view's
            errors.append(np.linalg.norm(q[:, None] - truth[None], axis=-1).min(axis=1))
        e = np.concatenate(errors) if errors else np.full(1, np.nan)
        figures[name] = {"recall": e.size / (len(frames) * len(p_board)) if errors else 0.0,
                         "median_px": float(np.median(e)), "p95_px": float(np.percentile(e, 95)), "cpu_s": best,
                         "finders": _finder_counts(found) if name == "rigcal auto" else ""}
    t_sb = figures["opencv SB (raw)"]["cpu_s"]
    return [{"bench": "10x7 chessboard, simulated stereo head 1280x800", "frames": len(frames), "detector": name,
             "recall": f["recall"], "median_px": f["median_px"], "p95_px": f["p95_px"],
             "fps_cpu": len(frames) / f["cpu_s"], "time_ratio_vs_opencv_sb": f["cpu_s"] / t_sb,
             "finders": f["finders"]} for name, f in figures.items()]


#: the batch: a session of 150 stereo poses, the turntable at these angles (degrees, distinct
#: rendered frames), each frame written this many times
BATCH_ANGLES = (-45.0, -35.0, -25.0, -15.0, -5.0, 5.0, 15.0, 25.0, 35.0, 45.0)
BATCH_COPIES = 15
#: rounds of the batch comparison (each a fresh pool, its fork server started again)
BATCH_ROUNDS = 3


def simulated_frames(out: Path, angles=BATCH_ANGLES, copies: int = 1) -> tuple[object, list[Path]]:
    """The simulated stereo head's 1280×800 ChArUco frames at ``angles`` (degrees), both cameras,
    written as PNG into ``out`` ``copies`` times each; returns the target and the files, in pose
    order (as a session's are)."""
    from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world

    world = turntable_stereo_world(seed=0, render_options=RenderOptions(supersample=1))
    files = []
    for k in range(copies):
        for a in angles:
            for cam in world.camera_names():
                path = out / f"{cam}_{k:02d}_{a:+05.0f}.png"
                if k == 0:
                    cv2.imwrite(str(path), world.render(cam, A_deg=a))
                else:
                    path.write_bytes((out / f"{cam}_00_{a:+05.0f}.png").read_bytes())
                files.append(path)
    return world.target, files


def _stop_fork_server() -> None:
    """Stop the pool's fork server, so that the next pool starts cold, as a command's first does."""
    from multiprocessing import forkserver

    forkserver._forkserver._stop()  # the standard library's own test hook


def _one_thread(fn):
    """``fn`` run with OpenCV on one thread in this process (restored after)."""
    def run():
        before = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return fn()
        finally:
            cv2.setNumThreads(before)
    return run


def batch_rows() -> list[dict]:
    """Batch detection of a session's frames (150 stereo poses, 300 images of 1280×800): the pool
    (every core, started cold each round: its fork server's imports included) against one process
    on one core (OpenCV on one thread: the rate that "2 cores against 1" compares with) and one
    process with OpenCV's default threads, side by side, :data:`BATCH_ROUNDS` rounds; the best
    time of each, the ratios of every round (the machine may be shared), this process's CPU
    seconds per image, and whether the detections are identical."""
    import tempfile

    from rigcal.app.capture.detections import detect_images, usable_cores

    with tempfile.TemporaryDirectory(prefix="rigcal-bench-detect-") as tmp:
        target, files = simulated_frames(Path(tmp), copies=BATCH_COPIES)
        cores = usable_cores()
        fns = {
            "one_thread": _one_thread(lambda: detect_images(target, files, workers=1)),
            "default_threads": lambda: detect_images(target, files, workers=1),
            "pool": lambda: detect_images(target, files, workers=cores),
        }
        wall: dict[str, list[float]] = {k: [] for k in fns}
        cpu: dict[str, list[float]] = {k: [] for k in fns}
        out = {}
        load = os.getloadavg()[0]
        for _ in range(BATCH_ROUNDS):
            for k, fn in fns.items():
                _stop_fork_server()
                t0, c0 = time.perf_counter(), _cpu_s()
                out[k] = fn()
                wall[k].append(time.perf_counter() - t0)
                _stop_fork_server()  # reaped here: its CPU and its workers' count as this process's children's
                cpu[k].append(_cpu_s() - c0)
    same = all(np.array_equal(a.detection.ids, b.detection.ids) and np.array_equal(a.detection.q, b.detection.q)
               for name in ("default_threads", "pool") for a, b in zip(out["one_thread"], out[name]))
    n = len(files)
    best = {k: min(v) for k, v in wall.items()}
    rounds = lambda ref: " ".join(f"{r / p:.2f}" for r, p in zip(wall[ref], wall["pool"]))  # noqa: E731
    return [{"bench": "batch detection, 150 stereo poses 1280x800 ChArUco, pool vs one process", "frames": n,
             "cores": cores, "one_thread_fps": n / best["one_thread"],
             "default_threads_fps": n / best["default_threads"], "pool_fps": n / best["pool"],
             "speedup_vs_one_thread": best["one_thread"] / best["pool"],
             "speedup_vs_default_threads": best["default_threads"] / best["pool"],
             "rounds_vs_one_thread": rounds("one_thread"), "rounds_vs_default_threads": rounds("default_threads"),
             # CPU of every process per image (the pool's: this process, its fork server and workers),
             # which the machine's load does not change: the pool's extra work is its start and transfers
             "cpu_ms_per_image": " / ".join(f"{k} {1e3 * min(v) / n:.1f}" for k, v in cpu.items()),
             "pool_cpu_vs_one_thread": min(cpu["pool"]) / min(cpu["one_thread"]),
             "load_avg_1min": (load + os.getloadavg()[0]) / 2, "identical": same}]


def _cpu_s() -> float:
    """CPU seconds of this process and of its waited-for children (user and system)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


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
