"""Live view: frames grabbed in a worker thread, the target detected there, quality measured.

Per stream: the image, the detection (``ids``, ``q`` (N, 2) px), the sharpness as the edge blur
σ (px, app/capture/gates.py ``edge_sigma_px``: smaller is sharper), and the exposure as white level,
contrast (grey levels) and saturated fraction (``exposure_measures``); per grab, the stereo skew (s).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigcal.app.capture.engine import camera_names, frame_skew_s
from rigcal.app.capture.gates import edge_sigma_px, exposure_measures, to_gray

from .errors import log, log_exception
from .observable import Observable


@dataclass
class StreamView:
    """One stream of one live frame."""

    camera: str
    image: np.ndarray
    ids: np.ndarray
    q: np.ndarray
    edge_sigma_px: float | None
    white_level: float
    contrast: float
    saturated: float


@dataclass
class LiveFrame:
    """One grab as the live view shows it: streams by camera name, skew (s), rate (frames/s)."""

    sequence: int
    streams: dict[str, StreamView] = field(default_factory=dict)
    skew_s: float = 0.0
    fps: float = float("nan")


#: the measures read the board's region only: the corners' bounding box and this margin (px),
#: beyond the largest patch ``edge_sigma_px`` reads around a corner (40 px) and its Sobel border
MEASURE_MARGIN_PX = 42


def measure(camera: str, image: np.ndarray, det: Any) -> StreamView:
    """The quality figures of one frame and its detection (None/empty when no target was found).

    With corners, the figures are computed on the board's region of the image (the corners'
    bounding box and :data:`MEASURE_MARGIN_PX`), which holds every pixel they read: the same
    values as on the whole frame, without converting and filtering the whole frame.
    """
    q = np.asarray(det.q, dtype=float).reshape(-1, 2) if det is not None and len(det) else np.zeros((0, 2))
    ids = np.asarray(det.ids).reshape(-1) if det is not None and len(det) else np.zeros(0, dtype=int)
    if len(q) >= 3:  # fewer corners: the exposure is the whole frame's
        h, w = image.shape[:2]
        lo = np.maximum(np.floor(q.min(axis=0)).astype(int) - MEASURE_MARGIN_PX, 0)
        lo -= lo % 2  # an even shift: rounding half to even rounds the shifted corners alike
        hi = np.minimum(np.ceil(q.max(axis=0)).astype(int) + MEASURE_MARGIN_PX + 1, (w, h))
        gray = to_gray(image[lo[1]:hi[1], lo[0]:hi[0]])
        qr = q - lo
        saturated, white, contrast = exposure_measures(gray, qr)
        sigma = edge_sigma_px(gray, qr)
    else:
        gray = to_gray(image)
        saturated, white, contrast = exposure_measures(gray, q)
        sigma = edge_sigma_px(gray, q) if len(q) else None
    return StreamView(camera, image, ids, q, sigma, float(white), float(contrast), float(saturated))


class LiveView(Observable):
    """Grabs from a camera as fast as it delivers (at most ``max_fps``), detects ``target`` and
    measures every frame in its own thread. Events: ``frame`` (LiveFrame), ``stopped`` (error or None).

    Frames are dropped, never queued: each loop grabs the camera's next frame only once the last
    one is detected and measured, and a view that draws slower than this takes only the newest
    (the desktop program's ``dispatcher.latest``). With the default detector each stream's board
    is followed (:class:`~rigcal.calib.tracking.BoardTracker`: a search window around the last
    detection, a downscaled first pass when the board is lost)."""

    def __init__(self, max_fps: float = 30.0) -> None:
        super().__init__()
        self.max_fps = max_fps
        self.latest: LiveFrame | None = None
        self.frames = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, camera: Any, target: Any = None, detector: Any = None) -> None:
        if self.running:
            self.stop()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, args=(camera, target, detector),
                                        name="rigcal-live", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop and wait for the frame in flight (the camera is free afterwards)."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)
        self._thread = None

    def _loop(self, camera: Any, target: Any, detector: Any) -> None:
        error: BaseException | None = None
        names = camera_names(camera)
        if detector is None and target is not None:  # one tracker per stream: each follows its own board
            from rigcal.calib.tracking import tracker_detector

            detectors = {stream: tracker_detector(target) for stream in names}
        else:
            detectors = {stream: detector for stream in names}
        period = 1.0 / self.max_fps if self.max_fps > 0 else 0.0
        t_last = None
        try:
            while not self._stop.is_set():
                t0 = time.monotonic()
                fs = camera.grab(2.0)
                frame = LiveFrame(sequence=self.frames, skew_s=frame_skew_s(fs))
                for stream, cam in names.items():
                    if stream not in fs.frames:
                        continue
                    img = fs.frames[stream].image
                    det = detectors[stream](target, img) if detectors[stream] is not None else None
                    frame.streams[cam] = measure(cam, img, det)
                now = time.monotonic()
                if t_last is not None and now > t_last:
                    frame.fps = 1.0 / (now - t_last)
                t_last = now
                self.frames += 1
                self.latest = frame
                self.notify("frame", frame=frame)
                rest = period - (time.monotonic() - t0)
                if rest > 0:
                    self._stop.wait(rest)
        except BaseException as e:  # reported to the view; the loop ends
            error = e
            log_exception(e, "live view")
        log.info("live view stopped after %d frames", self.frames)
        self.notify("stopped", error=error)
