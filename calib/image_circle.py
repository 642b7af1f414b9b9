"""The image circle of a circular fisheye: the disc of the sensor that the lens lights.

A circular fisheye (a 180–220° lens whose image circle is smaller than the sensor) leaves the
sensor dark outside its image circle. No ray of the scene lands there, so no board corner can be
seen there and a calibration says nothing of it: whole-image figures of the calibration (the
projection uncertainty of the verdict, ``calib/assess.py``) are taken inside the circle only.

The circle is found from the frames themselves (:func:`lit_disc`): the brightest value each
pixel took over the frames (a board moving in front of the lens lights every pixel of the circle
in some frame), split into dark and lit at :data:`LIT_SHARE` of the way from the dark floor to
the median, and a circle fitted by least squares
to the edge of the lit region where it lies inside the image. It is a circle only when the dark
surround is there (at least :data:`MIN_DARK_FRACTION` of the image) and the lit region fills the
fitted disc (:data:`MIN_DISC_FILL`); a full-frame fisheye or a pinhole camera has none.

:func:`set_image_circles` stores the circles in ``Calibration.extra["image_circle"]`` (pixel-centre
coordinates, px), where :func:`inside_image_circle` finds them again, also in a calibration read
back from its file.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .calibration import Calibration
from .compare import PixelGrid
from .io.images import read_image

#: the share of the image that must be dark for the lit region to count as an image circle
MIN_DARK_FRACTION = 0.03
#: the lit level (over the dark floor) that separates lit from dark, as a share of the median's
LIT_SHARE = 0.3
#: the least difference (grey levels) between the median and the dark floor for a circle to be seen
DARK_CONTRAST = 10.0
#: the share of the fitted disc (inside the image) that the lit region must fill
MIN_DISC_FILL = 0.97
#: the share of edge points that must lie within EDGE_TOLERANCE_PX of the fitted circle
MIN_EDGE_AGREEMENT = 0.9
EDGE_TOLERANCE_PX = 2.0
#: the rim's last pixels fall off in brightness (vignetting, the field stop's blur): figures
#: are taken this far inside the fitted circle
RIM_MARGIN_PX = 2.0
#: frames read per camera to find its circle (spread over the views)
FRAMES_PER_CAMERA = 12
#: the key of ``Calibration.extra`` that holds the circles
EXTRA_KEY = "image_circle"


@dataclass(frozen=True)
class ImageCircle:
    """A disc of the image: centre (``cx``, ``cy``) and ``radius_px``, pixel-centre coordinates (px)."""

    cx: float
    cy: float
    radius_px: float

    def contains(self, points_px: np.ndarray, margin_px: float = RIM_MARGIN_PX) -> np.ndarray:
        """Mask (N,) of the points (N, 2) px at least ``margin_px`` inside the circle."""
        p = np.asarray(points_px, dtype=float).reshape(-1, 2)
        return np.hypot(p[:, 0] - self.cx, p[:, 1] - self.cy) <= self.radius_px - margin_px

    def to_dict(self) -> dict[str, float]:
        return {"cx": float(self.cx), "cy": float(self.cy), "radius_px": float(self.radius_px)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ImageCircle:
        return cls(float(d["cx"]), float(d["cy"]), float(d["radius_px"]))


def brightest(frames: Iterable[np.ndarray]) -> np.ndarray | None:
    """The per-pixel maximum (H, W) float32 over ``frames`` ((H, W) or (H, W, 3); all one size);
    None for no frame."""
    out = None
    for f in frames:
        g = np.asarray(f)
        if g.ndim == 3:
            g = g.max(axis=2)
        g = g.astype(np.float32)
        out = g if out is None else np.maximum(out, g)
    return out


def lit_disc(frames: Iterable[np.ndarray]) -> ImageCircle | None:
    """The image circle lit in ``frames`` (see the module text), or None when the frames show no
    dark surround or the lit region is no disc."""
    top = brightest(frames)
    if top is None:
        return None
    h, w = top.shape
    # a little smoothing first, so that the read noise of the dark surround is one level
    top = cv2.GaussianBlur(top, (5, 5), 1.0)
    # dark against lit: the dark floor (its lowest values) against the typical lit value (the
    # median, the circle being most of the image); the scene's bright and dark parts inside the
    # circle are both far above the floor once a board has passed over them
    floor, typical = np.percentile(top, [1.0, 50.0])
    if typical - floor < DARK_CONTRAST:
        return None
    lit = (top > floor + LIT_SHARE * (typical - floor)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(lit, connectivity=8)
    if n < 2:
        return None
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = (labels == biggest).astype(np.uint8)
    if 1.0 - region.mean() < MIN_DARK_FRACTION:
        return None
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    edge = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(float)
    # the edge where the image frame cuts the disc is the frame's, not the lens's
    inner = (edge[:, 0] > 0) & (edge[:, 0] < w - 1) & (edge[:, 1] > 0) & (edge[:, 1] < h - 1)
    edge = edge[inner]
    if len(edge) < 20:
        return None
    circle = _fit_circle(edge)
    if circle is None:
        return None
    d = np.abs(np.hypot(edge[:, 0] - circle.cx, edge[:, 1] - circle.cy) - circle.radius_px)
    if np.mean(d <= EDGE_TOLERANCE_PX) < MIN_EDGE_AGREEMENT:
        return None
    yy, xx = np.mgrid[0:h, 0:w]
    disc = np.hypot(xx - circle.cx, yy - circle.cy) <= circle.radius_px - EDGE_TOLERANCE_PX
    if not disc.any() or region[disc].mean() < MIN_DISC_FILL:
        return None
    return circle


def _fit_circle(p: np.ndarray) -> ImageCircle | None:
    """The least-squares circle (Kåsa's algebraic fit) through the points (N, 2) px."""
    A = np.column_stack([2 * p[:, 0], 2 * p[:, 1], np.ones(len(p))])
    b = np.sum(p**2, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cy, c = sol
    r2 = c + cx**2 + cy**2
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return ImageCircle(float(cx), float(cy), float(np.sqrt(r2)))


def _spread(paths: list[Path], k: int) -> list[Path]:
    if len(paths) <= k:
        return paths
    return [paths[int(i)] for i in np.linspace(0, len(paths) - 1, k).round()]


def frame_circles(files: Mapping[str, Mapping[str, Path]],
                  frames_per_camera: int = FRAMES_PER_CAMERA) -> dict[str, ImageCircle]:
    """The image circle of each camera of ``files[camera][view]`` (image paths) that has one,
    from up to ``frames_per_camera`` of its frames spread over the views."""
    out = {}
    for cam, views in files.items():
        paths = [Path(views[v]) for v in sorted(views)]
        circle = lit_disc(read_image(p) for p in _spread(paths, frames_per_camera))
        if circle is not None:
            out[cam] = circle
    return out


def set_image_circles(cal: Calibration, circles: Mapping[str, ImageCircle]) -> None:
    """Record ``circles`` (camera -> circle) in ``cal.extra["image_circle"]``; nothing for none."""
    if circles:
        cal.extra[EXTRA_KEY] = {cam: c.to_dict() for cam, c in circles.items()}


def image_circle_of(cal: Calibration, cam: str) -> ImageCircle | None:
    """The image circle recorded for camera ``cam`` of ``cal``, or None."""
    d = (cal.extra or {}).get(EXTRA_KEY, {}).get(cam)
    return None if d is None else ImageCircle.from_dict(d)


def inside_image_circle(cal: Calibration, cam: str, grid: PixelGrid) -> np.ndarray:
    """Mask (H', W') of the nodes of ``grid`` inside camera ``cam``'s image circle (all True
    for a camera without one)."""
    circle = image_circle_of(cal, cam)
    if circle is None:
        return np.ones(grid.shape, dtype=bool)
    return circle.contains(grid.points()).reshape(grid.shape)
