"""numpy images to Qt pixmaps, with the detected corners drawn; heatmaps as colour images."""

from __future__ import annotations

import cv2
import numpy as np
from PySide6.QtGui import QImage, QPixmap


def to_rgb8(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) BGR, uint8 or uint16 -> (H, W, 3) RGB uint8."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)


def qimage(rgb: np.ndarray) -> QImage:
    """(H, W, 3) RGB uint8 -> QImage (a copy: the array may go away)."""
    rgb = np.ascontiguousarray(rgb)
    h, w = rgb.shape[:2]
    return QImage(rgb.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


def frame_pixmap(image: np.ndarray, q: np.ndarray | None, width: int) -> QPixmap:
    """The frame scaled to ``width`` pixels with the corners ``q`` (N, 2, full-size px) as green dots."""
    h, w = image.shape[:2]
    s = max(width, 16) / w
    small = cv2.resize(np.asarray(image), (max(int(round(w * s)), 1), max(int(round(h * s)), 1)),
                       interpolation=cv2.INTER_AREA)
    rgb = to_rgb8(small)
    if q is not None and len(q):
        # pixel centres: a full-size coordinate u maps to (u + 0.5) * s - 0.5
        for u, v in (np.asarray(q, dtype=float).reshape(-1, 2) + 0.5) * s - 0.5:
            cv2.circle(rgb, (int(round(u)), int(round(v))), 2, (40, 220, 60), -1, lineType=cv2.LINE_AA)
    return QPixmap.fromImage(qimage(rgb))


def heatmap_pixmap(counts: np.ndarray, width: int, aspect: float | None = None) -> QPixmap:
    """A (rows, cols) count grid as a colour image ``width`` wide and ``width / aspect`` high
    (``aspect`` = the image's width / height; default: square cells); empty cells dark, most counts yellow."""
    c = np.asarray(counts, dtype=float)
    top = c.max() if c.size and c.max() > 0 else 1.0
    grey = np.round(255 * np.sqrt(c / top)).astype(np.uint8)  # sqrt: a few corners still show
    rows, cols = grey.shape
    height = max(int(round(width / aspect if aspect else width * rows / max(cols, 1))), 1)
    big = cv2.resize(grey, (width, height), interpolation=cv2.INTER_NEAREST)
    rgb = cv2.cvtColor(cv2.applyColorMap(big, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    return QPixmap.fromImage(qimage(rgb))


def colour_scale_pixmap(width: int, height: int = 10) -> QPixmap:
    """The colour scale of :func:`heatmap_pixmap`, left (no corners) to right (the most), with
    the same square-root spacing: a bar ``width`` × ``height`` px."""
    ramp = np.linspace(0.0, 1.0, max(width, 2))
    grey = np.round(255 * np.sqrt(ramp)).astype(np.uint8)[None, :].repeat(max(height, 1), axis=0)
    rgb = cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    return QPixmap.fromImage(qimage(rgb))
