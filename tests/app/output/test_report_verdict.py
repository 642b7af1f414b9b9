"""``rigcal report``: one badge for the calibration's verdict and the stage validation, the checks
of both, and colour scales of the maps that reach their largest value."""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration
from rigcal.calib.verdict import Verdict, VerdictCheck
from rigcal.testing.report_sessions import shared_session

UNCERTAINTY_ACTION = "capture views with the board in the image corners"


def failing_verdict() -> Verdict:
    return Verdict([VerdictCheck("fit", 0.08, 0.5, "px", True, "RMS 0.08 px over 952 corners"),
                    VerdictCheck("uncertainty", 58.4, 1.0, "px", False, "1σ 58.4 px in the image's top-left corner",
                                 UNCERTAINTY_ACTION, camera="cam1")])


def passing_verdict() -> Verdict:
    return Verdict([VerdictCheck("fit", 0.08, 0.5, "px", True, "RMS 0.08 px over 952 corners")])


def with_verdict(src: Path, out: Path, verdict: Verdict | None) -> Path:
    cal = read_calibration(src)
    cal.verdict = verdict
    write_calibration(cal, out)
    return out


def report(session: Path, calibration: Path, out: Path, *extra: str) -> tuple[int, dict, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["report", str(session), "--calibration", str(calibration), "--out", str(out), "--json", *extra])
    return rc, json.loads(buf.getvalue().strip().splitlines()[-1]), out.read_text(encoding="utf-8")


def summary_verdict(page: str) -> tuple[str, str]:
    badge = re.search(r'<span id="verdict-badge"><span class="(pass|fail)">', page).group(1)
    line = html.unescape(re.search(r'<span id="verdict-line">(.*?)</span>', page, re.S).group(1))
    return badge, line


@pytest.fixture(scope="module")
def failing(tmp_path_factory):
    """The shared session (its stage validation passes), reported with a calibration whose
    verdict fails on the uncertainty check: cross-validation and recording on."""
    s = shared_session(0.0)
    tmp = tmp_path_factory.mktemp("verdict")
    cal = with_verdict(s["calibration"], tmp / "calibration.yaml", failing_verdict())
    rc, d, page = report(s["session"], cal, tmp / "report.html")
    return s, cal, tmp / "report.html", rc, d, page


def test_a_failing_verdict_makes_the_badge_fail_with_the_check_s_action(failing):
    _, _, _, rc, d, page = failing
    assert rc == 1 and d["validation_pass"] is True  # the stage is fine: the calibration is not
    badge, line = summary_verdict(page)
    assert badge == "fail" and line == failing_verdict().line()
    assert line.startswith("NOT TRUSTWORTHY: uncertainty[cam1] ") and UNCERTAINTY_ACTION in line
    assert d["ok"] is False and d["verdict"]["pass"] is False and d["verdict"]["line"] == line
    section = re.search(r'<section id="verdict">(.*?)</section>', page, re.S).group(1)
    row = re.search(r"<tr><td class=\"l\">uncertainty\[cam1\]</td>(.*?)</tr>", section).group(1)
    assert "58.4" in row and ">1<" in row and 'class="fail"' in row and UNCERTAINTY_ACTION in row
    assert "Stage validation checks" in section and section.count('class="pass"') >= 5  # fit + 4 stage checks


def test_the_maps_colour_scales_reach_their_largest_value(failing):
    """The uncertainty of the 8-view session is below 0.1 px where the board was and tens of
    pixels in the image corners it never reached: the colour bar's top states the largest value
    over the whole image (computed here by calib on its own), not a clip near 0.1 px."""
    from rigcal.app.output.report import render_html
    from rigcal.app.services.report import ReportOptions, gather_report
    from rigcal.calib.assess import verdict_sigma
    from rigcal.calib.compare import coverage_mask
    from rigcal.calib.validate import observed_pixels

    s, cal_path, _, _, _, page = failing
    cal = read_calibration(cal_path)
    for cam in ("cam0", "cam1"):
        u = verdict_sigma(cal, cam)  # the σ the verdict judges, on its grid
        region = coverage_mask(observed_pixels(s["detections"][cam]), u.grid)
        worst, in_area = float(np.nanmax(u.sigma_px)), float(np.max(u.sigma_px[region]))
        assert worst > 10.0 and in_area < 0.2, (worst, in_area)
        caption = re.search(rf'<figure id="fig-uncertainty_{cam}">.*?<figcaption>(.*?)</figcaption>', page,
                            re.S).group(1)
        assert f"to {worst:.3g} px (the largest value)" in caption and "logarithmic" in caption
        cells = re.search(rf"<tr><td class=\"l\">{cam}</td>(.*?)</tr>",
                          re.search(r'<section id="uncertainty">(.*?)</section>', page, re.S).group(1)).group(1)
        assert f"{worst:.4f}" in cells and f"{in_area:.4f}" in cells
    inp = gather_report(ReportOptions(s["session"], cal_path, record=False), detections=s["detections"])
    _, figures = render_html(inp)
    by_name = {f.name: f for f in figures}
    for cam, d in inp.cross.differences.items():
        f = by_name[f"crossval_{cam}"]
        assert f.scale.hi == pytest.approx(float(np.nanmax(d.diff_px)), rel=1e-12) and f.scale.hi > 10.0
        # the calibrated area stays well down the bar, the worst corner at its top
        assert f.scale.fraction(np.array([d.median_px]))[0] < 0.6
        assert f.scale.fraction(np.array([f.scale.hi]))[0] == 1.0
    for cam, u in inp.uncertainty.items():
        assert by_name[f"uncertainty_{cam}"].scale.hi == pytest.approx(float(np.nanmax(u.sigma_px)), rel=1e-12)


def test_the_colour_bar_prints_its_top_value():
    """The bar's top label is the scale's largest value: the pixels of its text differ between two
    maps whose largest values differ, all else equal."""
    from rigcal.app.output.report.figures import ColourScale, heatmap
    from rigcal.calib.compare import PixelGrid

    grid = PixelGrid.over((320, 200), 16.0)
    base = np.full(grid.shape, 0.05)
    a, b = base.copy(), base.copy()
    a[0, 0], b[0, 0] = 40.0, 7.0
    sa, sb = ColourScale.spanning(a, "px"), ColourScale.spanning(b, "px")
    assert (sa.hi, sb.hi) == (40.0, 7.0) and sa.ticks()[-1] == 40.0 and sb.ticks()[-1] == 7.0
    ia = heatmap(a, grid, (320, 200), title="t", unit="px", scale=sa)
    ib = heatmap(b, grid, (320, 200), title="t", unit="px", scale=sb)
    label = (slice(25, 45), slice(440 + 10 + 18 + 4, 440 + 90))  # right of the bar's top
    assert np.any(ia[label] != ib[label])
    assert sa.fraction(np.array([0.05]))[0] == 0.0 and sa.fraction(np.array([40.0]))[0] == 1.0


def test_the_badge_passes_only_with_a_passing_verdict_and_a_passing_stage(tmp_path):
    ok_stage, bad_stage = shared_session(0.0), shared_session(0.1)
    cal = with_verdict(ok_stage["calibration"], tmp_path / "pass.yaml", passing_verdict())
    rc, d, page = report(ok_stage["session"], cal, tmp_path / "a.html", "--no-cross-validation", "--no-recording")
    assert rc == 0 and summary_verdict(page) == ("pass", "TRUSTWORTHY") and d["ok"] is True

    cal = with_verdict(bad_stage["calibration"], tmp_path / "pass-bad-stage.yaml", passing_verdict())
    _, d, page = report(bad_stage["session"], cal, tmp_path / "b.html", "--no-cross-validation", "--no-recording")
    badge, line = summary_verdict(page)
    assert badge == "fail" and d["ok"] is False
    assert line.startswith("NOT TRUSTWORTHY: calibration trustworthy, but stage validation FAIL: step_deg 0.1")
    assert "check the turntable's steps per degree" in line

    rc, d, page = report(ok_stage["session"], ok_stage["calibration"], tmp_path / "c.html",
                         "--no-cross-validation", "--no-recording")  # written before verdicts existed
    badge, line = summary_verdict(page)
    assert badge == "fail" and "no verdict: calibrate again" in line and d["ok"] is False
    assert "none stored: calibrate again" in page


def test_the_report_recording_holds_the_verdict(failing):
    from rerun.chunk import RrdReader

    _, _, out, _, _, _ = failing
    texts: dict[str, list[str]] = {}
    for ch in RrdReader(str(out.with_suffix(".rrd"))).stream():
        batch = ch.to_record_batch()
        for col in ("TextLog:text", "TextDocument:text"):
            if col in batch.schema.names:
                texts.setdefault(str(ch.entity_path), []).extend(t for row in batch.column(col).to_pylist()
                                                                  for t in row)
    line = failing_verdict().line()
    assert texts["/report/verdict"] == [line]
    assert texts["/report/summary"][0].startswith(f"Calibration report: session: FAIL: {line}")
    table = texts["/report/verdict/checks"][0]
    assert "| uncertainty[cam1] | 58.4 | 1 | px | FAIL |" in table and UNCERTAINTY_ACTION in table


def test_a_calibration_recording_logs_its_verdict(tmp_path):
    from rerun.chunk import RrdReader

    from rigcal.app.output.recording import Recording

    cal = read_calibration(shared_session(0.0)["calibration"])
    cal.verdict = failing_verdict()
    with Recording(tmp_path / "cal.rrd") as rec:
        rec.calibration(cal)
    cal.verdict = None
    with Recording(tmp_path / "old.rrd") as rec:
        rec.calibration(cal)
    found: dict[str, list] = {}
    for ch in RrdReader(str(tmp_path / "cal.rrd")).stream():
        batch = ch.to_record_batch()
        for col in batch.schema.names:
            if col in ("TextLog:text", "Scalars:scalars", "TextLog:level"):
                found.setdefault(f"{ch.entity_path}:{col}", []).extend(batch.column(col).to_pylist())
    assert found["/results/verdict:TextLog:text"] == [[failing_verdict().line()]]
    assert found["/results/verdict:TextLog:level"] == [["WARN"]]
    assert found["/results/verdict/uncertainty/cam1:Scalars:scalars"] == [[58.4]]
    assert found["/results/verdict/fit:Scalars:scalars"] == [[0.08]]
    old = [t for ch in RrdReader(str(tmp_path / "old.rrd")).stream() if str(ch.entity_path) == "/results/verdict"
           for row in ch.to_record_batch().column("TextLog:text").to_pylist() for t in row]
    assert old == ["NOT TRUSTWORTHY: no verdict: calibrate again (this calibration was written without its checks)"]

