"""Every long command shows its stages and a progress bar on stderr, and none under ``--json`` or
with ``--no-progress``: ``calibrate``, ``report``, ``validate`` and ``capture`` through
``rigcal.app.cli.main`` on the small simulated session (or the capture fakes), and ``demo`` for
each kind of scenario (turntable, self-calibration, generic) with its work replaced by a stand-in
that reports progress as the real one does (the real generic demo's progress is run once)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rigcal.app.cli import main
from rigcal.drivers import specs

BAR = "%  ETA"  # in every line of the bar


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A copy of the small simulated session (8 poses, calibrated, corners stored)."""
    from rigcal.testing.report_sessions import shared_session

    dst = tmp_path_factory.mktemp("progress") / "session"
    shutil.copytree(shared_session(0.0)["session"], dst)
    return dst


def _commands(session: Path, tmp: Path) -> dict[str, list[str]]:
    return {
        "calibrate": ["calibrate", str(session), "--model", "pinhole", "--out", str(tmp / "cal.yaml"),
                      "--recording", str(tmp / "cal.rrd")],
        "report": ["report", str(session), "--out", str(tmp / "report.html"), "--no-recording"],
        "validate": ["validate", str(session)],
    }


@pytest.mark.parametrize("command", ["calibrate", "report", "validate"])
def test_long_commands_show_progress_on_stderr(command, small, tmp_path, capsys):
    assert main(_commands(small, tmp_path)[command]) in (0, 1)  # 1: a verdict may fail on 8 poses
    shown = capsys.readouterr()
    bar = [line for line in shown.err.splitlines() if BAR in line]
    assert len(bar) >= 3 and any(" 100 %  ETA" in line for line in bar)  # stages on the way, one complete
    assert BAR not in shown.out  # stdout keeps the result alone
    if command == "calibrate":
        assert "stage: mono/cam0" in shown.err and "stage: bundle/done" in shown.err
        assert "calibrating cam1" in shown.err and "joint refinement of the rig" in shown.err


SERVICES = {"calibrate": ("rigcal.app.services.calibrate", "calibrate_session"),
            "report": ("rigcal.app.services.report", "write_report"),
            "validate": ("rigcal.app.services.validate", "validate_session")}


@pytest.mark.parametrize("command", list(SERVICES))
def test_long_commands_show_none_under_json_or_no_progress(command, small, tmp_path, capsys, monkeypatch):
    """The service replaced by a stand-in that reports a stage and progress as the real one does."""
    import importlib

    from rigcal.calib.errors import InputError

    def stand_in(options, trace=None):
        trace.stage("stand-in/work")
        trace.progress(1, 2, "stand-in")
        raise InputError("the stand-in ends here")

    module, name = SERVICES[command]
    monkeypatch.setattr(importlib.import_module(module), name, stand_in)
    argv = _commands(small, tmp_path)[command]
    for quiet in ([], ["--json"], ["--no-progress"]):
        assert main([*argv, *quiet]) == 2
        err = capsys.readouterr().err
        assert (BAR in err and "stage: stand-in/work" in err) == (not quiet), quiet


PLAN = """\
schema_version: 1
camera: fake:noise
stage: {device: fake:fast, axes: {A: {unit: deg, min: -2000, max: 2000, speed: 10}}}
settle_s: 0.05
poses:
  - sweep: {A: [0, 20, 10]}
"""


def test_capture_shows_progress_unless_json_or_no_progress(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(specs.CAMERA_KINDS, "fake", "rigcal.testing.capture_fakes:open_noise_camera")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake", "rigcal.testing.capture_fakes:open_fast_stage")
    plan = tmp_path / "plan.yaml"
    plan.write_text(PLAN)
    assert main(["capture", "--plan", str(plan), "--out", str(tmp_path / "a")]) == 0
    assert "3/3 100 %  ETA" in capsys.readouterr().err
    for n, quiet in enumerate((["--json"], ["--no-progress"])):
        assert main(["capture", "--plan", str(plan), "--out", str(tmp_path / f"b{n}"), *quiet]) == 0
        assert BAR not in capsys.readouterr().err, quiet


@pytest.mark.parametrize("scenario", ["turntable-stereo", "selfcal-general", "generic-fisheye"])
def test_demo_of_each_kind_asks_for_progress_unless_json_or_no_progress(scenario, tmp_path, capsys, monkeypatch):
    from rigcal.app.demos import scenarios
    from rigcal.app.output.progress import ProgressBar
    from rigcal.calib.errors import InputError

    asked = []

    def stand_in(req):
        asked.append(req.progress)
        if req.progress:  # what the scenario's capture and solve do with the request
            ProgressBar().progress(1, 1, "stand-in")
        raise InputError("the stand-in ends here")

    s = scenarios.SCENARIOS[scenario]
    monkeypatch.setitem(scenarios.SCENARIOS, scenario, scenarios.Scenario(s.name, s.description, stand_in))
    for quiet in ([], ["--json"], ["--no-progress"]):
        assert main(["demo", "--scenario", scenario, "--out", str(tmp_path / "d"), *quiet]) == 2
        assert (BAR in capsys.readouterr().err) == (not quiet)
    assert asked == [True, False, False]


def test_the_generic_demo_shows_its_stages_and_progress(tmp_path, capsys):
    """The real generic demo (3 grids, the quickest kind) names its stages and posed grids."""
    # exit 1: the truth comparison passes, but a ray table's whole image is not vouched for (no covariance)
    assert main(["demo", "--scenario", "generic-pinhole", "--out", str(tmp_path / "g")]) == 1
    err = capsys.readouterr().err
    assert "stage: generic/linear" in err and "stage: generic/model-selection" in err
    assert "3/3 100 %  ETA" in err and "grids posed" in err
