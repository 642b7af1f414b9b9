"""The report's figures, drawn with OpenCV on white canvases (BGR uint8 images): coverage,
residuals, stage steps, circle fits, heatmaps. Each takes plain data (``data.py``) and returns a
:class:`Figure`.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rigcal.calib.calibration import Calibration
from rigcal.calib.compare import PixelGrid
from rigcal.calib.errors import RigcalError
from rigcal.calib.validate import ValidationReport, observed_pixels

from .data import ReportInputs

WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
GREY = (150, 150, 150)
LIGHT = (225, 225, 225)
COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148)]  # BGR
FONT = cv2.FONT_HERSHEY_SIMPLEX


# --- drawing ---------------------------------------------------------------------------------


def png_data_uri(image: np.ndarray) -> str:
    """A BGR or grey uint8 image as a ``data:image/png;base64,…`` URI."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RigcalError("OpenCV could not encode a report figure as PNG")
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    """Round tick values (1, 2, 5 × 10^k apart) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo])
    raw = (hi - lo) / max(n, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return np.arange(math.ceil(lo / step) * step, hi + step * 1e-9, step)


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000 or a < 0.01:
        return f"{v:.1e}"
    return f"{v:.3g}"


def _text(img: np.ndarray, s: str, org: tuple[int, int], scale: float = 0.45, colour=BLACK, thick: int = 1,
          align: str = "left") -> None:
    (w, h), _ = cv2.getTextSize(s, FONT, scale, thick)
    x, y = org
    if align == "centre":
        x -= w // 2
    elif align == "right":
        x -= w
    cv2.putText(img, s, (int(x), int(y)), FONT, scale, colour, thick, cv2.LINE_AA)


class Plot:
    """A plot area with linear axes on a white canvas (pixel units inside, data units outside)."""

    def __init__(self, width: int, height: int, xlim: tuple[float, float], ylim: tuple[float, float], *,
                 title: str = "", xlabel: str = "", ylabel: str = "", equal: bool = False) -> None:
        self.img = np.full((height, width, 3), 255, np.uint8)
        self.l, self.r, self.t, self.b = 70, 20, 30, 45
        x0, x1 = xlim
        y0, y1 = ylim
        if x1 <= x0:
            x0, x1 = x0 - 1, x0 + 1
        if y1 <= y0:
            y0, y1 = y0 - 1, y0 + 1
        if equal:  # same scale on both axes (plans of the trajectories)
            sx = (width - self.l - self.r) / (x1 - x0)
            sy = (height - self.t - self.b) / (y1 - y0)
            s = min(sx, sy)
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            hw, hh = (width - self.l - self.r) / s / 2, (height - self.t - self.b) / s / 2
            x0, x1, y0, y1 = cx - hw, cx + hw, cy - hh, cy + hh
        self.xlim, self.ylim = (x0, x1), (y0, y1)
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel

    def px(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.img.shape[:2]
        x0, x1 = self.xlim
        y0, y1 = self.ylim
        u = self.l + (np.asarray(x, float) - x0) / (x1 - x0) * (w - self.l - self.r)
        v = h - self.b - (np.asarray(y, float) - y0) / (y1 - y0) * (h - self.t - self.b)
        return u, v

    def axes(self) -> Plot:
        h, w = self.img.shape[:2]
        for tx in nice_ticks(*self.xlim):
            u, _ = self.px(tx, 0)
            cv2.line(self.img, (int(u), self.t), (int(u), h - self.b), LIGHT, 1)
            _text(self.img, _fmt(tx), (int(u), h - self.b + 16), 0.4, align="centre")
        for ty in nice_ticks(*self.ylim):
            _, v = self.px(0, ty)
            cv2.line(self.img, (self.l, int(v)), (w - self.r, int(v)), LIGHT, 1)
            _text(self.img, _fmt(ty), (self.l - 6, int(v) + 4), 0.4, align="right")
        cv2.rectangle(self.img, (self.l, self.t), (w - self.r, h - self.b), BLACK, 1)
        _text(self.img, self.title, (w // 2, 20), 0.5, align="centre", thick=1)
        _text(self.img, self.xlabel, ((self.l + w - self.r) // 2, h - 8), 0.45, align="centre")
        _text(self.img, self.ylabel, (4, self.t - 10), 0.42)
        return self

    def line(self, x: Any, y: Any, colour=COLOURS[0], thick: int = 1) -> None:
        u, v = self.px(x, y)
        pts = np.column_stack([u, v]).astype(np.int32)
        ok = np.all(np.isfinite(np.column_stack([u, v])), axis=1)
        if ok.sum() >= 2:
            cv2.polylines(self.img, [pts[ok].reshape(-1, 1, 2)], False, colour, thick, cv2.LINE_AA)

    def points(self, x: Any, y: Any, colour=COLOURS[0], radius: int = 2) -> None:
        u, v = self.px(x, y)
        for a, b in zip(np.atleast_1d(u), np.atleast_1d(v)):
            if math.isfinite(a) and math.isfinite(b):
                cv2.circle(self.img, (int(round(a)), int(round(b))), radius, colour, -1, cv2.LINE_AA)

    def hline(self, y: float, colour=GREY, dashed: bool = True, label: str = "") -> None:
        w = self.img.shape[1]
        _, v = self.px(0, y)
        if not (self.t <= v <= self.img.shape[0] - self.b):
            return
        step = 8 if dashed else w
        for u in range(self.l, w - self.r, step):
            cv2.line(self.img, (u, int(v)), (min(u + (4 if dashed else step), w - self.r), int(v)), colour, 1)
        if label:  # on a white box at the left, so that bars do not hide it
            (tw, th), _ = cv2.getTextSize(label, FONT, 0.38, 1)
            cv2.rectangle(self.img, (self.l + 3, int(v) - th - 6), (self.l + 9 + tw, int(v) - 2), WHITE, -1)
            _text(self.img, label, (self.l + 6, int(v) - 4), 0.38, colour)

    def bars(self, x: Sequence[float], y: Sequence[float], width: float, colour=COLOURS[0]) -> None:
        for xi, yi in zip(x, y):
            if not math.isfinite(yi):
                continue
            u0, v0 = self.px(xi - width / 2, 0.0)
            u1, v1 = self.px(xi + width / 2, yi)
            cv2.rectangle(self.img, (int(u0), int(min(v0, v1))), (int(u1), int(max(v0, v1))), colour, -1)

    def legend(self, items: Sequence[tuple[str, tuple[int, int, int]]]) -> None:
        x, y = self.l + 10, self.t + 16
        for name, colour in items:
            cv2.rectangle(self.img, (x, y - 9), (x + 12, y + 1), colour, -1)
            _text(self.img, name, (x + 18, y), 0.4)
            y += 16


def _viridis(t: np.ndarray) -> np.ndarray:
    """Viridis colours (BGR uint8) of ``t`` in [0, 1] (clipped; NaN as 0)."""
    v = np.clip(np.nan_to_num(np.asarray(t, float), nan=0.0), 0.0, 1.0)
    return cv2.applyColorMap((v * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)


@dataclass(frozen=True)
class ColourScale:
    """The colours of a heatmap: values from ``lo`` (dark) to ``hi`` (yellow) in ``unit``, spaced
    linearly or by their logarithm (``log``). ``hi`` is what the colour bar's top states; a scale
    from :meth:`spanning` makes it the largest value of the map, so nothing is clipped."""

    lo: float
    hi: float
    unit: str
    log: bool = False

    @classmethod
    def spanning(cls, values: np.ndarray, unit: str, decades: float = 4.0) -> ColourScale:
        """A logarithmic scale from the smallest to the largest finite value of ``values``, at most
        ``decades`` decades deep (smaller values get the darkest colour): a map of 0.02 px in the
        calibrated area and 50 px in an image corner shows both, and states 50 px at the top."""
        v = np.asarray(values, float)
        pos = v[np.isfinite(v) & (v > 0)]
        if not pos.size:
            return cls(0.0, 1.0, unit)
        hi = float(pos.max())
        lo = max(float(pos.min()), hi * 10.0 ** -decades)
        if hi <= lo * 1.0001:  # one value: a decade around it
            lo = hi / 10.0
        return cls(lo, hi, unit, log=True)

    def fraction(self, values: np.ndarray) -> np.ndarray:
        """Where ``values`` fall on the bar: 0 at ``lo``, 1 at ``hi`` (outside clipped; NaN stays)."""
        v = np.asarray(values, float)
        if self.log:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (np.log10(np.maximum(v, self.lo)) - math.log10(self.lo)) / math.log10(self.hi / self.lo)
        else:
            t = (v - self.lo) / max(self.hi - self.lo, 1e-300)
        return np.where(np.isfinite(v), np.clip(t, 0.0, 1.0), np.nan)

    def ticks(self) -> list[float]:
        """Tick values on the bar: round values inside it, then ``hi`` itself (the top is stated)."""
        if self.log:
            k0, k1 = math.ceil(math.log10(self.lo) - 1e-9), math.floor(math.log10(self.hi) + 1e-9)
            steps = (1,) if k1 - k0 >= 2 else (1, 2, 5)
            inner = [m * 10.0 ** k for k in range(k0 - 1, k1 + 1) for m in steps
                     if self.lo * (1 - 1e-9) <= m * 10.0 ** k <= self.hi]
        else:
            inner = [float(t) for t in nice_ticks(self.lo, self.hi, 4)]
        # a round tick just under the top would print over the top's value
        inner = [t for t in inner if self.fraction(np.array([t]))[0] < 0.9]
        return [*inner, self.hi]

    def describe(self) -> str:
        """The scale in words, for the figure's caption."""
        kind = "logarithmic" if self.log else "linear"
        return f"{kind} colour scale from {_fmt(self.lo)} to {_fmt(self.hi)} {self.unit} (the largest value)"


def heatmap(values: np.ndarray, grid: PixelGrid, image_size: tuple[int, int], *, title: str, unit: str,
            region: np.ndarray | None = None, vmax: float | None = None, points: np.ndarray | None = None,
            width: int = 440, scale: ColourScale | None = None) -> np.ndarray:
    """A heatmap of ``values`` (H', W') sampled on ``grid`` over an image of ``image_size``, with a
    colour bar whose top states the scale's ``hi``; NaN is grey, ``region`` outlined in white,
    ``points`` (N, 2) pixels dotted. ``scale`` (default linear from 0 to ``vmax``, else to the
    largest finite value: never a clip that hides the worst part of the map)."""
    W, H = image_size
    s = width / W
    h_img = int(round(H * s))
    vals = np.asarray(values, float)
    if scale is None:
        finite = vals[np.isfinite(vals)]
        if vmax is None:
            vmax = float(finite.max()) if finite.size else 1.0
        scale = ColourScale(0.0, vmax if vmax > 0 else 1.0, unit)
    colour = _viridis(scale.fraction(vals))
    big = cv2.resize(colour, (width, h_img), interpolation=cv2.INTER_LINEAR)
    nan = cv2.resize((~np.isfinite(vals)).astype(np.uint8), (width, h_img), interpolation=cv2.INTER_NEAREST) > 0
    big[nan] = (128, 128, 128)
    if region is not None:
        m = cv2.resize(np.asarray(region, np.uint8) * 255, (width, h_img), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(big, contours, -1, WHITE, 2, cv2.LINE_AA)
    if points is not None and len(points):
        for u, v in np.asarray(points, float)[:: max(1, len(points) // 4000)]:
            cv2.circle(big, (int(u * s), int(v * s)), 1, (40, 40, 255), -1)
    top, bar_w, right = 30, 18, 90
    canvas = np.full((h_img + top + 10, width + right, 3), 255, np.uint8)
    canvas[top:top + h_img, :width] = big
    ramp = _viridis(np.linspace(1.0, 0.0, h_img)[:, None])
    canvas[top:top + h_img, width + 10:width + 10 + bar_w] = np.repeat(ramp, bar_w, axis=1)
    for t in scale.ticks():
        y = top + int(round((1 - scale.fraction(np.array([t]))[0]) * (h_img - 1)))
        cv2.line(canvas, (width + 10 + bar_w, y), (width + 14 + bar_w, y), BLACK, 1)
        _text(canvas, _fmt(t), (width + 17 + bar_w, y + 4), 0.38)
    _text(canvas, unit + (" (log)" if scale.log else ""), (width + 10, top - 6), 0.4)
    _text(canvas, title, (4, 20), 0.5)
    return canvas


@dataclass
class Figure:
    """One figure of the report: ``name`` (its anchor and recording entity), ``caption``, the BGR
    ``image``, and the ``scale`` of its colours (heatmaps)."""

    name: str
    caption: str
    image: np.ndarray
    scale: ColourScale | None = None


def coverage_figures(inp: ReportInputs) -> list[Figure]:
    """Per camera: density of detected corners over the image (counts per 40 px cell)."""
    out = []
    if not inp.detections:
        return out
    for cam, dets in inp.detections.items():
        q = observed_pixels(dets)
        model = inp.calibration.cameras[cam].model if cam in inp.calibration.cameras else None
        if model is None or not len(q):
            continue
        W, H = model.image_size
        cell = 40.0
        nu, nv = int(math.ceil(W / cell)), int(math.ceil(H / cell))
        counts, _, _ = np.histogram2d(q[:, 1], q[:, 0], bins=[nv, nu], range=[[-0.5, nv * cell - 0.5],
                                                                              [-0.5, nu * cell - 0.5]])
        grid = PixelGrid(np.arange(nu) * cell + cell / 2 - 0.5, np.arange(nv) * cell + cell / 2 - 0.5)
        vals = np.where(counts > 0, counts, np.nan)
        scale = ColourScale(0.0, float(max(counts.max(), 1)), "corners/cell")
        img = heatmap(vals, grid, (W, H), title=f"{cam}: {len(q)} corners in {len(dets)} views",
                      unit="corners/cell", points=q, scale=scale)
        out.append(Figure(f"coverage_{cam}", f"{cam}: detected corners (red) and their density per "
                          f"{int(cell)} px cell; grey = never seen", img, scale))
    return out


def residual_figure(cal: Calibration, views: Sequence[Any]) -> Figure:
    """Grouped bars: RMS reprojection error per view and camera (px), views in the given order."""
    cams = list(cal.cameras)
    n = max(len(views), 1)
    vals = [[v.rms_px.get(c, float("nan")) for v in views] for c in cams]
    top = max([x for row in vals for x in row if math.isfinite(x)] + [1e-3]) * 1.15
    p = Plot(520, 260, (-0.7, n - 0.3), (0.0, top), title="RMS reprojection error per view",
             xlabel="view (in capture order)", ylabel="px").axes()
    w = 0.8 / max(len(cams), 1)
    for k, c in enumerate(cams):
        p.bars([i - 0.4 + w * (k + 0.5) for i in range(len(views))], vals[k], w * 0.9, COLOURS[k % len(COLOURS)])
        p.hline(cal.cameras[c].rms_px, COLOURS[k % len(COLOURS)])
    p.legend([(f"{c}: {cal.cameras[c].rms_px:.4f} px over all", COLOURS[k % len(COLOURS)])
              for k, c in enumerate(cams)])
    return Figure("residuals", "RMS reprojection error of every view in every camera; dashed: each "
                  "camera's RMS over all its corners", p.img)


def step_figure(v: ValidationReport) -> Figure:
    tv = v.turntable
    e = np.degrees(tv.step_error_rad)  # drawn in degrees, as people read it
    lim = None if v.tolerances.step_rad is None else math.degrees(v.tolerances.step_rad)
    top = max(float(np.max(np.abs(e))) * 1.3, (lim or 0) * 1.2, 1e-3)
    p = Plot(460, 320, (0.3, len(e) + 0.7), (-top, top), title="measured - commanded turn of each step",
             xlabel="step (move between consecutive poses)", ylabel="deg").axes()
    colours = [COLOURS[2] if (lim is None or abs(x) <= lim) else COLOURS[3] for x in e]
    for i, (x, c) in enumerate(zip(e, colours)):
        p.bars([i + 1], [x], 0.6, c)
    p.hline(0.0, BLACK, dashed=False)
    if lim is not None:
        p.hline(lim, COLOURS[3], label=f"tolerance +/-{lim:g} deg")
        p.hline(-lim, COLOURS[3])
    over = math.degrees(tv.overtravel_rad)
    p.hline(over, COLOURS[1], label=f"over-travel {over:+.4f} deg/move")
    return Figure("step_errors", "Each step's turn about the axis, measured from the calibrated board poses, "
                  "minus the commanded step (green within tolerance, red outside)", p.img)


def circle_figure(v: ValidationReport) -> Figure:
    """Plan view along the axis: every grid point's positions and its fitted circle (mm)."""
    tv = v.turntable
    n = tv.axis.direction
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    P = (tv.trajectories.reshape(-1, 3) - tv.axis.point) * 1e3
    x, y = P @ e1, P @ e2
    r = float(max(np.max(np.abs(x)), np.max(np.abs(y)))) * 1.1
    p = Plot(310, 320, (-r, r), (-r, r), title="trajectories seen along the axis", xlabel="mm",
             ylabel="mm", equal=True).axes()
    t = np.linspace(0, 2 * np.pi, 361)
    for k, c in enumerate(tv.circles):
        ce = (c.centre - tv.axis.point) * 1e3
        a, b = ce @ e1, ce @ e2
        p.line(a + c.radius * 1e3 * np.cos(t), b + c.radius * 1e3 * np.sin(t), LIGHT if k % 7 else GREY, 1)
    p.points(x, y, COLOURS[0], 2)
    p.points([0.0], [0.0], COLOURS[3], 4)
    return Figure("circles", "Every grid point at every pose (blue) and its least-squares circle (grey), "
                  "in the plane perpendicular to the axis (red: the axis)", p.img)


def circle_residual_figure(v: ValidationReport) -> Figure:
    tv = v.turntable
    D = np.array([c.distances for c in tv.circles]) * 1e6  # (M, N) um
    rms = np.sqrt(np.mean(D**2, axis=0))
    mx = D.max(axis=0)
    top = float(mx.max()) * 1.2 + 1e-6
    p = Plot(310, 320, (-0.5, len(rms) - 0.5), (0.0, top), title="circle-fit distance per pose",
             xlabel="pose", ylabel="um").axes()
    p.bars(range(len(rms)), rms, 0.6, COLOURS[0])
    p.points(range(len(mx)), mx, COLOURS[3], 3)
    p.legend([("RMS over grid points", COLOURS[0]), ("largest", COLOURS[3])])
    return Figure("circle_residuals", "Distance of the grid points to their fitted circles at each pose", p.img)


