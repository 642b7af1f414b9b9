"""``rigcal capture``: dry runs, refusals before any move, a full run with --json, resume."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.app.cli import capture
from rigcal.drivers import specs
from rigcal.drivers.errors import SoftLimitError
from rigcal.testing import capture_fakes

PLAN = """\
schema_version: 1
camera: fake:noise
stage: {device: fake:fast, axes: {A: {unit: deg, min: -2000, max: 2000, speed: 10}}}
settle_s: 0.25
poses:
  - sweep: {A: [0, 30, 10]}
  - {A: 5, shots: 2}
"""


@pytest.fixture(autouse=True)
def fake_devices(monkeypatch):
    monkeypatch.setitem(specs.CAMERA_KINDS, "fake", "rigcal.testing.capture_fakes:open_noise_camera")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake", "rigcal.testing.capture_fakes:open_fast_stage")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake-bench", "rigcal.testing.capture_fakes:open_bench_stage")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake-unplugged", "rigcal.testing.capture_fakes:open_unreachable_stage")


def _run(*argv: str) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    capture.add_arguments(p)
    return capture.run(p.parse_args(list(argv)))


def _plan(tmp_path, text=PLAN) -> Path:
    f = tmp_path / "plan.yaml"
    f.write_text(text)
    return f


def test_dry_run_lists_moves_and_estimate(tmp_path, capsys):
    f = _plan(tmp_path)
    assert _run("--plan", str(f), "--dry-run", "--json") == 0
    out = json.loads(capsys.readouterr().out)
    assert out["moves"] == [{"A": 0.0}, {"A": 10.0}, {"A": 20.0}, {"A": 30.0}, {"A": 5.0}]
    # moves 10+10+10+25 deg at 10 deg/s (the first from an unknown start: settle only), 5 settles of
    # 0.25 s, 6 grabs of 0.1 s
    assert out["estimated_s"] == pytest.approx(5.5 + 4 * 0.25 + 0.25 + 0.6)
    assert out["captures"] == 6 and out["limits_checked"] == "fake:fast soft limits"
    # the stage was opened to read its limits (the fake's [-1000, 1000], not the plan's 2000), then closed
    assert out["stage_opened"] and out["ok"] and out["limits"] == {"A": "A [-1000, 1000] deg"}
    stage = capture_fakes._LAST_STAGE[-1]
    assert not stage.opened and stage.moves == []
    assert not any(tmp_path.glob("session-*"))  # nothing was created
    assert _run("--plan", str(f), "--dry-run") == 0
    text = capsys.readouterr().out
    assert "5 moves, 6 captures, estimated 0:07" in text and "  move A=30" in text
    assert "  limits A [-1000, 1000] deg" in text


def test_dry_run_that_cannot_reach_the_stage_says_so_and_fails(tmp_path, capsys):
    f = _plan(tmp_path, PLAN.replace("device: fake:fast", "device: 'fake-unplugged:ttyUSB9'"))
    assert _run("--plan", str(f), "--dry-run", "--json") == 1
    out = json.loads(capsys.readouterr().out)
    assert not out["ok"] and not out["stage_opened"]
    assert out["limits_checked"] == ("plan and spec limits only (fake-unplugged:ttyUSB9 not opened: "
                                     "fake:unplugged: no such port /dev/ttyUSB9)")
    assert _run("--plan", str(f), "--dry-run") == 1
    assert "all poses within the plan and spec limits only" in capsys.readouterr().out


def test_pose_beyond_the_device_limits_is_refused_by_name_before_anything_moves(tmp_path):
    f = _plan(tmp_path, PLAN.replace("{A: 5, shots: 2}", "{A: 1500}"))
    with pytest.raises(SoftLimitError) as e:
        _run("--plan", str(f), "--dry-run")
    assert "step 4: pose 4 A=1500" in str(e.value) and "[-1000, 1000]" in str(e.value)
    assert e.value.exit_status == 2
    out = tmp_path / "s"
    with pytest.raises(SoftLimitError):
        _run("--plan", str(f), "--out", str(out), "--no-progress")
    assert capture_fakes._LAST_STAGE[-1].moves == []
    assert not out.exists()  # a refused start leaves no session behind: the retry starts afresh


def test_capture_then_resume_a_finished_session(tmp_path, capsys):
    f = _plan(tmp_path)
    out = tmp_path / "s"
    assert _run("--plan", str(f), "--out", str(out), "--json") == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert summary["state"] == "done" and summary["captured"] == 6 and summary["ok"]
    assert "ETA" not in cap.err  # no progress bar under --json (tests/app/cli/test_progress.py: without it)
    s = Session.open(out)
    assert [r.commanded for r in s.records()][-2:] == [{"A": 5.0}, {"A": 5.0}]
    assert s.meta["devices"] == {"camera": "fake:noise", "stage": "fake:fast"}
    assert [st.position for st in load_plan(s.meta["plan"]).steps()] == [st.position for st in load_plan(f).steps()]
    assert (out / "recording.rrd").is_file()
    from rigcal.app.output.recording import recorded_entities

    assert {"/capture/cam0/image", "/capture/cam1/image", "/stage/A"} <= recorded_entities(out / "recording.rrd")
    assert _run("--resume", str(out), "--json", "--no-progress") == 0
    again = json.loads(capsys.readouterr().out)
    assert again["captured"] == 0 and again["skipped"] == 6 and again["start_index"] == 6
    # one recording per session, however often it is resumed
    assert sorted(p.name for p in out.glob("*.rrd")) == ["recording.rrd"]


def test_resume_with_another_plan_is_refused(tmp_path):
    f = _plan(tmp_path)
    out = tmp_path / "s"
    assert _run("--plan", str(f), "--out", str(out), "--no-progress") == 0
    g = tmp_path / "other.yaml"
    g.write_text(PLAN.replace("[0, 30, 10]", "[0, 40, 10]"))
    from rigcal.app.capture.plan import PlanError

    with pytest.raises(PlanError, match="differs from the plan stored"):
        _run("--resume", str(out), "--plan", str(g))
    assert _run("--resume", str(out), "--plan", str(f), "--no-progress") == 0  # the same plan is fine
    with pytest.raises(PlanError, match="needs --plan"):
        _run()


def test_capture_on_grbl_hands_the_plans_axes_to_the_driver(tmp_path, capsys):
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    emu = GrblEmulator(speedup=20.0, boot_s=0.2)
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        spec = f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
        # a turntable geared 2:1 on GRBL's Y: 1 deg of the plan is 2 GRBL units on Y
        plan = PLAN.replace("stage: {device: fake:fast, axes: {A: {unit: deg, min: -2000, max: 2000, speed: 10}}}",
                            f"stage: {{device: '{spec}', axes: {{A: {{unit: deg, min: -45, max: 45, "
                            "letter: Y, scale: 2}}}")
        f = _plan(tmp_path, plan)
        assert _run("--plan", str(f), "--dry-run", "--json") == 0
        dry = json.loads(capsys.readouterr().out)
        assert dry["limits_checked"] == f"{spec} soft limits" and dry["stage_opened"]
        assert dry["limits"]["A"].startswith("A [-45, 45] deg")
        out = tmp_path / "s"
        assert _run("--plan", str(f), "--out", str(out), "--json", "--no-progress") == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["state"] == "done" and summary["captured"] == 6
        recs = Session.open(out).records()
        assert [r.reported["A"] for r in recs] == pytest.approx([0, 10, 20, 30, 5, 5], abs=0.002)
        assert float(emu.mpos[1]) == pytest.approx(10.0, abs=0.004) and float(emu.mpos[0]) == 0.0
    finally:
        srv.stop()


def test_dry_run_reads_the_controllers_own_soft_limits(tmp_path, capsys):
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    # soft limits on in the controller ($20=1, homing on): X travels 300 mm below the home switch
    emu = GrblEmulator(speedup=20.0, boot_s=0.2, homing=True, settings={20: 1, 130: 300})
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        spec = f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
        plan = (f"schema_version: 1\ncamera: fake:noise\nstage: {{device: '{spec}', axes: "
                "{A: {unit: deg, min: -360, max: 360}}}\nposes:\n  - {A: -10}\n  - {A: -200}\n")
        f = _plan(tmp_path, plan)
        assert _run("--plan", str(f), "--dry-run") == 0
        text = capsys.readouterr().out
        assert "all poses within the " + spec + " soft limits" in text
        assert "  limits A [-300, 0] deg = plan [-360, 360] deg ∩ controller $20=1 $130=300" in text
        # the plan allows +10, the controller does not: refused before anything moves
        with pytest.raises(SoftLimitError, match=r"A=10 deg is beyond the soft limits \[-300, 0\]"):
            _run("--plan", str(_plan(tmp_path, plan.replace("{A: -10}", "{A: 10}"))), "--dry-run")
        assert not [line for line in emu.lines if line.startswith("G")]  # nothing moved
    finally:
        srv.stop()


def test_capture_refuses_a_pose_beyond_the_controllers_limits_before_the_first_move(tmp_path):
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    emu = GrblEmulator(speedup=20.0, boot_s=0.2, homing=True, settings={20: 1, 130: 300})
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        spec = f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
        # pose 1 is inside the plan's limits but beyond the controller's [-300, 0]
        f = _plan(tmp_path, f"schema_version: 1\ncamera: fake:noise\nstage: {{device: '{spec}', axes: "
                            "{A: {unit: deg, min: -360, max: 360}}}\nposes:\n  - {A: -10}\n  - {A: 10}\n")
        out = tmp_path / "s"
        with pytest.raises(SoftLimitError, match=r"step 1: .*A=10 deg is beyond the soft limits \[-300, 0\]"):
            _run("--plan", str(f), "--out", str(out), "--home", "--no-progress")
        assert not [line for line in emu.lines if line.startswith("G")]  # not even pose 0
        assert "$H" not in emu.lines and not out.exists()  # no session left behind
    finally:
        srv.stop()


def test_a_stop_signal_before_the_engine_runs_stops_the_stage():
    import os
    import signal
    import time

    from rigcal.testing.capture_fakes import FakeStage

    stage = FakeStage({"A": ("deg", -10, 10)})
    observer = capture._terminal_observer(progress=False)
    observer.devices_ready(None, stage)  # the devices are there, the engine not yet
    restore = capture._install_stop_signals(observer)
    try:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)  # e.g. while the stage homes
            time.sleep(1.0)  # the handler runs at once and interrupts this
        assert stage.stops == 1
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
