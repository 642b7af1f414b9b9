"""Quality gates of one shot: target found, corner count, sharpness at the corners, exposure,
motion between two shots, stereo skew.

Each measure is a number a technician can read; a gate compares it with a threshold of
:class:`GateConfig`. :func:`evaluate_shot` returns a :class:`GateResult` whose ``failed`` list
says in words what was wrong ("cam1: 3 corners, need 12").

Sharpness: for a step edge blurred by a Gaussian of standard deviation σ (pixels) with intensity
step Δ, the largest gradient is Δ / (σ √(2π)); so σ = Δ / (√(2π) · max|∇I|) estimates the blur
from a small patch around each corner (Δ = the patch's 95th − 5th percentile). The gate keeps the
median over corners (robust to a few corners on the board's edge).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from rigcal.calib.errors import InputError

_SQRT_2PI = math.sqrt(2.0 * math.pi)


@dataclass(frozen=True)
class GateConfig:
    """Thresholds (plan field ``gates``). Pixels, seconds, fractions in [0, 1], 8-bit grey levels."""

    require_target: bool = True
    require_all_cameras: bool = True
    min_corners: int = 6
    max_edge_sigma_px: float = 2.5
    max_saturated: float = 0.6
    min_white_level: float = 40.0
    min_contrast: float = 30.0
    motion_check: bool = True
    max_motion_px: float = 0.5
    max_skew_s: float = 0.005
    patch_radius_px: int = 6

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> GateConfig:
        """Build from a plan's ``gates`` mapping; unknown names or bad values raise InputError."""
        d = dict(d or {})
        known = {f.name: f for f in fields(cls)}
        out: dict[str, Any] = {}
        for k, v in d.items():
            if k not in known:
                raise InputError(f"unknown gate {k!r}; known gates: {', '.join(known)}")
            default = known[k].default
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise InputError(f"gate {k} must be true or false, found {v!r}")
            elif isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise InputError(f"gate {k} must be a non-negative number, found {v!r}")
            elif isinstance(default, int) and int(v) != v:
                raise InputError(f"gate {k} must be a whole number, found {v!r}")
            out[k] = type(default)(v)
        return cls(**out)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class CameraGate:
    """The measures of one camera's frame (``None`` where a measure needs corners that were not found)."""

    found: bool
    corners: int
    edge_sigma_px: float | None
    saturated: float
    white_level: float
    contrast: float
    motion_px: float | None = None


@dataclass
class GateResult:
    """Measures of every camera plus the stereo skew, and the list of failed checks (empty = pass)."""

    cameras: dict[str, CameraGate]
    skew_s: float
    failed: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "failed": list(self.failed), "skew_s": float(self.skew_s),
                "cameras": {c: {k: _num(v) for k, v in asdict(g).items()} for c, g in self.cameras.items()}}


def _num(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    return v


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) BGR, uint8 or uint16 -> (H, W) float64 on the 8-bit scale."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].astype(np.float64) @ np.array([0.114, 0.587, 0.299])
    img = img.astype(np.float64)
    if np.asarray(image).dtype == np.uint16:
        img = img / 257.0
    return img


def edge_sigma_px(gray: np.ndarray, q: np.ndarray, radius: int = 6) -> float | None:
    """Median blur σ (pixels) of the edges around corners ``q`` (N, 2); None when no patch is usable.

    The patch around a corner reaches 0.45 of the way to its nearest neighbour (at least ``radius``),
    so that it holds both square colours in full even when the image is blurred. The central
    difference of the Sobel filter puts the floor near 0.8 px for a perfectly sharp edge.
    """
    import cv2

    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    if len(q) == 0:
        return None
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8.0)  # scale 1/8: a true derivative
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8.0)
    mag = np.hypot(gx, gy)
    if len(q) > 1:
        d2 = np.sum((q[:, None, :] - q[None, :, :]) ** 2, axis=2)
        np.fill_diagonal(d2, np.inf)
        reach = np.clip(0.45 * np.sqrt(d2.min(axis=1)), radius, 40).astype(int)
    else:
        reach = np.full(1, radius)
    h, w = gray.shape
    # the patches of one size go through np.percentile together (the values of one call each)
    by_size: dict[int, list[tuple[int, int, int]]] = {}
    for k, ((u, v), r_) in enumerate(zip(q, reach)):
        c, r = int(round(u)), int(round(v))
        if c - r_ < 1 or r - r_ < 1 or c + r_ >= w - 1 or r + r_ >= h - 1:
            continue
        by_size.setdefault(int(r_), []).append((k, c, r))
    sig_of: dict[int, float] = {}
    for r_, at in by_size.items():
        patches = np.stack([gray[r - r_:r + r_ + 1, c - r_:c + r_ + 1] for _, c, r in at])
        lo, hi = np.percentile(patches.reshape(len(at), -1), [5, 95], axis=1)
        for (k, c, r), lo_k, hi_k in zip(at, lo, hi):
            m = float(mag[r - r_:r + r_ + 1, c - r_:c + r_ + 1].max())
            if hi_k - lo_k < 10 or m <= 0:  # no edge to measure (corner off the pattern or in shadow)
                continue
            sig_of[k] = (hi_k - lo_k) / (_SQRT_2PI * m)
    sig = [sig_of[k] for k in sorted(sig_of)]
    return float(np.median(sig)) if sig else None


def board_mask(shape: tuple[int, int], q: np.ndarray) -> np.ndarray:
    """(H, W) bool mask of the convex hull of the corners ``q`` (N, 2); all True when < 3 corners."""
    import cv2

    if len(q) < 3:
        return np.ones(shape, dtype=bool)
    hull = cv2.convexHull(np.round(np.asarray(q)).astype(np.int32).reshape(-1, 1, 2))
    mask = np.zeros(shape, dtype=np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool) if mask.any() else np.ones(shape, dtype=bool)


def exposure_measures(gray: np.ndarray, q: np.ndarray) -> tuple[float, float, float]:
    """(saturated fraction, white level, contrast) over the board region (8-bit scale)."""
    vals = gray[board_mask(gray.shape, q)]
    lo, hi = np.percentile(vals, [5, 95])
    return float(np.mean(vals >= 254.5)), float(hi), float(hi - lo)


def motion_px(det_a: Any, det_b: Any) -> float | None:
    """Median displacement (pixels) of the corners two detections share; None when they share none."""
    if det_a is None or det_b is None or len(det_a) == 0 or len(det_b) == 0:
        return None
    ia = {int(i): k for k, i in enumerate(np.asarray(det_a.ids))}
    pairs = [(ia[int(i)], k) for k, i in enumerate(np.asarray(det_b.ids)) if int(i) in ia]
    if not pairs:
        return None
    a = np.asarray(det_a.q)[[p[0] for p in pairs]]
    b = np.asarray(det_b.q)[[p[1] for p in pairs]]
    return float(np.median(np.linalg.norm(a - b, axis=1)))


def evaluate_shot(images: dict[str, np.ndarray], detections: dict[str, Any], skew_s: float,
                  config: GateConfig, second: dict[str, Any] | None = None) -> GateResult:
    """Measure and judge one shot.

    ``images`` camera -> image; ``detections`` camera -> Detection (``ids``, ``q`` (N, 2), ``len``);
    ``second`` camera -> Detection of a second grab at the same pose, for the motion check.
    """
    cams: dict[str, CameraGate] = {}
    failed: list[str] = []
    found_any = False
    for cam, img in images.items():
        det = detections.get(cam)
        n = 0 if det is None else len(det)
        q = np.zeros((0, 2)) if n == 0 else np.asarray(det.q, dtype=np.float64)
        gray = to_gray(img)
        sat, white, contrast = exposure_measures(gray, q)
        g = CameraGate(found=n > 0, corners=n, edge_sigma_px=edge_sigma_px(gray, q, config.patch_radius_px),
                       saturated=sat, white_level=white, contrast=contrast)
        if second is not None:
            g.motion_px = motion_px(det, second.get(cam))
        cams[cam] = g
        found_any |= n > 0
        if n == 0:
            if config.require_target and config.require_all_cameras:
                failed.append(f"{cam}: target not found")
            continue
        if n < config.min_corners:
            failed.append(f"{cam}: {n} corners, need {config.min_corners}")
        if g.edge_sigma_px is not None and g.edge_sigma_px > config.max_edge_sigma_px:
            failed.append(f"{cam}: blurred, edge sigma {g.edge_sigma_px:.2f} px > {config.max_edge_sigma_px:g}")
        if sat > config.max_saturated:
            failed.append(f"{cam}: over-exposed, {100 * sat:.0f} % of the board saturated")
        if white < config.min_white_level:
            failed.append(f"{cam}: under-exposed, white level {white:.0f} < {config.min_white_level:g}")
        if contrast < config.min_contrast:
            failed.append(f"{cam}: low contrast {contrast:.0f} < {config.min_contrast:g}")
        if g.motion_px is not None and g.motion_px > config.max_motion_px:
            failed.append(f"{cam}: moving, corners shifted {g.motion_px:.2f} px between two shots")
    if config.require_target and not found_any and not (config.require_all_cameras and failed):
        failed.append("target not found in any camera")
    if len(images) > 1 and abs(skew_s) > config.max_skew_s:
        failed.append(f"stereo skew {1e3 * abs(skew_s):.2f} ms > {1e3 * config.max_skew_s:g} ms")
    return GateResult(cams, float(skew_s), failed)
