"""The first hour at the bench, the capture: a plan's files are found beside it, a dry run checks
them, and a start that fails leaves nothing a retry would trip over."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.drivers import specs

BOARD = "type: chessboard\nsquares: [9, 6]\nsquare: 0.03\n"
PLAN = """\
schema_version: 1
target: board.yaml
camera: fake:noise
stage: {device: fake:fast, axes: {A: {unit: deg, min: -1000, max: 1000, speed: 10}}}
settle_s: 0.0
poses:
  - sweep: {A: [0, 20, 10]}
"""


@pytest.fixture(autouse=True)
def fake_devices(monkeypatch):
    monkeypatch.setitem(specs.CAMERA_KINDS, "fake", "rigcal.testing.capture_fakes:open_noise_camera")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake", "rigcal.testing.capture_fakes:open_fast_stage")


@pytest.fixture
def bench(tmp_path, monkeypatch) -> Path:
    """A plan in ``plans/`` naming ``board.yaml``; the working folder is elsewhere."""
    (tmp_path / "plans").mkdir()
    (tmp_path / "plans" / "plan.yaml").write_text(PLAN)
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    return tmp_path


def test_the_target_file_is_looked_for_beside_the_plan_not_in_the_working_folder(bench, capsys):
    (bench / "work" / "board.yaml").write_text(BOARD)  # a board.yaml here must not be taken
    assert main(["capture", "--plan", str(bench / "plans" / "plan.yaml"), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert str(bench / "plans" / "board.yaml") in err and "does not exist" in err


def test_dry_run_refuses_a_plan_whose_target_file_does_not_exist(bench, capsys):
    assert main(["capture", "--plan", str(bench / "plans" / "plan.yaml"), "--dry-run", "--json"]) == 2
    out, err = capsys.readouterr()
    assert json.loads(out)["ok"] is False and "board.yaml does not exist" in err
    (bench / "plans" / "board.yaml").write_text(BOARD)
    assert main(["capture", "--plan", str(bench / "plans" / "plan.yaml"), "--dry-run", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["captures"] == 3


def test_a_capture_that_fails_to_start_leaves_nothing_and_the_retry_runs(bench, capsys):
    plan, out = str(bench / "plans" / "plan.yaml"), bench / "work" / "runs" / "s1"
    assert main(["capture", "--plan", plan, "--out", str(out), "--no-progress"]) == 2
    assert "board.yaml does not exist" in capsys.readouterr().err
    assert not (bench / "work" / "runs").exists()  # not the session, nor the folder made for it
    (bench / "plans" / "board.yaml").write_text(BOARD)
    assert main(["capture", "--plan", plan, "--out", str(out), "--no-progress", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["ok"]
    assert len(Session.open(out).records()) == 3
    assert sorted(p.name for p in out.rglob("*.rrd")) == ["recording.rrd"]
    assert (out / "recording.rrd").stat().st_size > 0


def test_a_start_failing_on_the_devices_leaves_nothing_in_an_empty_folder(bench, monkeypatch, capsys):
    (bench / "plans" / "board.yaml").write_text(BOARD)
    out = bench / "work" / "empty"
    out.mkdir()
    from rigcal.app.capture import engine

    def broken(*a, **k):
        raise engine.InputError("the camera stopped answering; check its cable")

    monkeypatch.setattr("rigcal.app.services.capture.run_plan", broken)
    assert main(["capture", "--plan", str(bench / "plans" / "plan.yaml"), "--out", str(out), "--no-progress"]) == 2
    assert out.is_dir() and list(out.iterdir()) == []  # the folder given stays, empty


def test_resume_of_a_session_left_by_a_failed_start_writes_recording_rrd(bench, capsys):
    """A session an earlier failed start left (session.yaml, an empty recording.rrd, no pose):
    the resume captures into it and its one recording is recording.rrd."""
    (bench / "plans" / "board.yaml").write_text(BOARD)
    plan, out = bench / "plans" / "plan.yaml", bench / "work" / "left"
    from rigcal.app.capture.plan import load_plan

    p = load_plan(plan)
    Session.create(out, meta={"target": p.target, "plan": p.raw,
                              "devices": {"camera": "fake:noise", "stage": "fake:fast"}, "rig": {}})
    (out / "recording.rrd").write_bytes(b"")
    assert main(["capture", "--resume", str(out), "--no-progress", "--json"]) == 0, capsys.readouterr().err
    assert len(Session.open(out).records()) == 3
    rrds = sorted(p.name for p in out.glob("recording*.rrd") if not p.name.startswith("recording-torn"))
    assert rrds == ["recording.rrd"] and (out / "recording.rrd").stat().st_size > 0
