"""``rigcal report``: report.html rendered in headless Chromium with every section filled."""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from rigcal.app.capture.detections import DETECTION_COUNTER
from rigcal.app.cli import report as report_command
from rigcal.app.output.recording import recorded_entities
from rigcal.testing.report_sessions import command, shared_session

CHROMIUM_INSTALL = "apt-get update && apt-get install -y chromium"
SECTIONS = ["summary", "rig", "target", "coverage", "residuals", "parameters", "validation", "uncertainty",
            "differences", "software"]


def chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.fail(f"headless Chromium is needed to render the report; install it with: {CHROMIUM_INSTALL}")


def chromium_args(profile: Path) -> list[str]:
    return [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    s = shared_session(0.1)
    out = tmp_path_factory.mktemp("report") / "report.html"
    buf = io.StringIO()
    DETECTION_COUNTER.reset()
    with contextlib.redirect_stdout(buf):
        rc = command(report_command, [str(s["session"]), "--out", str(out), "--json"])
    s = {**s, "detections_run": DETECTION_COUNTER.count}
    return s, out, rc, json.loads(buf.getvalue().strip().splitlines()[-1])


def test_report_of_a_captured_session_detects_nothing_again(report):
    """The capture stored every pose's corners: the report reads them (its coverage figures show
    all 8 poses of both cameras) and runs no detection at all."""
    s, _, rc, d = report
    assert rc == 1 and d["ok"] is False  # the badge fails: see the test below
    assert s["detections_run"] == 0
    assert sorted(p.name for p in (s["session"] / "detections").iterdir()) == [f"{i:06d}.npz" for i in range(8)]
    for cam in ("cam0", "cam1"):
        n = sum(len(x) for x in s["detections"][cam].values())
        assert d["detections"][cam] == {"views": 8, "corners": n} and n > 8 * 20


def test_report_command_writes_a_self_contained_page_with_every_section(report, capsys):
    s, out, rc, d = report
    # the page is written and the exit status is its badge's: FAIL, for the stage's over-travel
    # (step_deg 0.113 deg against 0.05) and the shared calibration, written without its checks
    assert rc == 1 and d["ok"] is False and d["verdict"]["badge"] == "FAIL"
    assert {c["check"] for c in d["verdict"]["validation_checks"] if not c["pass"]} == {"step_deg"}
    assert d["verdict"]["calibration_checks"] is None and "no verdict" in d["verdict"]["line"]
    page = out.read_text(encoding="utf-8")
    for sid in SECTIONS:
        m = re.search(f'<section id="{sid}">(.*?)</section>', page, re.S)
        assert m, sid
        assert "<table" in m.group(1) or "<img" in m.group(1), sid
    # every section filled: no stated absence anywhere
    assert 'class="note">No ' not in page
    # self-contained: every image is an embedded PNG, nothing is fetched
    srcs = re.findall(r'src="([^"]+)"', page)
    assert len(srcs) >= 10 and all(x.startswith("data:image/png;base64,") for x in srcs)
    assert "http://" not in page and "https://" not in page
    # the stage over-travels 0.1 deg a step: the page says FAIL and names the check
    summary = re.search(r'<section id="summary">(.*?)</section>', page, re.S).group(1)
    assert 'class="fail"' in summary and "step_deg" in summary
    assert "0.49" in page and "2.40" in page  # seed 002 Table 4 beside the session's figure


def test_report_summary_figures(report):
    s, _, _, d = report
    from rigcal.calib.io.calibration_yaml import read_calibration

    cal = read_calibration(s["calibration"])
    assert d["validation_pass"] is False
    # tying the board poses to the commanded angles of a stage that over-travels costs accuracy
    assert min(d["stage_fit"]["rms_px"].values()) > 3 * cal.residuals.rms_px
    assert all(0 < u < 0.5 for u in d["uncertainty_median_px"].values())
    assert set(d["cross_validation"]) == {"cam0", "cam1"}
    assert all(0 < c["max_px"] < 0.5 for c in d["cross_validation"].values())


def test_report_figures_are_in_the_rerun_recording(report):
    _, out, _, _ = report
    entities = recorded_entities(out.with_suffix(".rrd"))
    for e in ("/report/step_errors", "/report/circles", "/report/crossval_cam0", "/report/uncertainty_cam1",
              "/report/coverage_cam0", "/report/turntable/step_error_deg", "/report/summary"):
        assert e in entities, (e, sorted(entities))


def test_report_renders_in_headless_chromium(report, tmp_path):
    _, out, _, _ = report
    dom = subprocess.run(chromium_args(tmp_path / "profile-dom") + ["--window-size=1280,1000", "--dump-dom",
                         out.resolve().as_uri()], capture_output=True, text=True, timeout=120)
    body = re.search(r"<body([^>]*)>", dom.stdout)
    assert body, dom.stderr[-2000:]
    loaded = re.search(r'data-images-loaded="(\d+)/(\d+)"', body.group(1))
    assert loaded and loaded.group(1) == loaded.group(2) and int(loaded.group(2)) >= 10, body.group(1)
    height = int(re.search(r'data-height="(\d+)"', body.group(1)).group(1))
    assert height <= 4400, f"the report is {height} px tall; the screenshot shows 4400"

    shot = tmp_path / "report.png"
    subprocess.run(chromium_args(tmp_path / "profile-shot") + ["--window-size=1280,4400", f"--screenshot={shot}",
                   out.resolve().as_uri()], capture_output=True, timeout=120, check=True)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (4400, 1280)
    content = img[:height]
    assert np.mean(np.any(content < 245, axis=2)) > 0.15  # text, tables, figures: not a blank page
    # the viridis heatmaps (green-blue-yellow) and the red FAIL badge are on screen
    b, g, r = (content[..., i].astype(int) for i in range(3))
    assert np.sum((g > 150) & (r < 120) & (b > 80) & (b < 180)) > 2000
    assert np.sum((r > 180) & (g < 70) & (b < 70)) > 200
    print(json.dumps({"screenshot": str(shot), "height_px": height}))


def test_report_compares_two_sessions_of_the_same_rig(tmp_path):
    """The two test sessions see the same simulated cameras: their calibrations differ by
    little over the calibrated area, and the report shows that difference per camera."""
    from rigcal.app.output.report import render_html
    from rigcal.app.services.report import ReportOptions, gather_report

    a, b = shared_session(0.1), shared_session(0.0)
    inp = gather_report(ReportOptions(a["session"], a["calibration"], out=tmp_path / "report.html",
                                      compare=b["calibration"], cross_validation=False), detections=a["detections"])
    assert set(inp.comparison) == {"cam0", "cam1"}
    for d in inp.comparison.values():
        assert d.region.sum() > 50
        assert d.max_px < 0.5, d.to_dict()
        assert d.rms_px > 1e-4  # two noisy calibrations are not identical
    page, figures = render_html(inp)
    assert {"compare_cam0", "compare_cam1"} <= {f.name for f in figures}
    assert 'class="note">No cross-validation' in page  # switched off, and the page says so
