"""The first hour, scripted: ``make demo``'s command into a fresh folder, the report, an export to
every format ``rigcal export --format`` writes and each read back, then the desktop program
reopened on the session. What is asserted is what a person checks by eye: the verdict shown is
the one stored, the RMS shown is the file's, the report's badge, each export equal to the
calibration or stating its loss."""

from __future__ import annotations

import contextlib
import html
import io
import json
import re
import shutil
from pathlib import Path

import pytest
import yaml

from rigcal.app.cli import main
from rigcal.app.cli.export import FORMATS_OUT
from rigcal.app.output.report.verdicts import session_verdict
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.formats import default_output, read_any
from rigcal.testing.demo_sessions import shared_demo


def run(*argv: str) -> tuple[int, dict, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([*argv, "--json"])
    lines = out.getvalue().strip().splitlines()
    return rc, json.loads(lines[-1]) if lines else {}, err.getvalue()


def read_back(written: list[Path]):
    """What another system reads of an export: its files together, or the one that names the others
    (a VINS-Fusion config names its camera files)."""
    from rigcal.calib.errors import FileFormatError

    try:
        return read_any(written if len(written) > 1 else written[0])[0]
    except FileFormatError:
        configs = [p for p in written if "config" in p.name]
        assert len(configs) == 1, written
        return read_any(configs[0])[0]


@pytest.fixture(scope="module")
def first_hour(tmp_path_factory) -> dict:
    """The demo's session (copied: the report and the exports write into it), reported and
    exported to every format; a format that cannot hold the lenses exactly is refitted
    (``--approximate 1``), a one-camera format gets ``--camera cam0``."""
    demo, status, summary = shared_demo()
    session = tmp_path_factory.mktemp("first-hour") / "demo-session"
    shutil.copytree(demo, session)
    cal = session / "results" / "calibration.yaml"
    report = run("report", str(session))
    exports = {}
    folder = session / "results" / "exports"  # beside the calibration, under the names export gives them
    folder.mkdir()
    for fmt in FORMATS_OUT:
        out = folder / default_output(cal, fmt, 2).name
        rc, d, err = run("export", str(cal), "--format", fmt, "--out", str(out))
        extra: list[str] = []
        if rc == 2 and "holds at most 1 cameras" in err:
            extra = ["--camera", "cam0"]
            rc, d, err = run("export", str(cal), "--format", fmt, "--out", str(out), *extra)
        if rc == 2 and "--approximate" in err:
            rc, d, err = run("export", str(cal), "--format", fmt, "--out", str(out), "--approximate", "1", *extra)
        exports[fmt] = (rc, d, err)
    return {"session": session, "status": status, "summary": summary, "report": report, "exports": exports,
            "calibration": read_calibration(cal)}


def test_the_demo_s_verdict_is_the_stored_one_and_its_exit_status(first_hour):
    cal, s = first_hour["calibration"], first_hour["summary"]
    assert cal.verdict is not None
    assert s["verdict"]["line"] == cal.verdict.line()
    assert first_hour["status"] == (0 if s["ok"] else 1)
    assert s["rms_px"] == pytest.approx(cal.residuals.rms_px, rel=1e-12)


def test_the_report_s_badge_is_the_calibration_s_verdict_with_the_stage_s(first_hour):
    rc, d, _ = first_hour["report"]
    cal, session = first_hour["calibration"], first_hour["session"]
    stage = yaml.safe_load((session / "results" / "validation.yaml").read_text(encoding="utf-8"))
    page = (session / "results" / "report.html").read_text(encoding="utf-8")
    badge = re.search(r'<span id="verdict-badge"><span class="(pass|fail)">', page).group(1)
    line = html.unescape(re.search(r'<span id="verdict-line">(.*?)</span>', page, re.S).group(1))
    expected = session_verdict(cal.verdict, None)  # the stage's checks join below
    assert rc == (0 if d["ok"] else 1) and d["verdict"]["line"] == line
    assert line.startswith(expected.line)
    stage_ok = d["validation_pass"]
    assert badge == ("pass" if cal.verdict.passed and stage_ok else "fail") and d["ok"] is (badge == "pass")
    assert stage_ok is all(c["pass"] for c in stage["checks"])  # the report validates again: as the demo did
    assert f"{cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners" in page


@pytest.mark.parametrize("fmt", FORMATS_OUT)
def test_every_export_reads_back_as_the_calibration_or_states_its_loss(first_hour, fmt):
    rc, d, err = first_hour["exports"][fmt]
    cal = first_hour["calibration"]
    assert rc in (0, 1), f"{fmt}: {err}"
    back = read_back([Path(p) for p in d["written"]])
    held = d.get("cameras") or {name: {"exact": True, "max_px": 0.0} for name in cal.cameras}
    assert len(back.cameras) == len(held)
    losses = {c["camera"]: c["value"] for c in d["verdict"]["checks"] if c["name"] == "conversion_loss"}
    for (name, h), (_, cam) in zip(held.items(), back.cameras.items()):
        original = cal.cameras[name].model
        if h["exact"]:
            a, b = original.params_dict(), cam.model.params_dict()
            assert set(a) <= set(b), (fmt, name, sorted(a), sorted(b))
            for p, x in a.items():
                assert b[p] == pytest.approx(x, rel=1e-9, abs=1e-9), (fmt, name, p)
            assert losses.get(name, 0.0) == 0.0
        else:  # refitted: the loss is stated, and the verdict's check carries it
            assert h["max_px"] > 0 and losses[name] == pytest.approx(h["max_px"], rel=1e-9), (fmt, name)
            assert (rc == 0) is (h["max_px"] <= 1.0)
        assert list(cam.model.image_size) == list(original.image_size)


def test_the_desktop_program_reopened_on_the_session_shows_its_calibration_verdict_and_validation(
        first_hour, qtbot, tmp_path, monkeypatch):
    from rigcal.app.gui.main import make_window

    for kind in ("CONFIG", "STATE", "DATA"):
        monkeypatch.setenv(f"XDG_{kind}_HOME", str(tmp_path / kind.lower()))
    from rigcal.app.gui_state.settings import settings_path

    session, cal = first_hour["session"], first_hour["calibration"]
    monkeypatch.chdir(session.parent)
    w = make_window(settings_path(), session=str(session), reopen=False)
    qtbot.addWidget(w)
    try:
        cp, vp = w.calibrate_panel, w.validate_panel
        qtbot.waitUntil(lambda: "RMS" in cp.status.text() and "stage validation" in vp.verdict.text(), timeout=20000)
        assert w.error_boxes == []
        assert cp.verdict.text() == cal.verdict.line()
        assert ("#2e7d32" in cp.verdict.styleSheet()) is cal.verdict.passed
        shown = [[cp.verdict_checks.item(i, j).text() for j in (0, 4)] for i in range(cp.verdict_checks.rowCount())]
        assert shown == [[c.label, ("pass" if c.passed else "FAIL") + (" (advisory)" if c.advisory else "")]
                         for c in cal.verdict.checks]
        assert f"RMS {cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners" in cp.status.text()
        assert cp.method.currentText() == cal.method
        rows = {vp.checks.item(i, 0).text(): vp.checks.item(i, 4).text() for i in range(vp.checks.rowCount())}
        stage_ok = all(r == "pass" for r in rows.values())
        assert "step_deg" in rows
        assert vp.verdict.text().startswith("PASS" if cal.verdict.passed and stage_ok else "FAIL")
        assert f"stage validation {'pass' if stage_ok else 'FAIL'}" in vp.verdict.text()
        assert w.session_label.text() == "session demo-session"
        assert w.session_label.toolTip() == f"session {session.resolve()}"
    finally:
        w.state.close()


def test_the_session_s_recording_holds_the_stored_verdict(first_hour):
    from rerun.chunk import RrdReader

    cal = first_hour["calibration"]
    lines = [t for ch in RrdReader(str(first_hour["session"] / "recording.rrd")).stream()
             if str(ch.entity_path) == "/results/verdict"
             for row in ch.to_record_batch().column("TextLog:text").to_pylist() for t in row]
    assert lines == [cal.verdict.line()]
