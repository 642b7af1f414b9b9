"""Target detections: found in images once, stored beside the frames, reused.

The store is one file per pose, ``<session>/detections/<pose:06d>.npz``, holding every camera's
points (``<camera>/ids`` (N,) int64, ``<camera>/q`` (N, 2) float64 pixels, ``<camera>/p_board``
(N, 3) float64 metres) and what found them (:class:`DetectorInfo`, as JSON). The capture engine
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
import re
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
    """How many target detections this process has run (``count``); tests reset and read it."""

    def __init__(self) -> None:
        self.count = 0

    def reset(self) -> None:
        self.count = 0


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
                out[cam] = Detection(ids.astype(np.int64), q.astype(np.float64), p.astype(np.float64))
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


def detect_views(
    target: Target,
    views: ImageViews,
    *,
    trace: Trace = NULL_TRACE,
    method: str = "auto",
    on_image: Callable[[str, str, np.ndarray, Detection], None] | None = None,
) -> tuple[dict[str, dict[str, Detection]], dict[str, tuple[int, int]]]:
    """Detect the target in every image; returns detections[camera][view] and image sizes
    (width, height) per camera.

    For a session, the poses whose stored detections fit ``target`` and ``method`` are read back
    (no image decoded beyond one per camera for its size, none detected again); the others are
    detected and stored. ``on_image`` (for recordings) is called for detected images only.

    Raises DetectionError naming the images when the target is found in none of them.
    """
    info = detector_info(target, method)
    session = views.session
    detections: dict[str, dict[str, Detection]] = {cam: {} for cam in views.files}
    sizes: dict[str, tuple[int, int]] = {}
    view_names = sorted({v for files in views.files.values() for v in files}, key=_natural)
    total = sum(len(v) for v in views.files.values())
    done = 0
    for view in view_names:
        stored = load_detections(session, int(view), info) if session is not None else None
        fresh: dict[str, Detection] = {}
        for cam, files in views.files.items():
            if view not in files:
                continue
            path = files[view]
            done += 1
            if stored is not None and cam in stored:
                detections[cam][view] = stored[cam]
                if cam not in sizes:
                    sizes[cam] = image_size(path)
                trace.progress(done, total, f"{target.short_form()} in {path.name}: stored")
                continue
            image = read_image(path)
            size = (image.shape[1], image.shape[0])
            if sizes.setdefault(cam, size) != size:
                raise FileFormatError(f"{path} is {size[0]}x{size[1]}, the other {cam} images are "
                                      f"{sizes[cam][0]}x{sizes[cam][1]}")
            det = run_detection(target, image, method)
            detections[cam][view] = fresh[cam] = det
            if on_image is not None:
                on_image(cam, view, image, det)
            trace.progress(done, total, f"detecting {target.short_form()} in {path.name}")
        if session is not None and fresh:
            store_detections(session, int(view), {**(stored or {}), **fresh}, info)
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
