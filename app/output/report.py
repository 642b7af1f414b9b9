"""``report.html``: one self-contained page a technician files with a calibrated rig.

Sections: rig and devices, target, coverage of every camera's image, residuals per view and
per camera, parameters ± σ, the stage validation with pass/fail (seed 002 §5 and its Table 4
beside ours), projection uncertainty and the cross-validation difference as heatmaps, software
version and date. Every figure is drawn with OpenCV into a PNG embedded as a ``data:`` URI, so
the file opens anywhere without network or other files; the same figures, and the per-step
figures as scalars, are logged to a rerun recording beside it.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rigcal.calib.calibrate import CalibrationOptions
from rigcal.calib.calibration import Calibration
from rigcal.calib.compare import PixelGrid, ProjectionDifference, coverage_mask, projection_difference
from rigcal.calib.errors import InputError, RigcalError
from rigcal.calib.uncertainty import ProjectionUncertainty, calibration_uncertainty
from rigcal.calib.validate import CrossValidation, ValidationReport, cross_validate, observed_pixels

#: seed 002 Table 4: RMS of circle fits to grid points of turntable sequences, % of scene size
TABLE4 = [("Fisheye", 14, 0.64, 0.49), ("Spherical", 19, 2.40, 1.60), ("Hyperbolic", 12, 0.81, 1.17)]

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


def _viridis(values: np.ndarray, vmax: float) -> np.ndarray:
    v = np.clip(np.nan_to_num(values / max(vmax, 1e-300), nan=0.0), 0.0, 1.0)
    return cv2.applyColorMap((v * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)


def heatmap(values: np.ndarray, grid: PixelGrid, image_size: tuple[int, int], *, title: str, unit: str,
            region: np.ndarray | None = None, vmax: float | None = None, points: np.ndarray | None = None,
            width: int = 440) -> np.ndarray:
    """A heatmap of ``values`` (H', W') sampled on ``grid`` over an image of ``image_size``, with a
    colour bar; NaN is grey, ``region`` outlined in white, ``points`` (N, 2) pixels dotted."""
    W, H = image_size
    s = width / W
    h_img = int(round(H * s))
    vals = np.asarray(values, float)
    finite = vals[np.isfinite(vals)]
    if vmax is None:
        ref = vals[np.asarray(region, bool) & np.isfinite(vals)] if region is not None else finite
        vmax = float(np.percentile(ref, 99)) if ref.size else 1.0
        vmax = vmax if vmax > 0 else 1.0
    colour = _viridis(vals, vmax)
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
    ramp = _viridis(np.linspace(1.0, 0.0, h_img)[:, None] * vmax, vmax)
    canvas[top:top + h_img, width + 10:width + 10 + bar_w] = np.repeat(ramp, bar_w, axis=1)
    for t in nice_ticks(0.0, vmax, 4):
        y = top + int(round((1 - t / vmax) * (h_img - 1)))
        cv2.line(canvas, (width + 10 + bar_w, y), (width + 14 + bar_w, y), BLACK, 1)
        _text(canvas, _fmt(t), (width + 17 + bar_w, y + 4), 0.38)
    _text(canvas, unit, (width + 10, top - 6), 0.4)
    _text(canvas, title, (4, 20), 0.5)
    return canvas


# --- content ---------------------------------------------------------------------------------


@dataclass
class ReportInputs:
    """Everything the report shows; fields left None render as a stated absence, never empty."""

    title: str
    calibration: Calibration
    calibration_path: Path
    session_meta: dict[str, Any] = field(default_factory=dict)
    session_path: Path | None = None
    target: Any = None
    detections: dict[str, dict[str, Any]] | None = None
    validation: ValidationReport | None = None
    validation_error: str | None = None
    cross: CrossValidation | None = None
    cross_error: str | None = None
    comparison: dict[str, ProjectionDifference] | None = None
    comparison_path: Path | None = None
    uncertainty: dict[str, ProjectionUncertainty] | None = None
    uncertainty_rig: dict[str, ProjectionUncertainty] | None = None
    uncertainty_error: str | None = None
    stage_fit: dict[str, Any] | None = None
    distance_m: float = 1.0
    software: str = ""
    created: str = ""


@dataclass
class Figure:
    name: str
    caption: str
    image: np.ndarray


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
        img = heatmap(vals, grid, (W, H), title=f"{cam}: {len(q)} corners in {len(dets)} views",
                      unit="corners/cell", points=q, vmax=float(max(counts.max(), 1)))
        out.append(Figure(f"coverage_{cam}", f"{cam}: detected corners (red) and their density per "
                          f"{int(cell)} px cell; grey = never seen", img))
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
    e = tv.step_error_deg
    lim = v.tolerances.step_deg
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
    p.hline(tv.overtravel_deg, COLOURS[1], label=f"over-travel {tv.overtravel_deg:+.4f} deg/move")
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


# --- HTML ------------------------------------------------------------------------------------

CSS = """
body{font-family:DejaVu Sans,Arial,sans-serif;margin:16px 20px;color:#222;max-width:1220px}
h1{font-size:24px;margin-bottom:4px} h2{font-size:19px;border-bottom:2px solid #4a6fa5;padding-bottom:3px;
margin-top:18px} h3{font-size:15px;margin:14px 0 6px}
table{border-collapse:collapse;margin:6px 0 12px} td,th{border:1px solid #bbb;padding:2px 7px;font-size:13px;
text-align:right} th{background:#eef2f8} td.l,th.l{text-align:left}
.pass{background:#2e7d32;color:#fff;padding:1px 8px;border-radius:3px;font-weight:bold}
.fail{background:#c62828;color:#fff;padding:1px 8px;border-radius:3px;font-weight:bold}
.note{color:#555;font-size:13px} figure{display:inline-table;margin:4px 0;vertical-align:top}
figcaption{display:table-caption;caption-side:bottom;font-size:12px;color:#444} .meta td{text-align:left}
.row{display:flex;flex-wrap:wrap;gap:4px 18px;align-items:flex-start} .row>table{margin-top:6px}
td.d{text-align:left;color:#444}
"""


def _e(s: Any) -> str:
    return html.escape(str(s))


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], left: int = 1, text_last: bool = False) -> str:
    """An HTML table; cells are HTML already; the first ``left`` columns (and the last with
    ``text_last``) are left-aligned text. No header row when every header cell is empty."""
    n = len(header)

    def cls(i: int) -> str:
        return "l" if i < left else ("d" if text_last and i == n - 1 else "")

    h = "".join(f'<th class="{cls(i)}">{_e(x)}</th>' for i, x in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{cls(i)}">{x}</td>' for i, x in enumerate(r))
                   + "</tr>" for r in rows)
    head = f"<tr>{h}</tr>" if any(str(x) for x in header) else ""
    return f"<table>{head}{body}</table>"


def _row(*items: str) -> str:
    return '<div class="row">' + "".join(items) + "</div>"


def _natural(name: str) -> tuple:
    return (0, int(name), "") if str(name).isdigit() else (1, 0, str(name))


def _figure(f: Figure) -> str:
    return (f'<figure id="fig-{_e(f.name)}"><img alt="{_e(f.caption)}" src="{png_data_uri(f.image)}">'
            f"<figcaption>{_e(f.caption)}</figcaption></figure>")


def _badge(ok: bool) -> str:
    return '<span class="pass">PASS</span>' if ok else '<span class="fail">FAIL</span>'


def _num(v: Any, fmt: str = ".4g") -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return _e(v)
    return "–" if not math.isfinite(x) else format(x, fmt)


def _section(sid: str, title: str, body: str) -> str:
    return f'<section id="{sid}"><h2>{_e(title)}</h2>{body}</section>'


def render_html(inp: ReportInputs) -> tuple[str, list[Figure]]:
    """The report page and the figures it embeds (for logging them elsewhere)."""
    cal = inp.calibration
    figures: list[Figure] = []

    def fig(f: Figure) -> str:
        figures.append(f)
        return _figure(f)

    parts = [f"<h1>{_e(inp.title)}</h1>",
             f'<p class="note">{_e(inp.software)} &middot; report written {_e(inp.created)}</p>']
    parts.append(_section("summary", "Summary", _summary(inp)))
    parts.append(_section("rig", "Rig and devices", _rig(inp)))
    parts.append(_section("target", "Target", _target(inp)))

    cov = coverage_figures(inp)
    body = _row(*(fig(f) for f in cov)) if cov else (
        '<p class="note">No detections available (frames not found); coverage cannot be drawn.</p>')
    parts.append(_section("coverage", "Coverage of the images", body))

    views = sorted(cal.views, key=lambda v: _natural(v.name))
    rows = [[_e(v.name)] + [_num(v.rms_px.get(c), ".4f") for c in cal.cameras]
            + [str(sum(v.points.values()))] for v in views]
    header = ["view"] + [f"{c} (px)" for c in cal.cameras] + ["corners"]
    chunks = [_table(header, rows[i:i + 8]) for i in range(0, len(rows), 8)]  # columns of 8 views
    body = _row(fig(residual_figure(cal, views)), *chunks)
    parts.append(_section("residuals", "Residuals per view and per camera", body))

    parts.append(_section("parameters", "Parameters ± σ", _parameters(cal)))

    v = inp.validation
    if v is not None and v.turntable is not None:
        d = v.turntable.to_dict()
        body = f"<p>Stage validation on {len(v.views)} poses of a turntable: {_badge(v.passed)}</p>"
        body += _checks(v)
        figures_table = _table(["figure", "value"], [
            ["axis in the rig frame", ", ".join(f"{x:+.5f}" for x in d["axis_rig"])],
            ["point on the axis (mm)", ", ".join(f"{x * 1e3:+.2f}" for x in d["point_on_axis_rig"])],
            ["axis from circles vs rotations", f"{d['axis_agreement_deg']:.4f} deg"],
            ["circle-fit RMS / largest", f"{d['circle_rms_m'] * 1e3:.4f} / {d['circle_max_m'] * 1e3:.4f} mm"],
            ["scene size", f"{d['scene_size_m'] * 1e3:.1f} mm"],
            ["planarity RMS", f"{d['planarity_rms_m'] * 1e3:.4f} mm"],
            ["step error mean / largest", f"{d['step_error_mean_deg']:+.4f} / {d['step_error_max_abs_deg']:.4f} deg"],
            ["over-travel per move", f"{d['overtravel_deg']:+.4f} deg"],
            ["scale error", f"{d['scale_error'] * 100:+.3f} %"]], left=2)
        t4 = [[_e(n), str(g), f"{c:.2f}", f"{nc:.2f}"] for n, g, c, nc in TABLE4]
        t4.append([f"<b>this session</b> ({_e(cal.cameras[next(iter(cal.cameras))].model.name)})",
                   str(len(v.views)), f"<b>{v.turntable.circle_rms_percent:.4f}</b>", "–"])
        table4 = ("<div><h3>Circle-fit RMS, % of scene size, beside seed 002 Table 4</h3>"
                  + _table(["camera", "grids", "central", "non-central"], t4) + "</div>")
        body += _row(figures_table, "<div>" + table4 + _stage_fit(inp) + "</div>")
        body += _row(fig(step_figure(v)), fig(circle_figure(v)), fig(circle_residual_figure(v)))
    elif v is not None and v.linear is not None:
        d = v.linear.to_dict()
        body = f"<p>Stage validation on {len(v.views)} poses of a linear stage: {_badge(v.passed)}</p>"
        body += _checks(v)
        body += _table(["figure", "value"], [
            ["direction in the rig frame", ", ".join(f"{x:+.5f}" for x in d["direction_rig"])],
            ["straightness RMS / largest", f"{d['straightness_rms_m'] * 1e3:.4f} / "
             f"{d['straightness_max_m'] * 1e3:.4f} mm"],
            ["step error mean / largest", f"{d['step_error_mean_m'] * 1e3:+.4f} / "
             f"{d['step_error_max_abs_m'] * 1e3:.4f} mm"],
            ["scale error", f"{d['scale_error'] * 100:+.3f} %"]], left=2)
    else:
        body = f'<p class="note">No stage validation: {_e(inp.validation_error or "not a stage session")}.</p>'
    parts.append(_section("validation", "Stage validation", body))

    if inp.uncertainty:
        body = (f'<p class="note">1σ projection uncertainty (worst direction) from the bundle\'s covariance, '
                f"after the rotation that best explains the error over the calibrated area (white): what two "
                f"independent calibrations differ by. The last column: a rig-frame point {inp.distance_m:g} m "
                f"away, projected with the camera-to-rig transform uncertain too and no rotation removed.</p>")
        rows, figs = [], []
        for cam, u in inp.uncertainty.items():
            st = u.stats()
            m = cal.cameras[cam].model
            figs.append(fig(Figure(f"uncertainty_{cam}", f"{cam}: 1σ projection uncertainty, px",
                                   heatmap(u.sigma_px, u.grid, m.image_size, unit="px", region=u.region,
                                           title=f"{cam}: 1-sigma projection uncertainty"))))
            rig = (inp.uncertainty_rig or {}).get(cam)
            rows.append([_e(cam), _num(st["median_px"], ".4f"), _num(st["max_px"], ".4f"),
                         _num(rig.stats()["median_px"], ".4f") if rig is not None else "–"])
        body += _row(*figs) + _table(["camera", "median in area (px)", "largest in area (px)",
                                      f"rig point at {inp.distance_m:g} m, median (px)"], rows)
    else:
        body = f'<p class="note">No uncertainty: {_e(inp.uncertainty_error or "no covariance")}.</p>'
    parts.append(_section("uncertainty", "Projection uncertainty", body))

    body = ""
    if inp.cross is not None:
        cv = inp.cross
        body += (f"<h3>Cross-validation</h3><p class=\"note\">The session's views split in two halves "
                 f"({len(cv.views_a)} and {len(cv.views_b)} views, alternating), each calibrated alone; the "
                 f"difference of their projections after the implied rotation, over the calibrated area "
                 f"(white outline), as mrcal's show-projection-diff.</p>")
        rows, figs = [], []
        for cam, d in cv.differences.items():
            m = cal.cameras[cam].model
            figs.append(fig(Figure(f"crossval_{cam}", f"{cam}: half A against half B, px",
                                   heatmap(d.diff_px, d.grid, m.image_size, unit="px", region=d.region,
                                           title=f"{cam}: projection difference of the halves"))))
            rows.append([_e(cam), _num(d.rms_px, ".4f"), _num(d.median_px, ".4f"), _num(d.max_px, ".4f"),
                         f"{d.rotation_deg:.4f}"])
        body += _row(*figs) + _table(["camera", "RMS (px)", "median (px)", "largest (px)",
                                      "implied rotation (deg)"], rows)
    else:
        body += f'<p class="note">No cross-validation: {_e(inp.cross_error or "not computed")}.</p>'
    if inp.comparison:
        body += f"<h3>Against {_e(inp.comparison_path)}</h3>"
        rows, figs = [], []
        for cam, d in inp.comparison.items():
            m = cal.cameras[cam].model
            figs.append(fig(Figure(f"compare_{cam}", f"{cam}: this calibration against the other, px",
                                   heatmap(d.diff_px, d.grid, m.image_size, unit="px", region=d.region,
                                           title=f"{cam}: projection difference"))))
            rows.append([_e(cam), _num(d.rms_px, ".4f"), _num(d.max_px, ".4f"), f"{d.rotation_deg:.4f}"])
        body += _row(*figs) + _table(["camera", "RMS (px)", "largest (px)", "implied rotation (deg)"], rows)
    parts.append(_section("differences", "Projection differences", body))

    parts.append(_section("software", "Software", _table(["", ""], [
        ["software", _e(inp.software)], ["report written", _e(inp.created)],
        ["calibration", _e(inp.calibration_path)]], left=2)))
    script = ("<script>window.addEventListener('load',function(){var im=document.images,n=0;"
              "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)n++;}"
              "document.body.setAttribute('data-images-loaded',n+'/'+im.length);"
              "document.body.setAttribute('data-height',document.documentElement.scrollHeight);});</script>")
    page = (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{_e(inp.title)}</title>"
            f"<style>{CSS}</style></head><body>{''.join(parts)}{script}</body></html>")
    return page, figures


def _summary(inp: ReportInputs) -> str:
    cal = inp.calibration
    rows = [["calibration", _e(inp.calibration_path)], ["method", _e(cal.method)],
            ["RMS reprojection", f"{cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners, "
             f"{cal.residuals.views} views, {cal.residuals.outliers} outliers rejected"]]
    if inp.session_path is not None:
        rows.insert(0, ["session", _e(inp.session_path)])
    if inp.validation is not None:
        failed = ", ".join(c.name for c in inp.validation.failed)
        rows.append(["stage validation", _badge(inp.validation.passed) + (f" {_e(failed)}" if failed else "")])
    if inp.cross is not None:
        worst = max(d.max_px for d in inp.cross.differences.values())
        rows.append(["cross-validation", f"halves differ by at most {worst:.4f} px over the calibrated area"])
    return _table(["", ""], rows, left=2)


def _rig(inp: ReportInputs) -> str:
    cal = inp.calibration
    meta = inp.session_meta or {}
    rows = [[key, _e(meta[key])] for key in ("camera", "stage", "scenario") if meta.get(key)]
    for key, label in (("camera_device", "camera device"), ("stage_device", "stage device")):
        if isinstance(meta.get(key), dict):
            rows.append([label, _e(", ".join(f"{k} {x}" for k, x in meta[key].items()))])
    plan = meta.get("plan") if isinstance(meta.get("plan"), dict) else {}
    axes = (plan.get("stage") or {}).get("axes") if isinstance(plan.get("stage"), dict) else None
    if isinstance(axes, dict):
        rows.append(["stage axes", _e(", ".join(f"{a} [{(d or {}).get('unit', '')}] "
                                                f"{(d or {}).get('min', '')}..{(d or {}).get('max', '')}"
                                                for a, d in axes.items()))])
    if meta.get("software"):
        rows.append(["captured with", _e(meta["software"])])
    cams = []
    for name, cr in cal.cameras.items():
        T = np.asarray(cr.T_rig_cam, float)
        ang = math.degrees(float(np.linalg.norm(cv2.Rodrigues(T[:3, :3])[0])))
        cams.append([_e(name), _e(cr.model.name), f"{cr.model.image_size[0]}×{cr.model.image_size[1]}",
                     ", ".join(f"{x * 1e3:+.2f}" for x in T[:3, 3]), f"{ang:.3f}", f"{cr.rms_px:.4f}"])
    devices = _table(["", ""], rows or [["devices", "not recorded (calibration from images)"]], left=2)
    cameras = _table(["camera", "model", "image", "position in rig (mm)", "rotation (deg)", "RMS (px)"], cams,
                     left=2)
    if cal.baseline_m is not None:
        cameras += f"<p>Baseline {cal.baseline_m * 1e3:.3f} mm.</p>"
    return _row(devices, "<div>" + cameras + "</div>")


def _target(inp: ReportInputs) -> str:
    t = inp.target
    if t is None:
        return '<p class="note">The target is not recorded with this calibration.</p>'
    ids, _ = t.corners()
    w, h = t.size_m()
    return _table(["", ""], [["target", _e(t.describe())], ["short form", _e(t.short_form())],
                             ["size", f"{w * 1e3:.1f} × {h * 1e3:.1f} mm"], ["points", str(len(ids))]], left=2)


def _parameters(cal: Calibration) -> str:
    tables = []
    for name, cr in cal.cameras.items():
        rows = [[_e(n), f"{x:.6g}", _num(cr.sigma.get(n), ".3g")] for n, x in cr.model.params_dict().items()]
        tables.append(f"<div><h3>{_e(name)} ({_e(cr.model.name)})</h3>"
                      + _table(["parameter", "value", "σ"], rows) + "</div>")
    sr = cal.extra.get("sigma_rig") if isinstance(cal.extra, dict) else None
    if sr:
        rows = [[_e(c)] + [f"{s[i] * (180 / math.pi if i < 3 else 1e3):.4f}" for i in range(6)] for c, s in sr.items()]
        tables.append("<div><h3>Camera-to-rig transforms, σ</h3>" + _table(
            ["camera", "rx (deg)", "ry (deg)", "rz (deg)", "tx (mm)", "ty (mm)", "tz (mm)"], rows) + "</div>")
    return _row(*tables)


def _stage_fit(inp: ReportInputs) -> str:
    f = inp.stage_fit
    if not f:
        return ""
    tied = " / ".join(f"{c} {x:.4f} px" for c, x in f["rms_px"].items())
    rows = [["RMS with poses tied to the commanded angles", tied],
            ["RMS with free poses (the calibration)", f"{inp.calibration.residuals.rms_px:.4f} px"],
            ["axis σ (direction, position)", f"{f['sigma_direction_deg']:.4f} deg, {f['sigma_point_m'] * 1e3:.3f} mm"],
            ["against the validation axis", f"{f['axis_agreement_deg']:.4f} deg"]]
    return ("<div><h3>Stage-to-rig fit trusting the commanded angles</h3>" + _table(["", ""], rows, left=2)
            + '<p class="note">A stage that moves as commanded leaves both RMS alike.</p></div>')


def _checks(v: ValidationReport) -> str:
    rows = [[_e(c.name), _num(c.value), _num(c.limit, "g"), _e(c.unit), _badge(c.passed), _e(c.description)]
            for c in v.checks]
    return _table(["check", "value", "limit", "unit", "", "what"], rows, text_last=True)


# --- building from a session -----------------------------------------------------------------


def options_from_solve(solve: dict[str, Any]) -> CalibrationOptions:
    """The options a calibration was solved with (``Calibration.solve``), to solve parts again."""
    keys = ("model", "model_options", "fix", "fix_aspect_ratio", "aspect_ratio", "outliers", "outlier_k")
    return CalibrationOptions(**{k: solve[k] for k in keys if k in solve})


def build_inputs(
    session_dir: Path | str | None,
    calibration_path: Path | str,
    *,
    tolerance_items: Sequence[str] = (),
    compare_path: Path | str | None = None,
    distance_m: float = 1.0,
    grid_step_px: float = 16.0,
    cross_validation: bool = True,
    detections: dict[str, dict[str, Any]] | None = None,
) -> ReportInputs:
    """Gather the report's content: read the calibration, detect the target in the session's
    frames (unless ``detections`` are given), validate the stage motion, cross-validate by
    halves, compute the uncertainty and (with ``compare_path``) the difference to another
    calibration. Parts that cannot be computed are stated as such in the report."""
    from rigcal.app import __version__
    from rigcal.app.capture.session import Session
    from rigcal.app.cli.validate import session_target, session_validation
    from rigcal.app.services.inputs import detect_views, find_images
    from rigcal.calib.io.calibration_yaml import read_calibration

    cal_path = Path(calibration_path)
    cal = read_calibration(cal_path)
    inp = ReportInputs(title="Calibration report", calibration=cal, calibration_path=cal_path,
                       distance_m=distance_m, software=f"rigcal {__version__}",
                       created=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"))
    session = None
    if session_dir is not None:
        session = Session.open(Path(session_dir))
        inp.session_meta = dict(session.meta)
        inp.session_path = session.path
        inp.title = f"Calibration report: {session.path.name}"
        try:
            inp.target = session_target(session, cal)
        except InputError as e:
            inp.validation_error = str(e)
        try:
            inp.validation = session_validation(session.path, cal_path, list(tolerance_items)).report
        except InputError as e:
            inp.validation_error = str(e)
        if detections is None and inp.target is not None:
            detections, _ = detect_views(inp.target, find_images(str(session.path)))
    elif isinstance(cal.solve.get("target"), dict):
        from rigcal.calib.targets import load_target

        inp.target = load_target(cal.solve["target"])
    inp.detections = detections
    regions: dict[str, np.ndarray] = {}
    for cam, cr in cal.cameras.items():
        grid = PixelGrid.over(cr.model.image_size, grid_step_px)
        if detections and cam in detections and len(observed_pixels(detections[cam])) >= 3:
            regions[cam] = coverage_mask(observed_pixels(detections[cam]), grid)
    try:
        inp.uncertainty = {c: calibration_uncertainty(cal, c, grid_step_px=grid_step_px, region=regions.get(c))
                           for c in cal.cameras}
        inp.uncertainty_rig = {c: calibration_uncertainty(cal, c, mode="rig", distance_m=distance_m,
                                                          grid_step_px=grid_step_px, region=regions.get(c))
                               for c in cal.cameras}
    except InputError as e:
        inp.uncertainty, inp.uncertainty_error = None, str(e)
    if cross_validation and detections:
        sizes = {c: tuple(cal.cameras[c].model.image_size) for c in detections if c in cal.cameras}
        try:
            inp.cross = cross_validate({c: detections[c] for c in sizes}, sizes, options_from_solve(cal.solve),
                                       grid_step_px=grid_step_px)
        except RigcalError as e:
            inp.cross_error = str(e)
    elif not detections:
        inp.cross_error = "no detections (give a session with its frames)"
    if inp.validation is not None and inp.validation.turntable is not None and detections:
        inp.stage_fit = stage_fit(cal, detections, inp.validation)
    if compare_path is not None:
        other = read_calibration(Path(compare_path))
        inp.comparison_path = Path(compare_path)
        inp.comparison = {}
        for cam, cr in cal.cameras.items():
            if cam in other.cameras:
                inp.comparison[cam] = projection_difference(cr.model, other.cameras[cam].model,
                                                            grid_step_px=grid_step_px, region=regions.get(cam))
    return inp


def stage_fit(cal: Calibration, detections: dict[str, dict[str, Any]], v: ValidationReport) -> dict[str, Any] | None:
    """The turntable axis fitted with the board poses tied to the commanded angles (the
    stage-to-rig fit of ``calib/handeye.py``, cameras held): its σ and reprojection RMS. A stage
    that turns other than commanded shows here as an RMS well above the calibration's."""
    from rigcal.calib.bundle import BoardObservation
    from rigcal.calib.handeye import fit_stage_axis
    from rigcal.calib.turntable import axis_angle_error_rad

    tv = v.turntable
    index = {n: i for i, n in enumerate(v.views)}
    poses = {v.name: v.T_rig_board for v in cal.views}
    obs = [BoardObservation(c, index[k], d.ids, d.q, d.p_board) for c in detections if c in cal.cameras
           for k, d in detections[c].items() if k in index and len(d.ids)]
    try:
        ax = fit_stage_axis({c: cr.model for c, cr in cal.cameras.items()},
                            {c: cr.T_rig_cam for c, cr in cal.cameras.items()}, obs,
                            {index[n]: math.radians(a) for n, a in zip(v.views, tv.commanded_deg)},
                            {index[n]: poses[n] for n in v.views}, refine_cameras=False)
    except RigcalError:
        return None
    return {"rms_px": dict(ax.rms_px), "sigma_direction_deg": math.degrees(ax.sigma_direction_rad),
            "sigma_point_m": ax.sigma_point_m,
            "axis_agreement_deg": math.degrees(axis_angle_error_rad(ax.direction, tv.axis.direction))}


def log_figures(path: Path | str, figures: Sequence[Figure], inp: ReportInputs) -> None:
    """The report's figures as images and its per-step and per-view figures as scalars, in rerun."""
    import rerun as rr

    from rigcal.app.output.recording import Recording

    rec = Recording(path)
    try:
        r = rec.rec
        for f in figures:
            r.log(f"report/{f.name}", rr.Image(cv2.cvtColor(f.image, cv2.COLOR_BGR2RGB)), static=True)
        v = inp.validation
        if v is not None and v.turntable is not None:
            for i, e in enumerate(v.turntable.step_error_deg):
                r.set_time("step", sequence=i + 1)
                r.log("report/turntable/step_error_deg", rr.Scalars([float(e)]))
        for i, view in enumerate(inp.calibration.views):
            r.set_time("view", sequence=i)
            for c, x in view.rms_px.items():
                if math.isfinite(x):
                    r.log(f"report/residuals/{c}/view_rms_px", rr.Scalars([float(x)]))
        verdict = "no stage validation" if v is None else ("PASS" if v.passed else "FAIL")
        r.log("report/summary", rr.TextDocument(f"{inp.title}: RMS {inp.calibration.residuals.rms_px:.4f} px; "
                                                f"stage validation {verdict}"), static=True)
    finally:
        rec.close()


def write_report(inp: ReportInputs, out: Path | str, recording: Path | str | None = None) -> dict[str, Any]:
    """Write report.html (and the rerun recording of its figures); returns a summary dict."""
    from rigcal.calib.io.atomic import atomic_write_text

    page, figures = render_html(inp)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, page)
    if recording is not None:
        log_figures(recording, figures, inp)
    summary: dict[str, Any] = {"ok": True, "report": str(out), "figures": [f.name for f in figures],
                               "bytes": len(page.encode("utf-8")), "recording": str(recording) if recording else None}
    if inp.validation is not None:
        summary["validation_pass"] = inp.validation.passed
    if inp.cross is not None:
        summary["cross_validation"] = inp.cross.to_dict()["cameras"]
    if inp.stage_fit:
        summary["stage_fit"] = inp.stage_fit
    if inp.uncertainty:
        summary["uncertainty_median_px"] = {c: u.stats()["median_px"] for c, u in inp.uncertainty.items()}
    return summary
