"""Choose the views of a recording worth calibrating from, as Kalibr does for bags.

A 30 Hz recording of a slow sweep holds thousands of near-identical views: they add solve time,
not information. Rules (``--select``, comma-separated):

- ``all``: every frame set is a view;
- ``motion[:PX]``: keep a frame set only when the detected target moved in the image by at least
  PX pixels in some camera since the last kept set, or a camera sees it anew (fewer than 4
  corners in common); sets without the target in any camera are dropped. The motion is the 90th
  percentile of the displacements of the corners seen in both: a board turning about its own
  axis (a turntable) moves its edges, not its centre, and one misplaced corner does not count
  (with fewer than 10 corners in common, the median: there one corner would be the percentile).
  PX defaults to 1 % of the image diagonal (sensor noise moves corners by hundredths of a pixel);
- ``time:S``: keep a frame set only at least S seconds after the last kept one (Kalibr's
  ``--bag-freq`` 1/S); sets dropped so are not even detected.

``motion`` and ``time`` combine (both must hold). Each decision is recorded with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigcal.calib.detect import Detection
from rigcal.calib.errors import InputError

#: default motion threshold, as a fraction of the image diagonal
DEFAULT_MOTION_FRACTION = 0.01
#: the percentile of the corner displacements taken as the target's motion ...
MOTION_PERCENTILE = 90.0
#: ... with at least this many corners in common; the median with fewer
MIN_CORNERS_FOR_PERCENTILE = 10
#: slack of the time rule (s): nanosecond stamps of a 30 Hz camera are 33333333 ns apart, not 1/30 s
TIME_SLACK_S = 1e-6
#: fewer corners in common than this with the last kept view: the target counts as seen anew
MIN_COMMON_CORNERS = 4


@dataclass(frozen=True)
class SelectionOptions:
    """``motion``: apply the target-motion rule, ``min_motion_px`` its threshold (pixels; None: 1 %
    of the image diagonal); ``min_interval_s``: least time between kept views (seconds, 0: none)."""

    motion: bool = True
    min_motion_px: float | None = None
    min_interval_s: float = 0.0

    @property
    def keeps_all(self) -> bool:
        return not self.motion and self.min_interval_s <= 0

    def describe(self) -> str:
        terms = []
        if self.motion:
            terms.append("motion" if self.min_motion_px is None else f"motion:{self.min_motion_px:g}")
        if self.min_interval_s > 0:
            terms.append(f"time:{self.min_interval_s:g}")
        return ",".join(terms) or "all"


def parse_selection(text: str | None) -> SelectionOptions:
    """``--select`` text -> options: ``all``, ``motion``, ``motion:PX``, ``time:S``, ``motion:PX,time:S``."""
    if text is None or text.strip() == "":
        return SelectionOptions()
    motion, px, interval = False, None, 0.0
    for term in (t.strip() for t in text.split(",")):
        name, _, value = term.partition(":")
        try:
            if name == "all" and not value:
                continue
            if name == "motion":
                motion = True
                px = float(value) if value else None
                if px is not None and not (np.isfinite(px) and px >= 0):
                    raise ValueError
                continue
            if name == "time" and value:
                interval = float(value)
                if not (np.isfinite(interval) and interval >= 0):
                    raise ValueError
                continue
        except ValueError:
            pass
        raise InputError(f"--select {text!r}: {term!r} is not a rule; use all, motion, motion:PIXELS, "
                         "time:SECONDS or motion:PIXELS,time:SECONDS")
    if "all" in [t.strip() for t in text.split(",")] and (motion or interval > 0):
        raise InputError(f"--select {text!r}: 'all' goes alone")
    return SelectionOptions(motion=motion, min_motion_px=px, min_interval_s=interval)


def target_motion_px(a: Detection, b: Detection) -> float:
    """The 90th percentile of the displacements (pixels) of the corners seen in both detections
    (their median when fewer than 10 are common); inf when they share fewer than
    :data:`MIN_COMMON_CORNERS` corners."""
    common, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    if common.size < MIN_COMMON_CORNERS:
        return float("inf")
    pct = MOTION_PERCENTILE if common.size >= MIN_CORNERS_FOR_PERCENTILE else 50.0
    return float(np.percentile(np.linalg.norm(a.q[ia] - b.q[ib], axis=1), pct))


@dataclass
class FrameSelector:
    """Decides, frame set by frame set in time order, which become views; records why.

    Call :meth:`too_soon` before detecting (the time rule needs no detection), then :meth:`offer`
    with the detections of every camera.
    """

    options: SelectionOptions
    kept: list[dict[str, Any]] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=lambda: {"too_soon": 0, "no_target": 0, "still": 0})
    threshold_px: float | None = None
    _last_time: float | None = None
    _last: dict[str, Detection] = field(default_factory=dict)

    def too_soon(self, stamp_s: float) -> bool:
        """True (and the set counted as dropped) when ``stamp_s`` is within the least interval of the last kept set."""
        if self._last_time is not None and stamp_s - self._last_time < self.options.min_interval_s - TIME_SLACK_S:
            self.dropped["too_soon"] += 1
            return True
        return False

    def offer(self, view: str, stamp_s: float, detections: dict[str, Detection],
              sizes: dict[str, tuple[int, int]], info: dict[str, Any] | None = None) -> bool:
        """Whether the frame set ``view`` at ``stamp_s`` (seconds) is kept; ``detections[camera]``,
        ``sizes[camera]`` = (width, height) pixels; ``info`` is recorded with a kept view."""
        reason = "every frame" if self.options.keeps_all else "time step"
        if self.options.motion:
            if self.threshold_px is None:
                diag = max(float(np.hypot(*s)) for s in sizes.values())
                self.threshold_px = (self.options.min_motion_px if self.options.min_motion_px is not None
                                     else DEFAULT_MOTION_FRACTION * diag)
            seen = {c: d for c, d in detections.items() if len(d)}
            if not seen:
                self.dropped["no_target"] += 1
                return False
            moved = {c: (target_motion_px(d, self._last[c]) if c in self._last else float("inf"))
                     for c, d in seen.items()}
            most = max(moved.values())
            if most < self.threshold_px:
                self.dropped["still"] += 1
                return False
            if not self.kept:
                reason = "first view"
            elif np.isinf(most):
                reason = "target seen anew by " + ", ".join(c for c, m in moved.items() if np.isinf(m))
            else:
                reason = f"target moved {most:.1f} px"
            self._last.update(seen)
        self._last_time = stamp_s
        self.kept.append({"view": view, "stamp_s": float(stamp_s), "reason": reason, **(info or {})})
        return True

    def record(self) -> dict[str, Any]:
        """The selection as plain data: rule, threshold, kept views with reasons, dropped counts."""
        offered = len(self.kept) + sum(self.dropped.values())
        return {
            "rule": self.options.describe(),
            "min_motion_px": self.threshold_px if self.options.motion else None,
            "min_interval_s": self.options.min_interval_s,
            "offered": offered,
            "kept": len(self.kept),
            "dropped": dict(self.dropped),
            "dropped_fraction": (offered - len(self.kept)) / offered if offered else 0.0,
            "views": list(self.kept),
        }
