"""The calibration job behind ``rigcal calibrate``, the demo and the GUI: find the images,
detect the target, solve, write the result.

Inputs are a session folder (``frames/<camera>/<pose>.png``), a folder of images, a glob, or
left/right globs for a stereo pair (``--left 'left*.jpg' --right 'right*.jpg'``). Views of the
two cameras are paired by the digits in their file names (``left07.jpg`` ↔ ``right07.jpg``).
A ROS bag (``.bag``, ``.db3``, ``.mcap``) gives one camera per topic, its frames paired by stamp
and thinned by ``app/frame_selection`` (:func:`detect_bag_views`).
"""

from __future__ import annotations

import glob
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.app.capture.frame_selection import SelectionOptions
from rigcal.calib.calibrate import CalibrationOptions, calibrate_rig
from rigcal.calib.calibration import Calibration
from rigcal.calib.detect import Detection, detect
from rigcal.calib.errors import DetectionError, FileFormatError
from rigcal.calib.io.images import read_image as read_budgeted_image
from rigcal.calib.targets import Target
from rigcal.calib.trace import NULL_TRACE, Trace
from rigcal.drivers.bag import DEFAULT_MAX_SKEW_S

#: models with more parameters than this (generic ray tables) are summarised by their count
MAX_LISTED_PARAMS = 40

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")

#: short model names of the command line -> (registered model, structural options)
MODEL_ALIASES: dict[str, tuple[str, dict[str, Any]]] = {
    "pinhole": ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2", "k3"]}),
    "pinhole4": ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2"]}),
    "rational": ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"]}),
    "fisheye": ("kannala-brandt", {}),
}


@dataclass
class ImageViews:
    """Image files per camera and view name: ``files[camera][view] -> Path``."""

    files: dict[str, dict[str, Path]]
    source: str


def _view_key(path: Path) -> str:
    digits = re.findall(r"\d+", path.stem)
    return digits[-1].lstrip("0").rjust(1, "0") if digits else path.stem


def _glob(pattern: str, base: Path | None) -> list[Path]:
    full = str(base / pattern) if base is not None and not Path(pattern).is_absolute() else pattern
    return sorted(Path(p) for p in glob.glob(full) if Path(p).suffix.lower() in IMAGE_SUFFIXES)


def find_images(input_path: str, left: str | None = None, right: str | None = None) -> ImageViews:
    """Resolve the command line's INPUT (and --left/--right) into image files per camera."""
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
        from rigcal.app.capture.session import Session

        session = Session.open(base)
        files: dict[str, dict[str, Path]] = {c: {} for c in session.camera_names}
        for rec in session.records():
            for cam, path in rec.frames.items():
                files.setdefault(cam, {})[str(rec.index)] = Path(path)
        if not any(files.values()):
            raise FileFormatError(f"session {input_path} has no captured poses yet")
        return ImageViews(files, f"session {input_path}")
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
    return read_budgeted_image(path)


def detect_views(
    target: Target,
    views: ImageViews,
    *,
    trace: Trace = NULL_TRACE,
    method: str = "auto",
    on_image: Callable[[str, str, np.ndarray, Detection], None] | None = None,
) -> tuple[dict[str, dict[str, Detection]], dict[str, tuple[int, int]]]:
    """Detect the target in every image; returns detections[camera][view] and image sizes.

    ``method``: the detector (``auto``; ``classic`` for chessboards: findChessboardCorners with
    cornerSubPix, as OpenCV's calibration sample).

    Raises DetectionError naming the images when the target is found in none of them.
    """
    detections: dict[str, dict[str, Detection]] = {}
    sizes: dict[str, tuple[int, int]] = {}
    total = sum(len(v) for v in views.files.values())
    done = 0
    for cam, files in views.files.items():
        detections[cam] = {}
        for view, path in files.items():
            image = read_image(path)
            size = (image.shape[1], image.shape[0])
            if sizes.setdefault(cam, size) != size:
                raise FileFormatError(f"{path} is {size[0]}x{size[1]}, the other {cam} images are "
                                      f"{sizes[cam][0]}x{sizes[cam][1]}")
            det = detect(target, image, method=method)
            detections[cam][view] = det
            if on_image is not None:
                on_image(cam, view, image, det)
            done += 1
            trace.progress(done, total, f"detecting {target.short_form()} in {path.name}")
        found = sum(1 for d in detections[cam].values() if len(d))
        if found == 0:
            hint = ""
            if target.to_dict().get("type") == "chessboard":
                hint = " (squares are counted: a 9x6 inner-corner board is chessboard:10x7)"
            raise DetectionError(
                f"the target {target.short_form()} was found in none of the {len(files)} {cam} images "
                f"of {views.source}{hint}"
            )
    return detections, sizes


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
    """Detect the target in the matched frame sets of a bag, keeping the views the selection
    chooses; returns detections[camera][view] (views named by the set's position in the bag),
    image sizes, and the record of what was read, matched and kept (for ``Calibration.extra``).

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
                found[cam] = detect(target, image, method=method)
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


def model_options(model: str, distortion: list[str] | None = None) -> tuple[str, dict[str, Any]]:
    """The command line's ``--model`` (short alias or registered name) -> (model name, options)."""
    if model in MODEL_ALIASES:
        name, opts = MODEL_ALIASES[model]
        opts = dict(opts)
    else:
        name, opts = model, {}
    if distortion is not None:
        opts["distortion"] = list(distortion)
    return name, opts


def calibrate_detections(
    detections: dict[str, dict[str, Detection]],
    sizes: dict[str, tuple[int, int]],
    options: CalibrationOptions,
    target: Target,
    *,
    trace: Trace = NULL_TRACE,
    source: str = "",
) -> Calibration:
    """Solve, and record in the result what is needed to solve again."""
    cal = calibrate_rig(detections, sizes, options, trace=trace)
    cal.solve.update(target=target.to_dict(), input=source)
    return cal


def summary(cal: Calibration) -> dict[str, Any]:
    """The figures a script wants from a calibration (the ``--json`` object)."""
    out: dict[str, Any] = {
        "method": cal.method,
        "rms_px": cal.residuals.rms_px,
        "views": cal.residuals.views,
        "points": cal.residuals.points,
        "outliers": cal.residuals.outliers,
        "cameras": {},
    }
    for name, cam in cal.cameras.items():
        entry: dict[str, Any] = {"model": cam.model.name, "rms_px": cam.rms_px}
        if len(cam.model.param_names) <= MAX_LISTED_PARAMS:
            entry.update(params=cam.model.params_dict(), sigma=cam.sigma)
        else:  # a ray table: thousands of values belong in the file, not the summary
            entry["parameters"] = len(cam.model.param_names)
        out["cameras"][name] = entry
    if cal.baseline_m is not None:
        out["baseline_m"] = cal.baseline_m
    return out


def human_summary(cal: Calibration) -> str:
    lines = [f"{cal.method}: rms {cal.residuals.rms_px:.4f} px, {cal.residuals.views} views, "
             f"{cal.residuals.points} corners, {cal.residuals.outliers} outliers rejected"]
    for name, cam in cal.cameras.items():
        if len(cam.model.param_names) > MAX_LISTED_PARAMS:
            ps = f"{len(cam.model.param_names)} parameters (see the file)"
        else:
            ps = "  ".join(
                f"{n} {v:.6g} ± {cam.sigma.get(n, float('nan')):.2g}" for n, v in cam.model.params_dict().items()
            )
        lines.append(f"  {name} ({cam.model.name}, rms {cam.rms_px:.4f} px): {ps}")
    if cal.baseline_m is not None:
        lines.append(f"  baseline {cal.baseline_m * 1000:.3f} mm")
    if cal.outliers:
        worst = sorted(cal.outliers, key=lambda o: -o.residual_px)[:8]
        lines.append("  rejected corners (view/camera/id: px): " + ", ".join(
            f"{o.view}/{o.camera}/{o.corner_id}: {o.residual_px:.2f}" for o in worst
        ) + (" …" if len(cal.outliers) > 8 else ""))
    return "\n".join(lines)
