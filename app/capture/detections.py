"""Target detections: found in images once, stored beside the frames, reused.

The store is one file per pose, ``<session>/detections/<pose:06d>.npz``, holding every camera's
points (``<camera>/ids`` (N,) int64, ``<camera>/q`` (N, 2) float64 pixels, ``<camera>/p_board``
(N, 3) float64 metres, ``<camera>/rejected`` (K,) int64 ids, ``<camera>/finder`` the chessboard
finder that gave them, a string) and what found them (:class:`DetectorInfo`, as JSON). The capture engine
writes it as poses land; ``calibrate``, ``report`` and a resumed capture read it back instead of
detecting again, but only when the stored points were found with the same target and detector
method as asked for now: anything else (absent, damaged, another target or method) reads as None
and is detected again.

Finding the images and detecting the target in them (sessions, folders, globs, left/right
pairs, ROS bags) lives here too: :func:`find_images`, :func:`detect_views`,
:func:`detect_bag_views`. Every detection goes through :func:`run_detection`, which counts
them in :data:`DETECTION_COUNTER` so that tests can tell a detection reused from one run again.
"""

from __future__ import annotations

import glob
import io
import json
import logging
import re
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigcal.app.capture.frame_selection import SelectionOptions
from rigcal.app.capture.session import Session, atomic_write_bytes, fsync_dir
from rigcal.calib.errors import DetectionError, FileFormatError
from rigcal.calib.trace import NULL_TRACE, Trace
from rigcal.drivers.bag import DEFAULT_MAX_SKEW_S

if TYPE_CHECKING:
    from rigcal.calib.detect import Detection
    from rigcal.calib.targets import Target

DETECTIONS_DIR = "detections"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")
_INFO_KEY = "detector_info"
log = logging.getLogger(__name__)


# ---- what found the corners ------------------------------------------------------------------
@dataclass(frozen=True)
class DetectorInfo:
    """What found the corners, recorded so that a reader can tell whether they fit: the target as
    its spec dict (``Target.to_dict()``), the ``calib.detect`` method (``auto``, ``sb``, ``classic``,
    ``opencv-sample``) and the rigcal version."""

    target: dict[str, Any]
    method: str = "auto"
    version: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"target": self.target, "method": self.method, "version": self.version}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DetectorInfo:
        return cls(target=dict(d["target"]), method=str(d["method"]), version=str(d.get("version", "")))

    def fits(self, other: DetectorInfo) -> bool:
        """Whether points found by ``other`` are what this detector would find: same target and
        method (the version is recorded, not compared: a new release reads old stores)."""
        return self.method == other.method and _canonical(self.target) == _canonical(other.target)


def _canonical(target: dict[str, Any]) -> str:
    return json.dumps(target, sort_keys=True, default=str)


def detector_info(target: Target, method: str = "auto") -> DetectorInfo:
    """The :class:`DetectorInfo` of detecting ``target`` with ``method`` in this rigcal version."""
    from rigcal.app import __version__

    return DetectorInfo(target=target.to_dict(), method=method, version=__version__)


# ---- counting detections ------------------------------------------------------------------------
class DetectionCounter:
    """How many target detections this process has run (``count``), and how many of them a pool's
    workers ran for it (``pooled``); tests reset and read it."""

    def __init__(self) -> None:
        self.count = 0
        self.pooled = 0

    def reset(self) -> None:
        self.count = 0
        self.pooled = 0


DETECTION_COUNTER = DetectionCounter()


def run_detection(target: Target, image: np.ndarray, method: str = "auto") -> Detection:
    """``calib.detect.detect`` on one image, counted in :data:`DETECTION_COUNTER`."""
    from rigcal.calib.detect import detect

    DETECTION_COUNTER.count += 1
    return detect(target, image, method=method)


# ---- the store ----------------------------------------------------------------------------------
def detections_path(session: Session, index: int) -> Path:
    """Where pose ``index``'s detections live: ``<session>/detections/<index:06d>.npz``."""
    return session.path / DETECTIONS_DIR / f"{int(index):06d}.npz"


def store_detections(session: Session, index: int, detections: dict[str, Detection], info: DetectorInfo) -> None:
    """Write pose ``index``'s detections (camera -> Detection, every camera of the pose) and what
    found them, atomically: a reader sees the old file or the whole new one."""
    arrays: dict[str, np.ndarray] = {_INFO_KEY: np.array(json.dumps(info.to_dict(), sort_keys=True))}
    for cam, det in detections.items():
        if "/" in cam:
            raise FileFormatError(f"camera name {cam!r} cannot hold a '/'")
        arrays[f"{cam}/ids"] = np.asarray(det.ids, np.int64).reshape(-1)
        arrays[f"{cam}/q"] = np.asarray(det.q, np.float64).reshape(-1, 2)
        arrays[f"{cam}/p_board"] = np.asarray(det.p_board, np.float64).reshape(-1, 3)
        arrays[f"{cam}/rejected"] = np.asarray(det.rejected, np.int64).reshape(-1)
        arrays[f"{cam}/finder"] = np.array(det.finder)
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **arrays)
    path = detections_path(session, index)
    if not path.parent.is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        fsync_dir(path.parent.parent)
    atomic_write_bytes(path, buf.getvalue())


def load_detections(session: Session, index: int, info: DetectorInfo | None = None) -> dict[str, Detection] | None:
    """Pose ``index``'s stored detections (camera -> Detection), or None when there are none, the
    file is damaged, or they were found by another target or method than ``info`` (None: any)."""
    from rigcal.calib.detect import Detection

    path = detections_path(session, index)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            stored = DetectorInfo.from_dict(json.loads(str(z[_INFO_KEY])))
            if info is not None and not info.fits(stored):
                return None
            cams = sorted({k.rpartition("/")[0] for k in z.files if "/" in k})
            out = {}
            for cam in cams:
                ids, q, p = z[f"{cam}/ids"], z[f"{cam}/q"], z[f"{cam}/p_board"]
                if ids.ndim != 1 or q.shape != (len(ids), 2) or p.shape != (len(ids), 3):
                    return None
                # stores written before the grid check named its rejected corners have none
                rejected = z[f"{cam}/rejected"] if f"{cam}/rejected" in z.files else np.zeros(0, np.int64)
                # and before detections named their chessboard finder, none
                finder = str(z[f"{cam}/finder"]) if f"{cam}/finder" in z.files else ""
                out[cam] = Detection(ids.astype(np.int64), q.astype(np.float64), p.astype(np.float64),
                                     rejected.astype(np.int64).reshape(-1), finder)
            return out
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, json.JSONDecodeError):
        return None


# ---- finding images ------------------------------------------------------------------------------
@dataclass
class ImageViews:
    """Image files per camera and view name (``files[camera][view] -> Path``), where they came
    from (``source``, for messages), and the session when the input is one (its stored
    detections are reused; views are pose indices as text)."""

    files: dict[str, dict[str, Path]]
    source: str
    session: Session | None = None


def _view_key(path: Path) -> str:
    digits = re.findall(r"\d+", path.stem)
    return digits[-1].lstrip("0").rjust(1, "0") if digits else path.stem


def _glob(pattern: str, base: Path | None) -> list[Path]:
    full = str(base / pattern) if base is not None and not Path(pattern).is_absolute() else pattern
    return sorted(Path(p) for p in glob.glob(full) if Path(p).suffix.lower() in IMAGE_SUFFIXES)


def session_views(session: Session, names: list[str] | None = None) -> ImageViews:
    """A session's frames per camera and pose (``names``: only these poses, by index as text)."""
    files: dict[str, dict[str, Path]] = {c: {} for c in session.camera_names}
    for rec in session.records():
        if names is not None and str(rec.index) not in names:
            continue
        for cam, path in rec.frames.items():
            files.setdefault(cam, {})[str(rec.index)] = Path(path)
    if not any(files.values()):
        raise FileFormatError(f"session {session.path} has no captured poses yet")
    return ImageViews(files, f"session {session.path}", session)


def find_images(input_path: str, left: str | None = None, right: str | None = None) -> ImageViews:
    """Resolve the command line's INPUT (and --left/--right) into image files per camera.

    Inputs are a session folder (``frames/<camera>/<pose>.png``), a folder of images, a glob,
    or left/right globs for a stereo pair; the views of two cameras are paired by the digits
    in their file names (``left07.jpg`` ↔ ``right07.jpg``).
    """
    base = Path(input_path)
    if left or right:
        if not (left and right):
            raise FileFormatError("--left and --right go together: give both globs")
        if not base.is_dir():
            raise FileFormatError(f"image folder {input_path} does not exist")
        files = {}
        for cam, pattern in (("cam0", left), ("cam1", right)):
            found = _glob(pattern, base)
            if not found:
                raise FileFormatError(f"no images match {pattern!r} in {input_path}")
            files[cam] = {_view_key(p): p for p in found}
        return ImageViews(files, f"{input_path} ({left} | {right})")
    if (base / "session.yaml").is_file():
        return session_views(Session.open(base))
    if base.is_dir():
        found = sorted(p for p in base.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not found:
            raise FileFormatError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in folder {input_path}")
        return ImageViews({"cam0": {_view_key(p): p for p in found}}, input_path)
    found = _glob(input_path, None)
    if not found:
        raise FileFormatError(f"{input_path}: no such session, image folder or image glob")
    return ImageViews({"cam0": {_view_key(p): p for p in found}}, input_path)


def read_image(path: Path) -> np.ndarray:
    """The image at ``path`` as stored, through the product's one budgeted reader
    (``calib/io/images``): ImageReadError for a missing, truncated or oversized image."""
    from rigcal.calib.io.images import read_image as read_budgeted_image

    return read_budgeted_image(path)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of the image at ``path``."""
    image = read_image(path)
    return (image.shape[1], image.shape[0])


#: a batch goes to a process pool only when detecting the rest of it in this process would take
#: longer than this (seconds, estimated from the first images): the pool's first start costs a
#: fresh interpreter importing OpenCV and the detector (about 0.2 s of CPU) and a fork per worker,
#: which a smaller batch does not repay
POOL_MIN_SERIAL_S = 2.0
#: images detected in this process before the estimate (while the pool's interpreter starts)
_SERIAL_PROBE = 2
#: the fork server is started before the estimate only for a batch that could outlast
#: POOL_MIN_SERIAL_S at this many seconds per image (1280×800 ChArUco frames take 0.02 s)
_SLOWEST_IMAGE_S = 0.1
#: images per unit of work sent to a worker: large enough that a worker's round trip (a few
#: hundred microseconds) is lost in its detections, small enough that the batch's last unit does
#: not leave a core idle for long
POOL_CHUNK = 4


@dataclass(frozen=True)
class ImageDetection:
    """One image's detection and the image's size (width, height) in pixels."""

    detection: Detection
    size: tuple[int, int]


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


def _detect_file(target: Target, path: Path, method: str) -> ImageDetection:
    image = read_image(path)
    return ImageDetection(run_detection(target, image, method), (image.shape[1], image.shape[0]))


def _expand(target: Target, compact: list[Any]) -> list[ImageDetection]:
    """A worker's results (``detection_worker.Compact``) as ImageDetections."""
    from rigcal.app.capture.detection_worker import expand

    return [ImageDetection(d, size) for d, size in expand(target, compact)]


def _pool_context() -> Any:
    """``forkserver`` where the platform has it: workers forked from one fresh interpreter that
    imported the worker's modules (a plain fork would copy this process's Qt, rerun and OpenCV
    threads mid-state; the fork server has none), started once and kept until this program exits;
    else ``spawn`` (each worker a fresh interpreter)."""
    import multiprocessing

    if "forkserver" in multiprocessing.get_all_start_methods():
        from rigcal.app.capture.detection_worker import PRELOAD

        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        return ctx
    return multiprocessing.get_context("spawn")


def _start_fork_server(ctx: Any) -> None:
    """Start the fork server now (it imports its modules while this process detects), if ``ctx``
    forks from one; it is not waited for."""
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


def _start_pool(target: Target, workers: int) -> Any:
    """A pool of ``workers`` processes (:func:`_pool_context`; a frozen build starts them through
    ``multiprocessing.freeze_support``), each knowing the target; its processes start on demand."""
    from concurrent.futures import ProcessPoolExecutor

    from rigcal.app.capture import detection_worker

    return ProcessPoolExecutor(max_workers=workers, mp_context=_pool_context(),
                               initializer=detection_worker.start, initargs=(target.to_dict(),))


class _SharedBatch:
    """The chunks of one batch, shared by this process and a pool: this process takes them from
    the front (:meth:`take_front`) until the pool, once up, takes the rest (:meth:`hand_to_pool`),
    then, while the pool makes no progress, takes back from the end one no worker has started
    (:meth:`take_back`). Results are delivered in the order of the chunks."""

    def __init__(self, chunks: list[list[Path]]) -> None:
        import threading

        self.chunks = chunks
        self.lock = threading.Lock()
        self.next_free = 0  # the first chunk nobody has taken
        self.futures: dict[int, Any] = {}  # chunk -> the pool's future
        self.local: dict[int, list[ImageDetection]] = {}  # chunk -> this process's results

    def take_front(self) -> int | None:
        with self.lock:
            if self.next_free >= len(self.chunks):
                return None
            self.next_free += 1
            return self.next_free - 1

    def hand_to_pool(self, pool: Any, method: str) -> None:
        from rigcal.app.capture import detection_worker

        with self.lock:
            first, self.next_free = self.next_free, len(self.chunks)
            for k in range(first, len(self.chunks)):
                self.futures[k] = pool.submit(detection_worker.detect_files, [str(p) for p in self.chunks[k]], method)

    def take_back(self) -> int | None:
        """The last chunk handed to the pool that no worker has started, now this process's."""
        with self.lock:
            for k in sorted(self.futures, reverse=True):
                if self.futures[k].cancel():
                    del self.futures[k]
                    return k
        return None


def detect_images(
    target: Target,
    paths: list[Path],
    method: str = "auto",
    *,
    workers: int | None = None,
    min_serial_s: float | None = None,
    on_done: Callable[[int, ImageDetection], None] | None = None,
) -> list[ImageDetection]:
    """Detect ``target`` in every image of ``paths``; the results in the order of ``paths``.

    The first images are detected in this process while the pool's fork server starts; when the
    rest would take longer than ``min_serial_s`` (None: :data:`POOL_MIN_SERIAL_S`) at that rate
    and there are ``workers`` ≥ 2 (None: the usable cores), a pool of that many workers is started
    beside this process, which goes on detecting from the front of the batch until the pool is up;
    the pool then takes the rest in chunks of :data:`POOL_CHUNK` images, and this process waits
    for them in order, taking back from the end one no worker has started only while the pool
    makes no progress. The pool is shut down (its processes joined)
    before this returns, also on an error. A pool that cannot start or breaks leaves the remaining
    images to this process, as does a daemonic process, which may not start any. Each result is
    the one the serial path gives, and ``on_done(i, result)`` is called for each in order of
    ``paths``.
    """
    import multiprocessing

    workers = usable_cores() if workers is None else workers
    if multiprocessing.current_process().daemon:
        workers = 1  # a daemonic process may not start processes (the desktop program's device host is one)
    min_serial_s = POOL_MIN_SERIAL_S if min_serial_s is None else min_serial_s
    out: list[ImageDetection] = []

    def done(r: ImageDetection) -> None:
        out.append(r)
        if on_done is not None:
            on_done(len(out) - 1, r)

    t0 = time.perf_counter()
    if workers >= 2 and len(paths) * _SLOWEST_IMAGE_S > min_serial_s:
        try:
            _start_fork_server(_pool_context())
        except OSError as e:
            log.warning("detection pool's fork server not started (%s)", e)
    for path in paths[:_SERIAL_PROBE]:
        done(_detect_file(target, path, method))
    rest = paths[len(out):]
    per_image = (time.perf_counter() - t0) / max(len(out), 1)
    if rest and workers >= 2 and per_image * len(rest) > min_serial_s:
        _detect_beside_pool(target, rest, method, workers, done, per_image)
    for path in paths[len(out):]:
        done(_detect_file(target, path, method))
    return out


def _detect_beside_pool(target: Target, paths: list[Path], method: str, workers: int,
                        done: Callable[[ImageDetection], None], per_image_s: float) -> None:
    """Detect ``paths`` in this process and a pool of ``workers`` at once (see :func:`detect_images`),
    calling ``done`` in order; whatever a failed pool leaves undone is left to the caller.
    ``per_image_s``: this process's time for one image (s), to tell a stalled pool from a busy one."""
    import threading
    from concurrent.futures import wait
    from concurrent.futures.process import BrokenProcessPool

    batch = _SharedBatch([paths[i:i + POOL_CHUNK] for i in range(0, len(paths), POOL_CHUNK)])
    # a chunk ahead of the one awaited is being detected by the other worker(s): allow both
    stall_s = max(4.0 * POOL_CHUNK * per_image_s, 0.5)
    pool_box: list[Any] = []

    from rigcal.app.capture import detection_worker

    def start() -> None:  # in a thread: a first worker blocks until the fork server has imported
        try:
            pool = _start_pool(target, workers)
            pool_box.append(pool)
            pool.submit(detection_worker.ready).result()
            batch.hand_to_pool(pool, method)
        except Exception as e:  # noqa: BLE001 - whatever stops the pool, this process does the work
            log.warning("detection pool not started (%s: %s); detecting in this process", type(e).__name__, e)

    starter = threading.Thread(target=start, name="rigcal-detection-pool", daemon=True)
    starter.start()
    delivered = 0

    def deliver(block: bool) -> bool:
        """Deliver the chunks that are ready, in order; False when the pool broke."""
        nonlocal delivered
        while delivered < len(batch.chunks):
            if delivered in batch.local:
                results = batch.local.pop(delivered)
            else:
                future = batch.futures.get(delivered)
                if future is None or not (block or future.done()):
                    return True
                try:
                    results = _expand(target, future.result())
                except BrokenProcessPool as e:
                    log.warning("detection pool broke (%s); detecting the rest in this process", e)
                    return False
                DETECTION_COUNTER.count += len(results)
                DETECTION_COUNTER.pooled += len(results)
            for r in results:
                done(r)
            delivered += 1
        return True

    def detect_here(k: int) -> None:
        batch.local[k] = [_detect_file(target, p, method) for p in batch.chunks[k]]

    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # beside a worker on every core, OpenCV's threads here would only contend
    try:
        while (k := batch.take_front()) is not None:
            detect_here(k)
            deliver(block=False)
        starter.join()
        # with a worker on every core, this process detecting too would only contend (three
        # detectors on two cores cost 12 % more CPU an image): it waits for the chunks in order,
        # and detects one the pool has not started only when the pool makes no progress
        ok = True
        while ok and delivered < len(batch.chunks):
            future = batch.futures.get(delivered)
            if future is not None and wait([future], timeout=stall_s).done:
                ok = deliver(block=False)
                continue
            k = batch.take_back()
            if k is None:
                ok = deliver(block=True)
                break
            detect_here(k)
            ok = deliver(block=False)
    finally:
        cv2.setNumThreads(threads)
        starter.join()
        for pool in pool_box:
            pool.shutdown(wait=True, cancel_futures=True)
    # a broken pool: this process detects what it had not delivered, in order
    for k in range(delivered, len(batch.chunks)):
        for r in batch.local.pop(k, None) or [_detect_file(target, p, method) for p in batch.chunks[k]]:
            done(r)


def detect_views(
    target: Target,
    views: ImageViews,
    *,
    trace: Trace = NULL_TRACE,
    method: str = "auto",
    on_image: Callable[[str, str, np.ndarray, Detection], None] | None = None,
    workers: int | None = None,
) -> tuple[dict[str, dict[str, Detection]], dict[str, tuple[int, int]]]:
    """Detect the target in every image; returns detections[camera][view] and image sizes
    (width, height) per camera.

    For a session, the poses whose stored detections fit ``target`` and ``method`` are read back
    (no image decoded beyond one per camera for its size, none detected again); the others are
    detected (:func:`detect_images`: on every core when there are many, ``workers`` processes,
    None: the usable cores) and stored. ``on_image`` (for recordings) is called for detected
    images only, and keeps the detection in this process (it needs the images).

    Raises DetectionError naming the images when the target is found in none of them.
    """
    info = detector_info(target, method)
    session = views.session
    detections: dict[str, dict[str, Detection]] = {cam: {} for cam in views.files}
    sizes: dict[str, tuple[int, int]] = {}
    view_names = sorted({v for files in views.files.values() for v in files}, key=_natural)
    total = sum(len(v) for v in views.files.values())
    done = 0
    stored_of: dict[str, dict[str, Detection]] = {}
    todo: list[tuple[str, str, Path]] = []  # (view, camera, file) to detect, in view order
    for view in view_names:
        stored = load_detections(session, int(view), info) if session is not None else None
        if stored is not None:
            stored_of[view] = stored
        for cam, files in views.files.items():
            if view not in files:
                continue
            path = files[view]
            if stored is not None and cam in stored:
                done += 1
                detections[cam][view] = stored[cam]
                if cam not in sizes:
                    sizes[cam] = image_size(path)
                trace.progress(done, total, f"{target.short_form()} in {path.name}: stored")
            else:
                todo.append((view, cam, path))

    fresh: dict[str, dict[str, Detection]] = {}
    remaining = {view: 0 for view, _, _ in todo}
    for view, _, _ in todo:
        remaining[view] += 1

    def on_done(i: int, r: ImageDetection) -> None:
        nonlocal done
        view, cam, path = todo[i]
        if sizes.setdefault(cam, r.size) != r.size:
            raise FileFormatError(f"{path} is {r.size[0]}x{r.size[1]}, the other {cam} images are "
                                  f"{sizes[cam][0]}x{sizes[cam][1]}")
        detections[cam][view] = fresh.setdefault(view, {})[cam] = r.detection
        done += 1
        trace.progress(done, total, f"detecting {target.short_form()} in {path.name}")
        remaining[view] -= 1
        if session is not None and remaining[view] == 0:  # the pose's last camera: store it
            store_detections(session, int(view), {**stored_of.get(view, {}), **fresh[view]}, info)

    if on_image is None:
        detect_images(target, [path for _, _, path in todo], method, workers=workers, on_done=on_done)
    else:
        for i, (view, cam, path) in enumerate(todo):
            image = read_image(path)
            det = run_detection(target, image, method)
            on_done(i, ImageDetection(det, (image.shape[1], image.shape[0])))
            on_image(cam, view, image, det)
    for cam, files in views.files.items():
        if not any(len(d) for d in detections[cam].values()):
            hint = ""
            if target.to_dict().get("type") == "chessboard":
                hint = " (squares are counted: a 9x6 inner-corner board is chessboard:10x7)"
            raise DetectionError(
                f"the target {target.short_form()} was found in none of the {len(files)} {cam} images "
                f"of {views.source}{hint}"
            )
    return detections, sizes


def _natural(name: str) -> tuple[int, str]:
    return (int(name), "") if name.isdigit() else (1 << 62, name)


@dataclass(frozen=True)
class BagInputOptions:
    """A bag as input: ``topics`` one per camera (None: the bag's one image topic), the largest
    stamp difference within a frame set ``max_skew_s`` (seconds), and the frame ``selection``."""

    topics: tuple[str, ...] | None = None
    max_skew_s: float = DEFAULT_MAX_SKEW_S
    selection: SelectionOptions = field(default_factory=SelectionOptions)


def detect_bag_views(
    target: Target,
    path: str | Path,
    options: BagInputOptions,
    *,
    trace: Trace = NULL_TRACE,
    method: str = "auto",
) -> tuple[dict[str, dict[str, Detection]], dict[str, tuple[int, int]], dict[str, Any]]:
    """Detect the target in the matched frame sets of a ROS bag (``.bag``, ``.db3``, ``.mcap``: one
    camera per topic, frames paired by stamp), keeping the views the selection chooses; returns
    detections[camera][view] (views named by the set's position in the bag), image sizes, and the
    record of what was read, matched and kept (for ``Calibration.extra``).

    Raises BagError (a FileFormatError) for an unreadable bag or a missing topic, DetectionError
    when no kept view shows the target.
    """
    from rigcal.app.capture.frame_selection import FrameSelector
    from rigcal.drivers.bag import BagReader

    reader = BagReader(path, options.topics, max_skew_s=options.max_skew_s)
    index = reader.open()
    try:
        if not index.sets:
            raise DetectionError(f"no frames of {', '.join(index.topics)} in {path} match within "
                                 f"{options.max_skew_s} s; give a larger --max-skew")
        selector = FrameSelector(options.selection)
        stamps_s = [t / 1e9 for t in index.stamps_ns]
        detections: dict[str, dict[str, Detection]] = {c: {} for c in index.streams}
        sizes: dict[str, tuple[int, int]] = {}

        def info(pos: int) -> dict[str, Any]:
            return {"messages": dict(zip(index.topics, index.sets[pos]))}

        def detect_set(pos: int, images: list[np.ndarray]) -> dict[str, Detection]:
            found: dict[str, Detection] = {}
            for cam, image in zip(index.streams, images):
                size = (image.shape[1], image.shape[0])
                if sizes.setdefault(cam, size) != size:
                    raise FileFormatError(f"{path}: frame set {pos} of {cam} is {size[0]}x{size[1]}, the earlier "
                                          f"ones {sizes[cam][0]}x{sizes[cam][1]}")
                found[cam] = run_detection(target, image, method)
            return found

        if not options.selection.motion:  # every set, or a time step: decided on the stamps alone,
            wanted = [pos for pos in range(len(index.sets))  # so only the kept sets are decoded
                      if not selector.too_soon(stamps_s[pos]) and selector.offer(str(pos), stamps_s[pos], {}, {},
                                                                                 info(pos))]
            for n, (pos, images) in enumerate(reader.frame_sets(wanted)):
                trace.progress(n + 1, len(wanted), f"detecting {target.short_form()} in bag frame set {pos}")
                for cam, det in detect_set(pos, images).items():
                    detections[cam][str(pos)] = det
        else:
            for pos, images in reader.frame_sets():
                trace.progress(pos + 1, len(index.sets), f"detecting {target.short_form()} in bag frame set {pos}")
                if selector.too_soon(stamps_s[pos]):
                    continue
                found = detect_set(pos, images)
                if selector.offer(str(pos), stamps_s[pos], found, sizes, info(pos)):
                    for cam, det in found.items():
                        detections[cam][str(pos)] = det
    finally:
        reader.close()
    for cam, dets in detections.items():
        if not any(len(d) for d in dets.values()):
            raise DetectionError(f"the target {target.short_form()} was found in none of the {len(dets)} kept "
                                 f"{cam} views of {path} ({index.topics[index.streams.index(cam)]})")
    record = index.to_dict()
    record["selection"] = selector.record()
    return detections, sizes, record
