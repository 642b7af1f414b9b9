"""The first hour at the bench, the files: what a newcomer finds on disk and on the terminal.

Output files are readable by others under the usual umask; exports land in ``results/`` and
read back, folders included; a pipe closed early and a wrong argument end cleanly.
"""

from __future__ import annotations

import io
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from rigcal.app.cli import main
from rigcal.testing.report_sessions import build_session
from rigcal.testing.verdicts import failed_checks

EXPORTS = ("opencv", "ros", "kalibr", "colmap", "mrcal", "orbslam3", "vins", "json", "rigcal")
#: six poses of one sweep: the outer image regions hold no corner (projection σ above 0.5 px
#: there), and six views are too few for two halves of four; the calibration is NOT TRUSTWORTHY
SIX_POSES_FAIL = {"uncertainty", "cross_validation"}


@pytest.fixture(scope="module")
def session_022(tmp_path_factory):
    """A small captured and calibrated session written under umask 022, then reported, validated
    and exported to every format with the command line."""
    old = os.umask(0o022)
    try:
        out = tmp_path_factory.mktemp("first-hour") / "session"
        build_session(out, poses=6)
        cal = out / "results" / "calibration.yaml"
        # build_session writes its calibration without a verdict: validation is not vouched for
        assert main(["validate", str(out), "--out", str(out / "results" / "validation.yaml")]) == 1
        # the page is written; its badge (no verdict) makes the exit status 1
        assert main(["report", str(out), "--no-cross-validation", "--no-recording"]) == 1
        for fmt in EXPORTS:
            # the files are what is checked here, not the loss: a tolerance that admits Kalibr's refit (0.42 px)
            assert main(["export", str(cal), "--format", fmt, "--approximate", "1"]) == 0, fmt
    finally:
        os.umask(old)
    return out


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_every_output_file_is_readable_by_others_under_umask_022(session_022):
    results = session_022 / "results"
    kinds = [results / "calibration.yaml", results / "validation.yaml", session_022 / "truth.yaml",
             results / "report.html", session_022 / "session.yaml"]
    kinds += sorted(session_022.glob("frames/**/*.png"))[:2]
    kinds += [session_022 / "poses.jsonl"]
    kinds += [p for p in results.rglob("*") if p.is_file() and p.suffix != ".rrd"]  # exports, folders too
    assert {"cam0.yaml", "cam0.cameramodel", "vins_config.yaml", "calibration.kalibr.yaml"} <= {p.name for p in kinds}
    for p in kinds:
        assert p.is_file(), p
        assert _mode(p) == 0o644, f"{p.relative_to(session_022)} is {oct(_mode(p))}"


def test_exports_go_to_results_and_json_is_not_named_twice(session_022, capsys):
    results = session_022 / "results"
    assert (results / "calibration.json").is_file()
    assert not (results / "calibration.json.json").exists()
    assert (results / "calibration.ros").is_dir() and (results / "calibration.opencv.yml").is_file()


@pytest.mark.parametrize("folder", ["calibration.ros", "calibration.mrcal", "calibration.vins"])
def test_an_export_folder_reads_back(session_022, tmp_path, capsys, folder):
    out = tmp_path / "back.yaml"
    assert main(["export", str(session_022 / "results" / folder), "--format", "rigcal",
                 "--out", str(out), "--approximate", "--json"]) == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["ok"] and out.is_file()
    from rigcal.calib.io.formats import read_any

    cal, _ = read_any(out)
    assert len(cal.cameras) == 2


def test_a_folder_without_calibration_files_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["export", str(tmp_path / "empty"), "--format", "rigcal"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "without calibration files" in err


class _ClosedPipe(io.StringIO):
    """stdout whose reader has gone away, as under ``| head``."""

    def write(self, s: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")


def test_a_closed_pipe_ends_without_a_traceback(session_022, monkeypatch, capsys):
    monkeypatch.setattr("sys.stdout", _ClosedPipe())
    code = main(["export", str(session_022 / "results" / "calibration.yaml"), "--format", "json",
                 "--out", str(session_022 / "piped.json")])
    assert code == 1
    assert capsys.readouterr().err == ""


LONG_PLAN = """\
schema_version: 1
target: charuco:11x8:0.030:0.022:DICT_5X5_100
camera: sim:stereo
stage: {device: sim:turntable, axes: {A: {unit: deg, min: -360, max: 360}}}
poses:
  - sweep: {A: [-300, 300, 1]}
"""


def test_capture_dry_run_into_a_closed_pipe_ends_quietly(tmp_path):
    """``rigcal capture --dry-run | head``: the reader goes away before the 601 moves are printed."""
    plan = tmp_path / "plan.yaml"
    plan.write_text(LONG_PLAN)
    read, write = os.pipe()
    child = subprocess.Popen([sys.executable, "-c", "import sys; from rigcal.app.cli import main; sys.exit(main())",
                              "capture", "--plan", str(plan), "--dry-run"],
                             stdout=write, stderr=subprocess.PIPE, text=True)
    os.close(write)
    os.close(read)  # the reader (``head``) has gone before rigcal writes
    _, err = child.communicate(timeout=120)
    assert err == "", err


def test_argument_errors_print_json_under_json(capsys):
    assert main(["export", "--json", "x.yaml", "--format", "nonsense"]) == 2
    out, err = capsys.readouterr()
    summary = json.loads(out)
    assert summary["ok"] is False and summary["exit_status"] == 2 and "nonsense" in summary["error"]
    assert "invalid choice" in err


def test_argument_errors_without_json_keep_argparse_usage(capsys):
    assert main(["export"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("usage: rigcal export") and "required" in err


def test_suggested_poses_are_rounded_as_a_person_types_them():
    from rigcal.app.capture.coverage import coverage_text

    text = coverage_text({"cameras": {}, "missing": ["x"],
                          "suggestions": [{"position": {"A": -24.8295, "X": 10.0, "Y": -0.04}, "covers": ["tilt"]}]})
    assert "suggested pose A=-24.8, X=10, Y=0: tilt" in text


def test_report_compares_with_rigcals_own_truth_file(session_022, tmp_path, capsys):
    out = tmp_path / "compare.html"
    assert main(["report", str(session_022), "--compare", str(session_022 / "truth.yaml"), "--out", str(out),
                 "--no-cross-validation", "--no-recording", "--json"]) == 1, capsys.readouterr().err
    d = json.loads(capsys.readouterr().out)
    # the report is written; its badge is not a pass: the calibration carries no verdict
    assert d["ok"] is False and "no verdict: calibrate again" in d["verdict"]["line"]
    assert "truth.yaml" in out.read_text(encoding="utf-8")


def test_a_typo_in_a_calibration_to_compare_is_still_refused(session_022, tmp_path, capsys):
    bad = tmp_path / "typo.yaml"
    bad.write_text((session_022 / "results" / "calibration.yaml").read_text() + "camreas: {}\n")
    assert main(["report", str(session_022), "--compare", str(bad), "--out", str(tmp_path / "r.html"),
                 "--no-cross-validation", "--no-recording"]) == 2
    assert "camreas: unknown top-level key" in capsys.readouterr().err


def test_calibrate_out_elsewhere_leaves_the_sessions_recording_alone(session_022, tmp_path, capsys):
    own = session_022 / "results" / "calibration.rrd"
    before = own.read_bytes() if own.exists() else None
    out = tmp_path / "elsewhere.yaml"
    assert main(["calibrate", str(session_022), "--out", str(out), "--json"]) == 1, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["ok"] is False and SIX_POSES_FAIL <= failed_checks(out) == failed_checks(summary)
    assert out.is_file() and summary["recording"] == str(tmp_path / "elsewhere.rrd")
    assert (tmp_path / "elsewhere.rrd").is_file()
    assert (own.read_bytes() if own.exists() else None) == before


def test_calibrate_recording_follows_the_recording_option(session_022, tmp_path, capsys):
    rec = tmp_path / "mine.rrd"
    assert main(["calibrate", str(session_022), "--out", str(tmp_path / "c.yaml"), "--recording", str(rec),
                 "--json"]) == 1, capsys.readouterr().err
    assert SIX_POSES_FAIL <= failed_checks(tmp_path / "c.yaml")
    assert json.loads(capsys.readouterr().out)["recording"] == str(rec) and rec.is_file()
