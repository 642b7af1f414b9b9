"""``rigcal capture --resume``: the stage's reference is checked, damaged poses are captured
again, the session keeps one recording; ``--unlock`` reaches the GRBL driver only."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from rigcal.app.capture.session import Session
from rigcal.app.capture.stage_reference import StageReferenceError
from rigcal.app.cli import capture
from rigcal.app.services import capture as capture_service
from rigcal.drivers import specs
from rigcal.testing import capture_fakes
from rigcal.testing.capture_fakes import FakeStage  # noqa: E402

PLAN = """\
schema_version: 1
camera: fake:noise
stage: {device: 'fake-bench:', axes: {A: {unit: deg, min: -1000, max: 1000}}}
poses:
  - sweep: {A: [0, 50, 10]}
"""


@pytest.fixture(autouse=True)
def fake_devices(monkeypatch):
    monkeypatch.setitem(specs.CAMERA_KINDS, "fake", "rigcal.testing.capture_fakes:open_noise_camera")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake", "rigcal.testing.capture_fakes:open_fast_stage")
    monkeypatch.setitem(specs.STAGE_KINDS, "fake-bench", "rigcal.testing.capture_fakes:open_bench_stage")
    capture_fakes.BENCH[0] = FakeStage({"A": ("deg", -1000, 1000)})
    capture_fakes.OPENED_WITH.clear()


def _run(*argv: str) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    capture.add_arguments(p)
    return capture.run(p.parse_args(list(argv)))


def _last_json(capsys) -> dict:
    """The summary the last ``--json`` run printed (earlier runs printed text before it)."""
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _keep_first(session: Path, n: int) -> None:
    """Leave the first ``n`` pose lines of poses.jsonl, as a capture stopped after ``n`` poses."""
    f = session / "poses.jsonl"
    f.write_text("".join(f.read_text().splitlines(keepends=True)[:n]))


def _captured(tmp_path, plan: str = PLAN, keep: int = 3) -> Path:
    f = tmp_path / "plan.yaml"
    f.write_text(plan)
    out = tmp_path / "s"
    assert _run("--plan", str(f), "--out", str(out), "--no-progress") == 0
    _keep_first(out, keep)
    return out


# ---- the stage's reference -------------------------------------------------------------------
def test_session_stores_the_reference_the_stage_was_left_at(tmp_path):
    out = _captured(tmp_path, keep=6)
    meta = Session.open(out).meta
    assert meta["stage_reference"] == {"controller": "fake-stage 1.0", "homed": False,
                                       "machine_position": {"A": 50.0}, "work_offset": {"A": 0.0}}
    assert meta["stage_target"] is None  # no move in flight


def test_resume_after_a_power_cycle_is_refused_naming_the_difference(tmp_path, capsys):
    out = _captured(tmp_path)
    bench = capture_fakes.BENCH[0]
    assert bench.position() == {"A": 50.0}
    bench.power_cycle()  # the stage stands at 50 deg and now calls that 0
    moves_before = len(bench.moves)
    with pytest.raises(StageReferenceError) as e:
        _run("--resume", str(out), "--no-progress")
    msg = str(e.value)
    assert "machine position of A was 50, is now 0" in msg
    assert f"rigcal capture --resume {out} --home" in msg and "\n" not in msg
    assert e.value.exit_status == 2
    assert len(bench.moves) == moves_before  # nothing moved
    assert len(Session.open(out).records()) == 3
    assert Session.open(out).meta["stage_reference"]["machine_position"] == {"A": 50.0}  # kept for the next try


def test_resume_with_home_re_references_and_keeps_the_poses_captured_before(tmp_path, capsys):
    out = _captured(tmp_path)
    bench = capture_fakes.BENCH[0]
    bench.power_cycle()
    assert _run("--resume", str(out), "--home", "--json", "--no-progress") == 0
    summary = _last_json(capsys)
    assert summary["state"] == "done" and summary["captured"] == 3 and summary["skipped"] == 3
    assert bench.homes == 1
    assert summary["notes"] == ["fake-bench: re-homed after machine position of A was 50, is now 0: "
                                "machine origin restored by its homing switches"]
    recs = Session.open(out).records()
    assert [r.commanded["A"] for r in recs] == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
    meta = Session.open(out).meta
    assert meta["stage_reference"]["homed"] is True and meta["stage_reference"]["machine_position"] == {"A": 50.0}


def test_a_stage_that_cannot_home_is_re_referenced_with_a_plain_warning(tmp_path, capsys):
    out = _captured(tmp_path)
    bench = capture_fakes.BENCH[0]
    bench.power_cycle()
    bench.home = lambda: bench.move_to(A=0.0)  # zero mode: moves to 0, references nothing
    assert _run("--resume", str(out), "--home", "--no-progress") == 0
    text = capsys.readouterr().out
    assert "note: fake-bench: re-referenced after machine position of A was 50, is now 0, but it has " \
           "no homing switches: its origin is where the stage stood when the controller started" in text


def test_resume_accepts_the_stage_where_the_move_in_flight_was_going(tmp_path, capsys):
    # killed during the move to 30: the controller finished the move on its own
    out = _captured(tmp_path)
    s = Session.open(out)
    s.update_meta(stage_reference={**s.meta["stage_reference"], "machine_position": {"A": 20.0}},
                  stage_target={"A": 30.0})
    capture_fakes.BENCH[0].pos = {"A": 30.0}
    assert _run("--resume", str(out), "--json", "--no-progress") == 0
    assert _last_json(capsys)["captured"] == 3
    # anywhere else is refused, naming both
    s = Session.open(out)
    _keep_first(out, 3)
    s.update_meta(stage_reference={**s.meta["stage_reference"], "machine_position": {"A": 20.0}},
                  stage_target={"A": 30.0})
    capture_fakes.BENCH[0].pos = {"A": 25.0}
    with pytest.raises(StageReferenceError, match="machine position of A was 20, is now 25"):
        _run("--resume", str(out), "--no-progress")


def test_a_homed_stage_may_have_moved_between_capture_and_resume(tmp_path, capsys):
    out = _captured(tmp_path)
    bench = capture_fakes.BENCH[0]
    bench.homed = True  # referenced by its switches before the first capture ...
    s = Session.open(out)
    s.update_meta(stage_reference={**s.meta["stage_reference"], "homed": True})
    bench.pos = {"A": -120.0}  # ... and jogged since: the origin is the same
    assert _run("--resume", str(out), "--no-progress") == 0
    bench.homed = False  # not homed any more: a reset or a power cycle
    _keep_first(out, 3)
    with pytest.raises(StageReferenceError, match="was homed and is not any more"):
        _run("--resume", str(out), "--no-progress")


def test_another_controller_is_named(tmp_path):
    out = _captured(tmp_path)
    capture_fakes.BENCH[0].controller = "fake-stage 2.0"
    with pytest.raises(StageReferenceError, match="controller 'fake-stage 1.0' is now 'fake-stage 2.0'"):
        _run("--resume", str(out), "--no-progress")


def test_sim_turntable_power_cycle_between_capture_and_resume(tmp_path, capsys):
    from rigcal.drivers.sim.devices import current_world, set_world

    set_world(None)
    plan = tmp_path / "plan.yaml"
    plan.write_text("schema_version: 1\ncamera: fake:noise\nstage: 'sim:turntable?time_scale=0'\n"
                    "poses:\n  - sweep: {A: [0, 40, 20]}\n")
    out = tmp_path / "s"
    assert _run("--plan", str(plan), "--out", str(out), "--no-progress") == 0
    _keep_first(out, 1)
    stage = current_world().stage
    assert stage.position() == {"A": 40.0}
    stage.power_cycle()
    with pytest.raises(StageReferenceError, match="machine position of A was 40, is now 0"):
        _run("--resume", str(out), "--no-progress")
    assert _run("--resume", str(out), "--home", "--json", "--no-progress") == 0
    summary = _last_json(capsys)
    assert summary["captured"] == 2 and summary["state"] == "done"
    assert summary["notes"][0].startswith("sim:turntable?time_scale=0 re-homed after machine position of A was 40")
    assert stage.true_position() == pytest.approx({"A": 40.0})
    set_world(None)


def _grbl(tmp_path, **emu_options):
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    # a board whose port opening does not pulse its reset line: only power_cycle() loses the position
    emu = GrblEmulator(speedup=20.0, boot_s=0.2, reset_on_open=False, **emu_options)
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    spec = f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
    plan = tmp_path / "plan.yaml"
    plan.write_text(f"schema_version: 1\ncamera: fake:noise\nstage: {{device: '{spec}', axes: "
                    "{A: {unit: deg, min: -90, max: 90}}}\nposes:\n  - sweep: {A: [0, 60, 30]}\n")
    return emu, srv, spec, plan


def test_grbl_power_cycle_between_capture_and_resume(tmp_path, capsys):
    emu, srv, spec, plan = _grbl(tmp_path)
    try:
        out = tmp_path / "s"
        assert _run("--plan", str(plan), "--out", str(out), "--no-progress") == 0
        _keep_first(out, 1)
        assert float(emu.mpos[0]) == pytest.approx(60.0)
        emu.power_cycle()  # the table stands at 60 deg; GRBL boots with MPos 0 there
        n = len(emu.lines)
        with pytest.raises(StageReferenceError) as e:
            _run("--resume", str(out), "--no-progress")
        assert "machine position of A was 60, is now 0" in str(e.value)
        assert not [line for line in emu.lines[n:] if line.startswith("G")]  # nothing moved
        assert _run("--resume", str(out), "--home", "--json", "--no-progress") == 0
        summary = _last_json(capsys)
        assert summary["state"] == "done" and summary["captured"] == 2 and summary["skipped"] == 1
        # $22=0: no switches; the resume goes on from the new zero and says what that means
        assert "$H" not in emu.lines
        assert "but it has no homing switches" in summary["notes"][0]
        assert float(emu.mpos[0]) == pytest.approx(60.0, abs=0.002)
    finally:
        srv.stop()


def test_grbl_work_offset_changed_between_capture_and_resume(tmp_path):
    emu, srv, spec, plan = _grbl(tmp_path)
    try:
        out = tmp_path / "s"
        assert _run("--plan", str(plan), "--out", str(out), "--no-progress") == 0
        _keep_first(out, 1)
        assert emu.execute("G10 L20 P1 X20") == "ok"  # the current position (60) is now work X20
        with pytest.raises(StageReferenceError, match="work offset of A was 0, is now 40"):
            _run("--resume", str(out), "--no-progress")
    finally:
        srv.stop()


def test_grbl_with_homing_switches_re_homes_to_the_same_origin(tmp_path, capsys):
    emu, srv, spec, plan = _grbl(tmp_path, homing=True)
    try:
        out = tmp_path / "s"
        assert _run("--plan", str(plan), "--out", str(out), "--home", "--no-progress") == 0
        _keep_first(out, 1)
        emu.power_cycle()
        with pytest.raises(StageReferenceError, match="was homed and is not any more"):
            _run("--resume", str(out), "--no-progress")
        assert _run("--resume", str(out), "--home", "--json", "--no-progress") == 0
        summary = _last_json(capsys)
        assert summary["captured"] == 2 and emu.lines.count("$H") == 2
        assert "re-homed after the stage was homed and is not any more" in summary["notes"][0]
        assert summary["notes"][0].endswith("machine origin restored by its homing switches")
    finally:
        srv.stop()


def test_zaber_stall_between_capture_and_resume(tmp_path, capsys):
    from rigcal.drivers.sim.pty_server import PtyServer
    from rigcal.drivers.sim.zaber_emulator import ZaberEmulator

    emu = ZaberEmulator(speedup=50.0, homed=False, limit_min=-1_536_000, limit_max=1_536_000)
    srv = PtyServer(emu, link=tmp_path / "ttyzaber").start()
    try:
        spec = f"zaber:{srv.path}?timeout_s=0.3&poll_interval_s=0.005"
        plan = tmp_path / "plan.yaml"
        plan.write_text(f"schema_version: 1\ncamera: fake:noise\nstage: {{device: '{spec}', axes: "
                        "{A: {unit: deg, min: -90, max: 90}}}\nposes:\n  - sweep: {A: [0, 60, 30]}\n")
        out = tmp_path / "s"
        assert _run("--plan", str(plan), "--out", str(out), "--home", "--no-progress") == 0
        _keep_first(out, 1)
        emu.stall(1, 1)  # FS: the position is not trusted until the axis is homed
        with pytest.raises(StageReferenceError, match="the stage was homed and is not any more"):
            _run("--resume", str(out), "--no-progress")
        assert _run("--resume", str(out), "--home", "--json", "--no-progress") == 0
        summary = _last_json(capsys)
        assert summary["state"] == "done" and summary["captured"] == 2
        assert summary["notes"][0].endswith("machine origin restored by its homing switches")
        assert "FS" not in emu.axes[(1, 1)].flags
        assert emu.axes[(1, 1)].pos * 0.000234375 == pytest.approx(60.0, abs=0.0002)
    finally:
        srv.stop()


def test_grbl_hard_limit_alarm_then_resume_with_unlock(tmp_path, monkeypatch):
    from rigcal.drivers.grbl import GrblAlarmError

    emu, srv, spec, plan = _grbl(tmp_path)

    class AlarmAfterPoseZero:  # the recording: the limit switch trips during the move after pose 0
        def capture_pose(self, index, *rest):
            if index == 0:
                emu.inject_alarm(1, 0.5)

        def coverage(self, index, report): ...
        def engine_state(self, state): ...
        def close(self): ...

    try:
        out = tmp_path / "s"
        monkeypatch.setattr(capture_service, "open_recorder", lambda session: AlarmAfterPoseZero())
        with pytest.raises(GrblAlarmError) as e:
            _run("--plan", str(plan), "--out", str(out), "--no-progress")
        assert "ALARM:1 (Hard limit)" in str(e.value) and "rigcal capture --resume SESSION --unlock" in str(e.value)
        assert [r.index for r in Session.open(out).records()] == [0]
        monkeypatch.setattr(capture_service, "open_recorder", lambda session: None)
        with pytest.raises(GrblAlarmError, match="--unlock"):  # still locked: the operator must say so
            _run("--resume", str(out), "--no-progress")
        assert "$X" not in emu.lines
        assert _run("--resume", str(out), "--unlock", "--no-progress") == 0
        assert emu.lines.count("$X") == 1 and len(Session.open(out).records()) == 3
    finally:
        srv.stop()


# ---- damaged poses are captured again ---------------------------------------------------------
def test_resume_recaptures_missing_truncated_and_empty_frames(tmp_path, capsys):
    from rigcal.app.cli import main

    out = _captured(tmp_path, plan=PLAN.replace("'fake-bench:'", "fake:fast"), keep=6)
    frames = {r.index: r.frames for r in Session.open(out).records()}
    frames[1]["cam0"].unlink()  # deleted
    data = frames[2]["cam1"].read_bytes()
    frames[2]["cam1"].write_bytes(data[: len(data) // 2])  # truncated
    frames[4]["cam0"].write_bytes(b"")  # emptied
    capsys.readouterr()
    assert main(["capture", "--resume", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "done, 3 poses captured (3 again: frames missing, truncated or empty), 3 already there" in text
    s = Session.open(out)
    assert s.completed_indices() == set(range(6))
    assert main(["capture", "--resume", str(out), "--json", "--no-progress"]) == 0
    again = _last_json(capsys)
    assert again["captured"] == 0 and again["recaptured"] == 0 and again["skipped"] == 6
    import cv2
    import numpy as np

    from rigcal.testing.capture_fakes import noise_image

    for i in (1, 2, 4):  # whole frames of the right pose
        for k, cam in enumerate(("cam0", "cam1")):
            img = cv2.imread(str(s.frame_path(cam, i)), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(img, noise_image(10.0 * i, k)), (i, cam)


# ---- one recording per session ----------------------------------------------------------------
def _stage_rows(path: Path) -> int:
    from rerun.chunk import RrdReader

    return sum(c.num_rows for c in RrdReader(str(path)).stream() if str(c.entity_path) == "/stage/A")


def test_a_resumed_session_keeps_one_recording_with_both_parts(tmp_path):
    out = _captured(tmp_path)
    assert _stage_rows(out / "recording.rrd") == 6
    for _ in range(3):
        assert _run("--resume", str(out), "--no-progress") == 0
        _keep_first(out, 3)
    assert sorted(p.name for p in out.rglob("*.rrd")) == ["recording.rrd"]
    assert not list(out.glob(".tmp-*"))
    assert _stage_rows(out / "recording.rrd") == 6 + 3 * 3  # every pose ever captured, in one file


def test_a_torn_recording_is_kept_aside_and_a_new_one_starts(tmp_path):
    out = _captured(tmp_path)
    data = (out / "recording.rrd").read_bytes()
    (out / "recording.rrd").write_bytes(data[: len(data) // 2])  # the writer died mid-message
    assert _run("--resume", str(out), "--no-progress") == 0
    torn = list(out.glob("recording-torn-*.rrd"))
    assert len(torn) == 1 and torn[0].stat().st_size == len(data) // 2
    assert _stage_rows(out / "recording.rrd") == 3


# ---- --unlock ---------------------------------------------------------------------------------
def test_unlock_is_a_noted_no_op_on_other_stages(tmp_path, capsys):
    out = _captured(tmp_path)
    assert _run("--resume", str(out), "--unlock", "--json", "--no-progress") == 0
    assert "allow_unlock" not in capture_fakes.OPENED_WITH[-1]
    notes = _last_json(capsys)["notes"]
    assert notes == ["--unlock has no effect on fake-bench:: only GRBL controllers lock themselves in alarm"]


def test_unlock_lets_a_locked_grbl_controller_move(tmp_path, capsys):
    from rigcal.drivers.grbl import GrblAlarmError
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    emu = GrblEmulator(speedup=20.0, boot_s=0.2, homing=True)  # $22=1: boots locked until homed
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        spec = f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
        plan = tmp_path / "plan.yaml"
        plan.write_text(PLAN.replace("'fake-bench:'", f"'{spec}'").replace("min: -1000, max: 1000",
                                                                            "min: -90, max: 90"))
        with pytest.raises(GrblAlarmError) as e:
            _run("--plan", str(plan), "--out", str(tmp_path / "locked"), "--no-progress")
        assert "$X" not in emu.lines
        assert "--unlock" in str(e.value) or "home" in str(e.value)
        assert _run("--plan", str(plan), "--out", str(tmp_path / "s"), "--unlock", "--json", "--no-progress") == 0
        assert _last_json(capsys)["captured"] == 6
        assert "$X" in emu.lines and "$H" not in emu.lines
    finally:
        srv.stop()
