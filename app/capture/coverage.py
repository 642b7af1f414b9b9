"""Coverage guidance: what the captured views already pin down, and what is still missing.

Per camera, as poses land:

- a heatmap of corner counts over the image (``grid`` cells) and the 20 % bands/corners without any;
- ROS camera_calibration's X / Y / size / skew measures per view and their progress bars
  (``calibrator.py``: ``get_parameters``, ``param_ranges = [0.7, 0.7, 0.4, 0.5]``; X and Y shrink the
  image by half the board, size = sqrt(board area / image area), skew from the angle at the
  top-right outer corner);
- the spread of board tilt about the camera's x and y axes and of board distance, from a pose per
  view. The pose comes from the view's homography H (board plane -> pixels) and a focal length
  estimated from all views with the principal point at the image centre and square pixels
  (Zhang 1998, "A flexible new technique for camera calibration", eqs. (3)-(4): h1ᵀ ω h2 = 0 and
  h1ᵀ ω h1 = h2ᵀ ω h2 with ω = K⁻ᵀK⁻¹; here with ω = diag(1/f², 1/f², 1) after moving the principal
  point to the origin, a linear least-squares problem in 1/f²), then r1, r2, t from K⁻¹H (Zhang §3.1);
- a plain list of what is missing ("no corners in the left 20 % of cam1", "no tilt beyond +20° about
  x in cam0"), and for a stage with free axes, suggested stage positions: each view's features
  (board centre, extent, tilt, distance) are fitted as a quadratic function of the stage axes, a grid
  of candidate positions within the soft limits is predicted, and positions are picked greedily to
  cover the most missing items, preferring the least extrapolation from poses already seen.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigcal.drivers.protocols import Axis

#: ROS camera_calibration progress ranges of X, Y, size, skew
ROS_PARAM_RANGES = (0.7, 0.7, 0.4, 0.5)
_REGIONS = {
    "left": (0, 0.2, 0, 1), "right": (0.8, 1, 0, 1), "top": (0, 1, 0, 0.2), "bottom": (0, 1, 0.8, 1),
    "top-left corner": (0, 0.2, 0, 0.2), "top-right corner": (0.8, 1, 0, 0.2),
    "bottom-left corner": (0, 0.2, 0.8, 1), "bottom-right corner": (0.8, 1, 0.8, 1),
}


def outside_corners(q: np.ndarray, p_board: np.ndarray) -> np.ndarray:
    """The detected corners at the board's outer extremes (4, 2): up-left, up-right, down-right,
    down-left in board coordinates (x right, y down), so partial detections work too."""
    x, y = p_board[:, 0], p_board[:, 1]
    idx = [np.argmin(x + y), np.argmax(x - y), np.argmax(x + y), np.argmax(y - x)]
    return q[idx]


def ros_parameters(q: np.ndarray, p_board: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """ROS camera_calibration's [X, Y, size, skew] of one view, each in [0, 1]."""
    w, h = size_wh
    ul, ur, dr, dl = outside_corners(q, p_board)
    a, b, c = ur - ul, dr - ur, dl - dr
    p, qq = b + c, a + b
    area = abs(p[0] * qq[1] - p[1] * qq[0]) / 2.0
    ab, cb = ul - ur, dr - ur
    denom = np.linalg.norm(ab) * np.linalg.norm(cb)
    ang = math.acos(float(np.clip(ab @ cb / denom, -1, 1))) if denom > 0 else math.pi / 2
    skew = min(1.0, 2.0 * abs(math.pi / 2 - ang))
    border = math.sqrt(area)
    px = min(1.0, max(0.0, (float(np.mean(q[:, 0])) - border / 2) / max(w - border, 1e-9)))
    py = min(1.0, max(0.0, (float(np.mean(q[:, 1])) - border / 2) / max(h - border, 1e-9)))
    return np.array([px, py, math.sqrt(area / (w * h)), skew])


def board_homography(q: np.ndarray, p_board: np.ndarray) -> np.ndarray | None:
    """H (3, 3) with q ~ H [x, y, 1] (board plane z = 0, metres -> pixels); None for < 4 points."""
    import cv2

    if len(q) < 4:
        return None
    H, _ = cv2.findHomography(p_board[:, :2].astype(np.float64), q.astype(np.float64), 0)
    return H


def estimate_focal(homographies: list[np.ndarray], centre: tuple[float, float]) -> float | None:
    """Focal length (pixels) from board homographies, principal point ``centre`` and square pixels
    (Zhang 1998 eqs. (3)-(4) with ω = diag(1/f², 1/f², 1)); None when the views are all fronto-parallel."""
    T = np.array([[1, 0, -centre[0]], [0, 1, -centre[1]], [0, 0, 1]], dtype=np.float64)
    rows, rhs = [], []
    for H in homographies:
        G = T @ H
        G = G / np.linalg.norm(G[:, :2])
        h1, h2 = G[:, 0], G[:, 1]
        # h1ᵀωh2 = 0: (h11 h12 + h21 h22) x + h31 h32 = 0, x = 1/f²
        rows.append(h1[0] * h2[0] + h1[1] * h2[1])
        rhs.append(-h1[2] * h2[2])
        # h1ᵀωh1 - h2ᵀωh2 = 0
        rows.append(h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2)
        rhs.append(-(h1[2] ** 2 - h2[2] ** 2))
    a, b = np.asarray(rows), np.asarray(rhs)
    if len(a) == 0 or float(a @ a) == 0:
        return None
    x = float(a @ b / (a @ a))
    if not math.isfinite(x) or x <= 0:
        return None
    return 1.0 / math.sqrt(x)


def pose_from_homography(H: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_board (3, 3), t_cam_board (3,) metres) from H = K [r1 r2 t] / λ (Zhang 1998 §3.1)."""
    B = np.linalg.solve(K, H)
    lam = 1.0 / np.linalg.norm(B[:, 0])
    if B[2, 2] * lam < 0:  # the board lies in front of the camera: t_z > 0
        lam = -lam
    r1, r2, t = lam * B[:, 0], lam * B[:, 1], lam * B[:, 2]
    R = np.column_stack([r1, r2, np.cross(r1, r2)])
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1, 1, -1]) @ Vt
    return R, t


def tilt_angles(R: np.ndarray) -> tuple[float, float]:
    """Board tilt (radians) about the camera x and y axes: the board normal n = R[:, 2] is
    R_x(θx) R_y(θy) ẑ, so θx = atan2(-n_y, n_z), θy = atan2(n_x, n_z)."""
    n = R[:, 2]
    if n[2] < 0:  # the normal's sign is arbitrary: take the one pointing away from the camera
        n = -n
    return math.atan2(-n[1], n[2]), math.atan2(n[0], n[2])


@dataclass
class View:
    """One camera's detection in one pose, reduced to what coverage needs."""

    index: int
    camera: str
    size_wh: tuple[int, int]
    q: np.ndarray
    p_board: np.ndarray
    stage: dict[str, float]
    ros: np.ndarray
    H: np.ndarray | None


@dataclass
class CameraCoverage:
    """Coverage of one camera. Angles in degrees (they are read by people), distance in metres."""

    camera: str
    views: int
    corners: int
    heatmap: np.ndarray
    cell_fraction: float
    ros_progress: dict[str, float]
    ros_good_enough: bool
    focal_px: float | None
    tilt_x_deg: tuple[float, float] | None
    tilt_y_deg: tuple[float, float] | None
    distance_m: tuple[float, float] | None
    missing: list[str]
    gaps: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"views": self.views, "corners": self.corners, "heatmap": self.heatmap.tolist(),
                "cell_fraction": self.cell_fraction, "ros_progress": self.ros_progress,
                "ros_good_enough": self.ros_good_enough, "focal_px": self.focal_px,
                "tilt_x_deg": self.tilt_x_deg, "tilt_y_deg": self.tilt_y_deg, "distance_m": self.distance_m,
                "missing": self.missing, "gaps": self.gaps}


@dataclass
class CoverageReport:
    cameras: dict[str, CameraCoverage]
    missing: list[str]
    suggestions: list[dict[str, Any]] = field(default_factory=list)
    unreachable: list[str] = field(default_factory=list)

    @property
    def under_covered(self) -> bool:
        return bool(self.missing)

    def to_dict(self) -> dict[str, Any]:
        return {"under_covered": self.under_covered, "missing": self.missing,
                "suggestions": self.suggestions, "unreachable": self.unreachable,
                "cameras": {c: v.to_dict() for c, v in self.cameras.items()}}

    def text(self) -> str:
        return coverage_text(self.to_dict())


def coverage_text(d: dict[str, Any]) -> str:
    """A few lines for people from a CoverageReport's dict: per camera its views, the ROS bars and
    what is missing; then the suggested poses and what no stage position can give."""
    lines = []
    for c, cc in d.get("cameras", {}).items():
        bars = "  ".join(f"{k} {100 * v:.0f} %" for k, v in cc["ros_progress"].items())
        lines.append(f"{c}: {cc['views']} views, {100 * cc['cell_fraction']:.0f} % of the image cells; {bars}")
        if cc.get("gaps"):
            lines.append(f"  {c} still needs: {', '.join(cc['gaps'])}")
    if not d.get("missing"):
        lines.append("coverage: nothing missing")
    for sg in d.get("suggestions", []):
        pos = position_text(sg["position"])
        lines.append(f"suggested pose {pos}: {sg.get('summary') or '; '.join(sg['covers'])}")
    if d.get("unreachable"):
        lines.append(f"no stage position gives: {'; '.join(d['unreachable'])}")
    return "\n".join(lines)


@dataclass
class _Need:
    """A missing item as a test on predicted features of one camera."""

    camera: str
    text: str
    kind: str  # region | tilt_x | tilt_y | depth
    region: tuple[float, float, float, float] | None = None
    threshold: float = 0.0
    threshold2: float = 0.0
    short: str = ""


class Coverage:
    """Accumulates detections pose by pose and reports coverage (see the module docstring).

    ``axes`` the stage's axes (name -> Axis with soft limits) for suggestions; ``grid`` (cols, rows)
    of the heatmap; ``min_tilt_deg`` the tilt a calibration wants about each axis; ``min_distance_ratio``
    the far/near ratio it wants; ``min_views`` views per camera; ``region_min_corners`` corners a
    20 % band must hold; ``candidates`` random stage positions (from ``seed``) tried for suggestions,
    besides a grid.
    """

    def __init__(self, axes: dict[str, Axis] | None = None, *, grid: tuple[int, int] = (10, 10),
                 min_tilt_deg: float = 20.0, min_distance_ratio: float = 1.25, min_views: int = 8,
                 region_min_corners: int = 4, max_suggestions: int = 8, focal_px: dict[str, float] | None = None,
                 candidates: int = 3000, seed: int = 0, max_tilt_deg: float = 40.0,
                 extrapolation_weight: float = 1.0) -> None:
        self.axes = dict(axes or {})
        self.grid = grid
        self.min_tilt_deg = min_tilt_deg
        self.min_distance_ratio = min_distance_ratio
        self.min_views = min_views
        self.region_min_corners = region_min_corners
        self.max_suggestions = max_suggestions
        self.focal_px = dict(focal_px or {})
        self.candidates = candidates
        self.max_tilt_deg = max_tilt_deg
        self.extrapolation_weight = extrapolation_weight
        self.seed = seed
        self.views: list[View] = []

    def add_view(self, index: int, detections: dict[str, Any], sizes_hw: dict[str, tuple[int, int]],
                 stage_position: dict[str, float] | None = None) -> None:
        """Add one pose: camera -> Detection (``q`` (N, 2), ``p_board`` (N, 3)), camera -> (H, W)."""
        for cam, det in detections.items():
            if det is None or len(det) < 4:
                continue
            q = np.asarray(det.q, dtype=np.float64).reshape(-1, 2)
            p = np.asarray(det.p_board, dtype=np.float64).reshape(-1, 3)
            h, w = sizes_hw[cam][:2]
            self.views.append(View(index, cam, (int(w), int(h)), q, p, dict(stage_position or {}),
                                   ros_parameters(q, p, (w, h)), board_homography(q, p)))

    # ---- measures -------------------------------------------------------------------------
    def cameras(self) -> list[str]:
        return sorted({v.camera for v in self.views})

    def _focal(self, cam: str, views: list[View]) -> float | None:
        if cam in self.focal_px:
            return self.focal_px[cam]
        w, h = views[0].size_wh
        return estimate_focal([v.H for v in views if v.H is not None], ((w - 1) / 2, (h - 1) / 2))

    def view_poses(self, cam: str) -> list[tuple[View, float, float, float]]:
        """(view, tilt_x rad, tilt_y rad, distance m) of every view of ``cam`` with a homography."""
        views = [v for v in self.views if v.camera == cam]
        if not views:
            return []
        w, h = views[0].size_wh
        f = self._focal(cam, views)
        if f is None or not (0.05 * max(w, h) < f < 50 * max(w, h)):
            f = float(max(w, h))  # fronto-parallel views tell nothing: assume a ~53° field of view
        K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
        out = []
        for v in views:
            if v.H is None:
                continue
            R, t = pose_from_homography(v.H, K)
            tx, ty = tilt_angles(R)
            out.append((v, tx, ty, float(np.linalg.norm(t))))
        return out

    def camera_report(self, cam: str) -> tuple[CameraCoverage, list[_Need]]:
        views = [v for v in self.views if v.camera == cam]
        w, h = views[0].size_wh
        cols, rows = self.grid
        q = np.concatenate([v.q for v in views])
        heat, _, _ = np.histogram2d(q[:, 1], q[:, 0], bins=[rows, cols], range=[[-0.5, h - 0.5], [-0.5, w - 0.5]])
        missing: list[str] = []
        gaps: list[str] = []
        needs: list[_Need] = []
        if len(views) < self.min_views:
            missing.append(f"only {len(views)} views of the target in {cam}; {self.min_views} or more wanted")
            gaps.append(f"views (only {len(views)} of {self.min_views})")
        for name, (u0, u1, v0, v1) in _REGIONS.items():
            inside = ((q[:, 0] >= u0 * w - 0.5) & (q[:, 0] < u1 * w - 0.5)
                      & (q[:, 1] >= v0 * h - 0.5) & (q[:, 1] < v1 * h - 0.5))
            if int(inside.sum()) < self.region_min_corners:
                what = f"the {name} 20 %" if "corner" not in name else f"the {name} (20 % × 20 %)"
                text = f"no corners in {what} of {cam}"
                missing.append(text)
                gaps.append(f"corners in the {name}" + (" 20 %" if "corner" not in name else ""))
                needs.append(_Need(cam, text, "region", (u0, u1, v0, v1), short=gaps[-1]))
        ros = np.array([v.ros for v in views])
        lo = np.array([ros[:, 0].min(), ros[:, 1].min(), 0.0, 0.0])  # ROS: no reward for small size/skew
        hi = ros.max(axis=0)
        prog = np.minimum((hi - lo) / np.array(ROS_PARAM_RANGES), 1.0)
        ros_progress = {k: float(p) for k, p in zip(("X", "Y", "size", "skew"), prog)}
        poses = self.view_poses(cam)
        tilt_x = tilt_y = dist = None
        if poses:
            tx = np.degrees([p[1] for p in poses])
            ty = np.degrees([p[2] for p in poses])
            d = np.array([p[3] for p in poses])
            tilt_x = (float(tx.min()), float(tx.max()))
            tilt_y = (float(ty.min()), float(ty.max()))
            dist = (float(d.min()), float(d.max()))
            for axis, arr in (("x", tx), ("y", ty)):
                # both senses: a board turned one way only leaves the solver leaning on that side
                for sign, reached in ((+1, arr.max() >= self.min_tilt_deg), (-1, arr.min() <= -self.min_tilt_deg)):
                    if not reached:
                        text = (f"no tilt beyond {'+' if sign > 0 else '-'}{self.min_tilt_deg:g}° about {axis} "
                                f"in {cam} (seen {arr.min():.0f}° … {arr.max():.0f}°)")
                        missing.append(text)
                        gaps.append(f"tilt beyond {'+' if sign > 0 else '-'}{self.min_tilt_deg:g}° about {axis}")
                        needs.append(_Need(cam, text, f"tilt_{axis}", short=gaps[-1],
                                           threshold=sign * math.radians(self.min_tilt_deg)))
            if d.max() < self.min_distance_ratio * d.min():
                text = (f"board distance in {cam} only {d.min():.2f}–{d.max():.2f} m; add views "
                        f"{100 * (self.min_distance_ratio - 1):.0f} % nearer or farther")
                missing.append(text)
                gaps.append(f"distances beyond {d.min():.2f}–{d.max():.2f} m")
                needs.append(_Need(cam, text, "depth", threshold=float(d.min()), threshold2=float(d.max()),
                                   short=gaps[-1]))
        cc = CameraCoverage(cam, len(views), int(len(q)), heat.astype(int), float(np.mean(heat > 0)),
                            ros_progress, bool(len(views) >= 40 or all(p >= 1.0 for p in prog)),
                            self._focal(cam, views) if views else None, tilt_x, tilt_y, dist, missing, gaps)
        return cc, needs

    def report(self, *, suggest: bool = True) -> CoverageReport:
        """The coverage so far; ``suggest`` also computes suggested stage positions (slower)."""
        cams: dict[str, CameraCoverage] = {}
        needs: list[_Need] = []
        for cam in self.cameras():
            cc, nd = self.camera_report(cam)
            cams[cam] = cc
            needs += nd
        missing = [m for c in cams.values() for m in c.missing]
        rep = CoverageReport(cams, missing)
        if suggest and self.axes and needs:
            rep.suggestions, rep.unreachable = self.suggest(needs)
        return rep

    # ---- suggestions ----------------------------------------------------------------------
    def _features(self, cam: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]] | None:
        """Stage positions X (n, d) and features F (n, 7): centre u, v offset from the image centre and
        half extent u, v (fractions of the image), each times the distance; tilt x, tilt y (rad);
        distance (m)."""
        poses = self.view_poses(cam)
        if not poses:
            return None
        names = list(self.axes)
        X, F = [], []
        for v, tx, ty, d in poses:
            if not all(a in v.stage for a in names):
                continue
            w, h = v.size_wh
            lo, hi = v.q.min(axis=0), v.q.max(axis=0)
            c = (lo + hi) / 2
            X.append([v.stage[a] for a in names])
            # centre offset and extent times distance are close to linear in a stage's translations
            # (u - c ≈ f X / Z), so they extrapolate far better than the raw image positions
            F.append([(c[0] / w - 0.5) * d, (c[1] / h - 0.5) * d, (hi[0] - lo[0]) / (2 * w) * d,
                      (hi[1] - lo[1]) / (2 * h) * d, tx, ty, d])
        if not X:
            return None
        return np.asarray(X, dtype=np.float64), np.asarray(F), poses[0][0].size_wh

    def _design(self, Xn: np.ndarray, varied: np.ndarray, quadratic: bool) -> np.ndarray:
        cols = [np.ones(len(Xn))] + [Xn[:, j] for j in np.flatnonzero(varied)]
        if quadratic:
            cols += [Xn[:, j] ** 2 for j in np.flatnonzero(varied)]
        return np.column_stack(cols)

    def suggest(self, needs: list[_Need]) -> tuple[list[dict[str, Any]], list[str]]:
        """Stage positions (within the soft limits) predicted to cover the missing items."""
        names = list(self.axes)
        lo = np.array([self.axes[a].min for a in names])
        hi = np.array([self.axes[a].max for a in names])
        span = np.where(hi > lo, hi - lo, 1.0)
        k = max(3, int(1024 ** (1 / len(names))))
        grid = np.array(list(itertools.product(*[np.linspace(lo[j], hi[j], k) for j in range(len(names))])))
        rng = np.random.default_rng(self.seed)
        grid = np.concatenate([grid, lo + rng.random((self.candidates, len(names))) * (hi - lo)])
        gn = (grid - lo) / span
        preds: dict[str, np.ndarray] = {}
        seen: list[np.ndarray] = []
        unexplored: set[str] = set(names)
        for cam in {n.camera for n in needs} | set(self.cameras()):
            fx = self._features(cam)
            if fx is None or len(fx[0]) < 2:
                continue
            X, F, _ = fx
            Xn = (X - lo) / span
            varied = np.ptp(Xn, axis=0) > 1e-9
            unexplored -= {names[j] for j in np.flatnonzero(varied)}
            # a quadratic term only with plenty of samples: extrapolating a poorly fitted parabola is
            # worse than extrapolating a line
            quad = len(X) >= 4 * (2 * int(varied.sum()) + 1)
            A = self._design(Xn, varied, quad)
            coef, *_ = np.linalg.lstsq(A, F, rcond=None)
            G = self._design(gn, varied, quad) @ coef
            d = np.maximum(G[:, 6], 1e-6)
            # back to image fractions: centre u, v, half extent u, v (15 % margin), tilts, distance
            preds[cam] = np.column_stack([0.5 + G[:, 0] / d, 0.5 + G[:, 1] / d, 1.15 * np.abs(G[:, 2]) / d,
                                          1.15 * np.abs(G[:, 3]) / d, G[:, 4], G[:, 5],
                                          np.where(G[:, 6] > 0, G[:, 6], np.nan)])
            seen.append(Xn)
        if not preds:
            return [], [_group(needs)]
        seen_all = np.concatenate(seen)
        # extrapolation cost: distance (fraction of the range) to the nearest position already seen
        reach = np.min(np.linalg.norm(gn[:, None, :] - seen_all[None, :, :], axis=2), axis=1)
        # the board must stay whole inside the image of the camera whose need it serves, and not be
        # turned so far that detection gets unreliable
        visible = {}
        for cam, P in preds.items():
            visible[cam] = (np.isfinite(P[:, 6])
                            & (P[:, 0] - P[:, 2] > 0.02) & (P[:, 0] + P[:, 2] < 0.98)
                            & (P[:, 1] - P[:, 3] > 0.02) & (P[:, 1] + P[:, 3] < 0.98)
                            & (np.abs(P[:, 4]) < math.radians(self.max_tilt_deg))
                            & (np.abs(P[:, 5]) < math.radians(self.max_tilt_deg)))
        sat = np.zeros((len(needs), len(grid)), dtype=bool)
        for i, n in enumerate(needs):
            P = preds.get(n.camera)
            if P is None:
                continue
            if n.kind == "region":
                u0, u1, v0, v1 = n.region
                # the board's predicted extent must reach into the region (margin: a quarter of it)
                du, dv = (u1 - u0) / 4, (v1 - v0) / 4
                sat[i] = ((P[:, 0] - P[:, 2] < u1 - du) & (P[:, 0] + P[:, 2] > u0 + du)
                          & (P[:, 1] - P[:, 3] < v1 - dv) & (P[:, 1] + P[:, 3] > v0 + dv))
            elif n.kind in ("tilt_x", "tilt_y"):
                col = 4 if n.kind == "tilt_x" else 5
                sat[i] = np.sign(n.threshold) * P[:, col] > 1.15 * abs(n.threshold)
            elif n.kind == "depth":
                r = 1.05 * self.min_distance_ratio  # a margin: predictions are approximate
                sat[i] = (P[:, 6] > 0) & ((P[:, 6] < n.threshold2 / r) | (P[:, 6] > n.threshold * r))
        for i, n in enumerate(needs):
            if n.camera in visible:
                sat[i] &= visible[n.camera]
        open_ = np.ones(len(needs), dtype=bool)
        picks: list[dict[str, Any]] = []
        while open_.any() and len(picks) < self.max_suggestions:
            gain = sat[open_].sum(axis=0).astype(float)
            if gain.max() <= 0:
                break
            score = gain - self.extrapolation_weight * reach  # one more item is worth this much extrapolation
            j = int(np.argmax(np.where(gain > 0, score, -np.inf)))
            idx = np.flatnonzero(open_ & sat[:, j])
            open_ &= ~sat[:, j]
            picks.append({"position": {a: float(round(v, 6)) for a, v in zip(names, grid[j])},
                          "covers": [needs[i].text for i in idx], "summary": _group([needs[i] for i in idx]),
                          "extrapolation": float(reach[j])})
            reach = np.minimum(reach, np.linalg.norm(gn - gn[j], axis=1))
        unreachable = [_group([needs[i] for i in np.flatnonzero(open_)])] if open_.any() else []
        for a in sorted(unexplored):
            unreachable.append(f"axis {a} was never moved, so its effect is unknown; add poses across its range")
        return picks, unreachable


def position_text(position: dict[str, float]) -> str:
    """A suggested stage position as a person types it: ``A=-24.8, X=10`` (one decimal, no
    trailing zero; the search's six decimals are no precision a stage is set to)."""
    return ", ".join(f"{k}={round(float(v), 1) + 0.0:g}" for k, v in position.items())  # + 0.0: no -0


def _group(needs: list[_Need]) -> str:
    """``tilt beyond +20° about y (cam0, cam1); corners in the left 20 % (cam0)``."""
    by: dict[str, list[str]] = {}
    for n in needs:
        by.setdefault(n.short or n.text, []).append(n.camera)
    return "; ".join(f"{k} ({', '.join(dict.fromkeys(v))})" for k, v in by.items())
