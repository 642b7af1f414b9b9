"""``report.html``: one self-contained page from the report's data (``data.py``) and figures
(``figures.py``), every figure embedded as a PNG ``data:`` URI so that the file opens anywhere
without network or other files.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rigcal.calib.assess import JudgedSigma, corner_values
from rigcal.calib.calibration import Calibration
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.verdict import VerdictCheck

from .data import TABLE4, ReportInputs, centre_sigma
from .figures import (
    ColourScale,
    Figure,
    circle_figure,
    circle_residual_figure,
    coverage_figures,
    heatmap,
    png_data_uri,
    residual_figure,
    step_figure,
)
from .verdicts import SessionVerdict, report_verdict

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
td.d,th.d{text-align:left;color:#444}
"""


def _e(s: Any) -> str:
    return html.escape(str(s))


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], left: int = 1, text_last: int = 0) -> str:
    """An HTML table; cells are HTML already; the first ``left`` columns (and the last
    ``text_last``) are left-aligned text. No header row when every header cell is empty."""
    n = len(header)

    def cls(i: int) -> str:
        return "l" if i < left else ("d" if n - i <= int(text_last) else "")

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


def _heatmap_figure(name: str, caption: str, values: np.ndarray, grid: Any, image_size: tuple[int, int], *,
                    region: np.ndarray, title: str) -> Figure:
    """A map in pixels on a logarithmic scale that reaches its largest value (stated at the top of
    the bar and in the caption): an image corner tens of pixels off never looks like 0.05 px."""
    scale = ColourScale.spanning(values, "px")
    img = heatmap(values, grid, image_size, unit="px", region=region, title=title, scale=scale)
    return Figure(name, f"{caption}; {scale.describe()}", img, scale)


def _sigma_source(u: JudgedSigma, worst_from: str | None) -> str:
    """The caption's words for the model(s) a judged σ map comes from."""
    if worst_from is None:
        return "no model gives a σ"
    if len(u.maps) == 1:
        return f"from {worst_from}"
    weights = ", ".join(f"{m.label} {m.weight:.3g}" for m in u.maps)
    return (f"averaged over the models by their evidence (weights: {weights}); the worst mostly from "
            f"{worst_from}")


def _largest(values: np.ndarray) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else float("nan")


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
    verdict = report_verdict(inp)
    parts.append(_section("summary", "Summary", _summary(inp, verdict)))
    parts.append(_section("verdict", "Verdict", _verdict(verdict)))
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
        body = (f"<p>Stage validation on {len(v.views)} poses of a turntable: {_badge(v.passed)} "
                f'(its checks: <a href="#verdict">Verdict</a>)</p>')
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
        table4 = ("<div><h3>Circle-fit RMS, % of scene size, beside Ramalingam, Sturm &amp; Lodha 2005, Table 4</h3>"
                  + _table(["camera", "grids", "central", "non-central"], t4) + "</div>")
        body += _row(figures_table, "<div>" + table4 + _stage_fit(inp) + "</div>")
        body += _row(fig(step_figure(v)), fig(circle_figure(v)), fig(circle_residual_figure(v)))
    elif v is not None and v.linear is not None:
        d = v.linear.to_dict()
        body = (f"<p>Stage validation on {len(v.views)} poses of a linear stage: {_badge(v.passed)} "
                f'(its checks: <a href="#verdict">Verdict</a>)</p>')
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
        body = (f'<p class="note">The 1σ projection uncertainty the verdict judged (worst direction), from the '
                f"bundle's covariance after the rotation that best explains the error in the image's middle "
                f"(mrcal's focus circle): what two independent calibrations differ by. Where the calibrated "
                f"model is leaner than its family's richest, the richer models are refitted on the same "
                f"corners and each pixel shows the radius about the calibrated projection that holds 68.3 % "
                f"of the projection averaged over all of them by their evidence (BIC weights; each model's "
                f"σ and its offset from the calibrated model): a lean model's own σ cannot hold what it "
                f"leaves out where no corner was seen. The caption gives the weights and the model whose "
                f"spread the worst value holds. White: where corners were seen. The last column: a rig-frame point "
                f"{inp.distance_m:g} m away, projected with the camera-to-rig transform uncertain too and no "
                f"rotation removed.</p>")
        rows, figs = [], []
        for cam, u in inp.uncertainty.items():
            m = cal.cameras[cam].model
            worst, source = u.worst()
            own = u.largest_by_model()
            label = _sigma_source(u, source)
            figs.append(fig(_heatmap_figure(
                f"uncertainty_{cam}", f"{cam}: 1σ projection uncertainty the verdict judged, px, {label}",
                u.sigma_px, u.grid, m.image_size, region=(inp.uncertainty_seen or {}).get(cam),
                title=f"{cam}: 1-sigma projection uncertainty")))
            rig = (inp.uncertainty_rig or {}).get(cam)
            corners = [c for c in corner_values(u.sigma_px) if math.isfinite(c)]
            seen = (inp.uncertainty_seen or {}).get(cam)
            rows.append([_e(cam), _num(worst, ".4f"), _num(max(corners) if corners else float("nan"), ".4f"),
                         _num(centre_sigma(u, m.image_size), ".4f"),
                         _num(_largest(u.sigma_px[seen]) if seen is not None else float("nan"), ".4f"),
                         _e(source or "–"),
                         "<br>".join(f"{_e(k)}: {_num(v, '.4f')}" for k, v in own.items()),
                         _num(centre_sigma(rig, m.image_size), ".4f") if rig is not None else "–"])
        body += _row(*figs) + _table(["camera", "worst over the image (px)", "worst image corner (px)",
                                      "middle, median (px)", "largest where corners were seen (px)",
                                      "the worst from", "each model's largest (px)",
                                      f"rig point at {inp.distance_m:g} m, middle median (px)"], rows)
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
            figs.append(fig(_heatmap_figure(f"crossval_{cam}", f"{cam}: half A against half B, px",
                                            d.diff_px, d.grid, m.image_size, region=d.region,
                                            title=f"{cam}: projection difference of the halves")))
            rows.append([_e(cam), _num(d.rms_px, ".4f"), _num(d.median_px, ".4f"), _num(d.max_px, ".4f"),
                         _num(_largest(d.diff_px), ".4f"), f"{d.rotation_deg:.4f}"])
        body += _row(*figs) + _table(["camera", "RMS in area (px)", "median in area (px)", "largest in area (px)",
                                      "largest over the image (px)", "implied rotation (deg)"], rows)
    else:
        body += f'<p class="note">No cross-validation: {_e(inp.cross_error or "not computed")}.</p>'
    if inp.comparison:
        body += f"<h3>Against {_e(inp.comparison_path)}</h3>"
        rows, figs = [], []
        for cam, d in inp.comparison.items():
            m = cal.cameras[cam].model
            figs.append(fig(_heatmap_figure(f"compare_{cam}", f"{cam}: this calibration against the other, px",
                                            d.diff_px, d.grid, m.image_size, region=d.region,
                                            title=f"{cam}: projection difference")))
            rows.append([_e(cam), _num(d.rms_px, ".4f"), _num(d.max_px, ".4f"), _num(_largest(d.diff_px), ".4f"),
                         f"{d.rotation_deg:.4f}"])
        body += _row(*figs) + _table(["camera", "RMS in area (px)", "largest in area (px)",
                                      "largest over the image (px)", "implied rotation (deg)"], rows)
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


def _summary(inp: ReportInputs, verdict: SessionVerdict) -> str:
    cal = inp.calibration
    rows = [["verdict", f'<span id="verdict-badge">{_badge(verdict.passed)}</span> '
             f'<span id="verdict-line">{_e(verdict.line)}</span>'],
            ["calibration", _e(inp.calibration_path)], ["method", _e(cal.method)],
            ["RMS reprojection", f"{cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners, "
             f"{cal.residuals.views} views, {cal.residuals.outliers} outliers rejected"]]
    if inp.session_path is not None:
        rows.insert(1, ["session", _e(inp.session_path)])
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


def _check_table(lines: Sequence[VerdictCheck]) -> str:
    """Checks as a table: value, limit, unit, pass/fail, what was measured, what fixes it."""
    rows = [[_e(c.label), _num(c.value), _num(c.limit, ".4g"), _e(c.unit),
             _badge(c.passed) + (" advisory" if c.advisory else ""), _e(c.detail), _e(c.action)] for c in lines]
    return _table(["check", "value", "limit", "unit", "", "what was measured", "what to do"], rows, text_last=2)


def _verdict(verdict: SessionVerdict) -> str:
    """The badge and its line, then the calibration's checks and the stage validation's."""
    body = "<h3>Calibration checks</h3>"
    if verdict.calibration is None:
        body += _table(["check", "result"], [["calibration verdict", "none stored: calibrate again"]], left=2)
    else:
        body += _check_table(verdict.calibration)
    if verdict.validation is not None:
        body += ('<h3>Stage validation checks (figures in <a href="#validation">Stage validation</a>)</h3>'
                 + _check_table(verdict.validation))
    return body




def write_html(inp: ReportInputs, out: Path | str) -> tuple[str, list[Figure]]:
    """Render the page and write it to ``out`` atomically; returns the page and its figures."""
    page, figures = render_html(inp)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, page)
    return page, figures
