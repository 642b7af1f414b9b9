"""The worker side of the batch detection pool (``detections.detect_images``).

A worker process imports this module only, so that it starts on OpenCV, NumPy, the detector and
the image reader (about 0.2 s of CPU in a fresh interpreter, against 0.6 s for the whole capture
package); the fork server the workers come from imports it once (:data:`PRELOAD`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rigcal.calib.detect import Detection, detect
from rigcal.calib.io.images import read_image
from rigcal.calib.targets import Target

#: what the fork server imports before it forks the workers
PRELOAD = ("cv2", "numpy", "rigcal.calib.detect", "rigcal.calib.io.images", __name__)

#: one image's result as a worker sends it: ids (N,) int64, pixels (N, 2) float64, rejected ids
#: (K,) int64, the finder and the image size (width, height); the board points are the target's,
#: looked up again by id on the receiving side (:func:`expand`), half the bytes of a Detection
Compact = tuple[np.ndarray, np.ndarray, np.ndarray, str, tuple[int, int]]

# the target is sent once, as its spec, when a worker starts
_TARGET: Target | None = None


def start(target_spec: dict[str, Any]) -> None:
    """A worker's initializer: the target from its spec, OpenCV on one thread (one worker per
    core: OpenCV's own threads would only contend)."""
    import cv2

    from rigcal.calib.targets import Target as TargetClass

    global _TARGET
    _TARGET = TargetClass.from_dict(target_spec)
    cv2.setNumThreads(1)


def ready() -> int:
    """A worker's first task, done once its initializer has run: its process id."""
    import os

    return os.getpid()


def detect_files(paths: list[str], method: str) -> list[Compact]:
    """Read and detect each image of ``paths`` (one chunk of the batch), in order."""
    if _TARGET is None:
        raise RuntimeError("detection worker used before its initializer set the target")
    out = []
    for path in paths:
        image = read_image(Path(path))
        d = detect(_TARGET, image, method=method)
        out.append((d.ids, d.q, d.rejected, d.finder, (image.shape[1], image.shape[0])))
    return out


def expand(target: Target, compact: list[Compact]) -> list[tuple[Detection, tuple[int, int]]]:
    """A worker's results as (Detection, size) pairs, the board points looked up in ``target``."""
    all_ids, p = target.corners()
    return [(Detection(ids, q, p[np.searchsorted(all_ids, ids)], rejected, finder), size)
            for ids, q, rejected, finder, size in compact]
