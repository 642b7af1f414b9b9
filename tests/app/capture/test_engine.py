"""The sequence engine: messages from plan data, the state machine, and runs on fake devices."""

from __future__ import annotations

import re
import threading

import numpy as np
import pytest

from rigcal.app.capture.engine import (
    MESSAGE_KINDS,
    TRANSITIONS,
    EngineMessageError,
    EngineStateError,
    HardwareExecutor,
    Msg,
    NullExecutor,
    RunEngine,
    State,
    StateMachine,
    plan_messages,
    run_plan,
)
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.drivers.errors import SoftLimitError
from rigcal.testing.capture_fakes import Board, FakeStage, FakeStereo, board_pose, detect_chessboard, project  # noqa: E402


def _plan(poses, **kw):
    d = {"schema_version": 1, "target": "chessboard:9x6:0.03",
         "stage": {"device": "fake", "axes": {"A": {"unit": "deg", "min": -60, "max": 60},
                                              "X": {"unit": "mm", "min": -150, "max": 150}}},
         "poses": poses}
    d.update(kw)
    return load_plan(d)


# ---- plan data alone -------------------------------------------------------------------------
def test_messages_from_plan_data():
    plan = _plan([{"sweep": {"A": [0, 20, 10]}}, {"A": 20, "shots": 2}], settle_s=0.2,
                 camera={"device": "fake", "controls": {"gain": 1}})
    kinds = [(m.kind, m.step, m.args) for m in plan_messages(plan.steps(), controls=plan.camera_controls)]
    assert kinds == [
        ("checkpoint", 0, {}), ("controls", 0, {"gain": 1}), ("move", 0, {"A": 0.0}), ("settle", 0, {"seconds": 0.2}),
        ("capture", 0, {}),
        ("checkpoint", 1, {}), ("move", 1, {"A": 10.0}), ("settle", 1, {"seconds": 0.2}), ("capture", 1, {}),
        ("checkpoint", 2, {}), ("move", 2, {"A": 20.0}), ("settle", 2, {"seconds": 0.2}), ("capture", 2, {}),
        # the same position again: no move, no settle
        ("checkpoint", 3, {}), ("capture", 3, {}),
        ("checkpoint", 4, {}), ("capture", 4, {}),
    ]
    # resuming at step 3 moves there first
    assert [m.kind for m in plan_messages(plan.steps(), start=3)][:4] == ["checkpoint", "move", "settle", "capture"]


def test_transition_table_allows_exactly_the_documented_transitions():
    sm = StateMachine()
    for ev in ("start", "pause", "resume", "abort", "stopped", "reset"):
        sm.fire(ev)
    assert [(a.value, e, b.value) for a, e, b in sm.history] == [
        ("idle", "start", "running"), ("running", "pause", "paused"), ("paused", "resume", "running"),
        ("running", "abort", "stopping"), ("stopping", "stopped", "aborted"), ("aborted", "reset", "idle")]
    events = {e for _, e in TRANSITIONS}
    for state in State:
        for ev in events:
            m = StateMachine()
            m._state = state
            if (state, ev) in TRANSITIONS:
                assert m.fire(ev) is TRANSITIONS[(state, ev)]
            else:
                with pytest.raises(EngineStateError, match=f"cannot {ev} while {state.value}"):
                    m.fire(ev)
    assert len(TRANSITIONS) == 13


def test_pause_is_taken_between_poses_and_resume_continues_from_plan_data():
    plan = _plan([{"sweep": {"A": [0, 40, 10]}}])
    ex = NullExecutor()
    eng = RunEngine(plan_messages(plan.steps()), ex)
    seen = []

    def listener(old, ev, new):
        seen.append((new.value, len(ex.log)))
        if new is State.PAUSED:  # resume from another thread while paused
            threading.Timer(0.05, eng.resume).start()

    eng.machine.listeners.append(listener)
    original = ex.__call__

    def executor(msg, engine):
        original(msg, engine)
        if msg.kind == "capture" and msg.step == 1:
            engine.pause()

    eng.executor = executor
    assert eng.run() is State.DONE
    # paused after step 1's capture (3 messages each: checkpoint, move, capture), before step 2
    assert seen == [("running", 0), ("paused", 6), ("running", 6), ("done", 15)]
    assert [m.step for m in ex.log if m.kind == "capture"] == [0, 1, 2, 3, 4]


def test_abort_from_plan_data_stops_before_the_next_message():
    plan = _plan([{"sweep": {"A": [0, 40, 10]}}])
    ex = NullExecutor()
    eng = RunEngine(plan_messages(plan.steps()), lambda m, e: (ex(m, e), m.kind == "move" and m.step == 2
                                                             and e.abort("test")))
    assert eng.run() is State.ABORTED
    assert [(m.kind, m.step) for m in ex.log][-2:] == [("checkpoint", 2), ("move", 2)]
    assert [s.value for _, _, s in eng.machine.history] == ["running", "stopping", "aborted"]
    with pytest.raises(EngineStateError):
        eng.resume()


def test_error_leaves_engine_failed_with_stage_stopped():
    plan = _plan([{"A": 0}, {"A": 10}])
    stage = FakeStage({"A": ("deg", -60, 60)})

    def boom(msg, engine):
        if msg.step == 1:
            raise RuntimeError("camera unplugged")

    eng = RunEngine(plan_messages(plan.steps()), boom, stage=stage)
    with pytest.raises(RuntimeError):
        eng.run()
    assert eng.state is State.FAILED and stage.stops == 1


def test_unknown_messages_are_refused():
    assert MESSAGE_KINDS == {"checkpoint", "move", "settle", "controls", "capture"}
    with pytest.raises(EngineMessageError, match="unknown engine message 'jump' for step 3"):
        Msg("jump", 3)


def test_the_capture_executor_refuses_a_message_it_does_not_know(tmp_path):
    from types import SimpleNamespace

    from rigcal.app.capture.engine import RunSummary
    from rigcal.app.capture.gates import GateConfig

    stage = FakeStage({"A": ("deg", -60, 60)})
    ex = HardwareExecutor(_plan([{"A": 0}]).steps(), FakeStereo(stage), stage, Session.create(tmp_path / "s", meta={}),
                          target=None, gates=GateConfig(), retries=0,
                          summary=RunSummary("idle", "s", 1, 0))
    eng = RunEngine([], ex, stage=stage)
    with pytest.raises(EngineMessageError, match="does not know message 'home'"):
        ex(SimpleNamespace(kind="home", step=0, args={}), eng)
    assert stage.moves == []


def test_a_failed_emergency_stop_is_logged_as_an_error(caplog):
    stage = FakeStage({"A": ("deg", -60, 60)})
    stage.stop_fails = True
    eng = RunEngine(plan_messages(_plan([{"A": 0}]).steps()), NullExecutor(), stage=stage)
    with caplog.at_level("ERROR", logger="rigcal.app.capture.engine"):
        eng.emergency_stop()  # never raises: it runs in signal handlers and the STOP button
    assert eng.abort_requested and stage.stops == 2  # the stop, then again on abort
    errors = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 2
    first = errors[0].message
    assert "did not accept the stop command (StageError: fake-stage: no answer to the stop command)" in first
    assert "it may still be moving" in first


def test_the_engines_collaborators_are_protocols(tmp_path):
    from rigcal.app.capture.detections import run_detection
    from rigcal.app.capture.engine import (
        CoverageRecorder,
        Detector,
        PoseRecorder,
        ProgressReporter,
        StateRecorder,
    )
    from rigcal.app.output.progress import ProgressBar
    from rigcal.app.output.recording import Recording

    assert all(issubclass(Recording, p) for p in (PoseRecorder, CoverageRecorder, StateRecorder))
    assert isinstance(run_detection, Detector) and isinstance(detect_chessboard, Detector)
    assert isinstance(ProgressBar(), ProgressReporter)

    class OnlyPoses:
        def capture_pose(self, index, frameset, detections, reported, gates): ...

    assert isinstance(OnlyPoses(), PoseRecorder) and not isinstance(OnlyPoses(), StateRecorder)


def test_a_recorder_that_follows_nothing_is_refused_before_the_run(tmp_path):
    stage = FakeStage({"A": ("deg", -60, 60)})
    session = Session.create(tmp_path / "s", meta={})

    class Misspelt:
        def capture_poses(self, *args): ...

    with pytest.raises(TypeError, match="recorder Misspelt implements none of capture_pose, coverage, engine_state"):
        run_plan(_plan([{"A": 0}]), FakeStereo(stage), stage, session, recorder=Misspelt())
    with pytest.raises(TypeError, match="progress int has no progress"):
        run_plan(_plan([{"A": 0}]), FakeStereo(stage), stage, session, progress=3)
    assert stage.moves == [] and session.records() == []


# ---- on fake devices -----------------------------------------------------------------------
@pytest.fixture
def rig():
    stage = FakeStage({"A": ("deg", -60, 60), "X": ("mm", -150, 150)})
    return stage, FakeStereo(stage)


def test_run_plan_captures_every_pose_with_its_frames_and_positions(tmp_path, rig):
    stage, cam = rig
    board = Board()
    plan = _plan([{"sweep": {"A": [-30, 30, 30]}}, {"A": 10, "X": 60}], gates={"motion_check": False})
    session = Session.create(tmp_path / "s", meta={"plan": plan.raw, "target": plan.target})
    progress = []
    calls = []

    class Recorder:
        def capture_pose(self, i, fs, dets, pos, gates):
            calls.append((i, sorted(fs.frames), sorted(dets), pos, gates["ok"]))

    summary = run_plan(plan, cam, stage, session, target=board, detector=detect_chessboard,
                       recorder=Recorder(), progress=lambda d, t, m: progress.append((d, t)))
    assert summary.state == "done" and summary.captured == 4 and summary.rejected == []
    assert progress == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert [c[0] for c in calls] == [0, 1, 2, 3] and calls[0][1] == ["left", "right"]
    assert calls[0][2] == ["cam0", "cam1"] and all(c[4] for c in calls)
    s = Session.open(tmp_path / "s")
    assert s.camera_names == ["cam0", "cam1"]
    recs = s.records()
    assert [r.commanded for r in recs] == [{"A": -30.0}, {"A": 0.0}, {"A": 30.0}, {"A": 10.0, "X": 60.0}]
    assert recs[3].reported == {"A": 10.0, "X": 60.0}
    # the stored frames show the board where the pose puts it: corners within 0.2 px of projection
    import cv2

    for r in recs:
        R, t = board_pose(r.reported, board)
        for i, cam_name in enumerate(("cam0", "cam1")):
            img = cv2.imread(str(r.frames[cam_name]), cv2.IMREAD_UNCHANGED)
            det = detect_chessboard(board, img)
            q_true = project(board, R, t + np.array([-0.1 * i, 0, 0]))
            assert np.max(np.linalg.norm(det.q - q_true, axis=1)) < 0.2
        assert r.gates["cameras"]["cam0"]["corners"] == 54
    assert stage.moves == [{"A": -30.0}, {"A": 0.0}, {"A": 30.0}, {"A": 10.0, "X": 60.0}]


def test_pose_beyond_the_stage_soft_limits_is_refused_before_the_first_move(tmp_path):
    stage = FakeStage({"A": ("deg", -45, 45)})  # tighter than the plan declares
    cam = FakeStereo(stage)
    plan = _plan([{"sweep": {"A": [0, 30, 10]}}, {"A": 50}, {"A": 0}])
    session = Session.create(tmp_path / "s", meta={})
    with pytest.raises(SoftLimitError) as e:
        run_plan(plan, cam, stage, session, target=Board(), detector=detect_chessboard)
    msg = str(e.value)
    assert "step 4: pose 4 A=50" in msg and "poses[1]" in msg and "[-45, 45]" in msg
    assert stage.moves == [] and cam.grabs == 0 and session.records() == []


def test_failing_gates_are_retried_and_reported(tmp_path, rig):
    stage, _ = rig
    cam = FakeStereo(stage, streams=("left",))
    cam.shake_px, cam.shake_grabs = 3.0, 4  # the board swings for 4 grabs after each move
    plan = _plan([{"A": 0}, {"A": 20}], retries=2, gates={"max_motion_px": 0.5})
    session = Session.create(tmp_path / "s", meta={})
    summary = run_plan(plan, cam, stage, session, target=Board(), detector=detect_chessboard)
    recs = session.records()
    # each shot grabs twice (motion check); the board sits 3 px aside on grabs 1 and 3 after a move:
    # attempts 1 (grabs 0, 1) and 2 (grabs 2, 3) see it move, attempt 3 is still: 2 retries per pose
    assert summary.retries == 4 and all(r.ok for r in recs)
    assert [len(a) for a in recs[0].gates["attempts"]] == [1, 1, 0]
    assert re.search(r"cam0: moving, corners shifted (2\.9|3\.0)", recs[0].gates["attempts"][0][0])
    assert recs[0].gates["cameras"]["cam0"]["motion_px"] < 0.05

    # with no retries left a pose is kept but marked, and the summary names it
    cam2 = FakeStereo(stage, streams=("left",), shake_px=3.0, shake_grabs=100)
    s2 = Session.create(tmp_path / "s2", meta={})
    summary2 = run_plan(_plan([{"A": 5}], retries=1), cam2, stage, s2, target=Board(), detector=detect_chessboard)
    assert summary2.state == "done" and summary2.rejected[0]["index"] == 0
    assert s2.records()[0].ok is False and s2.records()[0].frames["cam0"].is_file()


def test_abort_from_another_thread_stops_motion_at_once(tmp_path):
    stage = FakeStage({"A": ("deg", -60, 60)}, move_s=5.0)
    cam = FakeStereo(stage)
    plan = _plan([{"A": 10}, {"A": 20}])
    session = Session.create(tmp_path / "s", meta={})
    engines = []

    def on_engine(e):
        engines.append(e)
        threading.Timer(0.2, e.emergency_stop).start()

    summary = run_plan(plan, cam, stage, session, target=None, on_engine=on_engine, coverage=False)
    # the stopped move raised inside the engine: that is the abort at work, so the run ends aborted
    assert summary.state == "aborted" and "emergency stop" in summary.error and "motion stopped" in summary.error
    # the 5 s move was cut short: the stage never reached its target, nothing else was sent
    assert stage.position() == {"A": 0.0} and stage.moves == [{"A": 10.0}]
    assert stage.stops >= 1 and cam.grabs == 0 and session.records() == []
    assert [s.value for _, _, s in engines[0].machine.history] == ["running", "stopping", "aborted"]


def test_exposure_bracket_sets_the_camera_and_the_dark_shot_fails_its_gate(tmp_path, rig):
    stage, _ = rig
    cam = FakeStereo(stage, streams=("left",))
    plan = _plan([{"A": 0, "exposures": [0.0017, 0.01]}, {"A": 10}], gates={"motion_check": False},
                 camera={"device": "fake", "controls": {"gain": 1.0}})
    session = Session.create(tmp_path / "s", meta={})
    summary = run_plan(plan, cam, stage, session, target=Board(), detector=detect_chessboard)
    # gain once at the start, then each exposure when it changes; the last pose keeps 0.01
    assert cam.controls == [{"gain": 1.0}, {"exposure": 0.0017}, {"exposure": 0.01}]
    recs = session.records()
    assert [r.extra["exposure"] for r in recs] == [0.0017, 0.01, None]
    assert recs[0].ok is False and recs[1].ok and recs[2].ok
    # 0.17 of the nominal exposure: whites at 36 grey levels, below the 40 the gate wants
    assert "cam0: under-exposed, white level 36 < 40" in summary.rejected[0]["failed"]


def test_pause_and_resume_with_devices_commands_the_pose_again(tmp_path, rig):
    stage, _ = rig
    cam = FakeStereo(stage, streams=("left",))
    plan = _plan([{"A": 0, "shots": 2}, {"A": 10}], gates={"motion_check": False})
    session = Session.create(tmp_path / "s", meta={})
    engines, states = [], []

    class Rec:
        def capture_pose(self, i, *a):
            if i == 0:
                engines[0].pause()

        def engine_state(self, state):
            states.append(state)
            if state == "paused":
                stage.pos["A"] = 99.0  # someone turned the platter by hand during the pause
                threading.Timer(0.05, engines[0].resume).start()

    summary = run_plan(plan, cam, stage, session, target=Board(), detector=detect_chessboard, recorder=Rec(),
                       on_engine=engines.append)
    assert summary.state == "done" and states == ["running", "paused", "running", "done"]
    # the second shot at A=0 needs no move of its own, but after the pause A=0 is sent again
    assert stage.moves == [{"A": 0.0}, {"A": 0.0}, {"A": 10.0}]
    assert [r.reported["A"] for r in session.records()] == [0.0, 0.0, 10.0]


def test_skew_comes_from_the_camera_or_from_the_frame_timestamps():
    from rigcal.app.capture.engine import frame_skew_s
    from rigcal.drivers.protocols import Frame, FrameSet

    img = np.zeros((2, 2), np.uint8)
    assert frame_skew_s(FrameSet({"l": Frame(img, 1.0, 0), "r": Frame(img, 1.5, 0)}, skew_s=-0.002)) == 0.002
    assert frame_skew_s(FrameSet({"l": Frame(img, 10.004, 0), "r": Frame(img, 10.001, 0)})) == pytest.approx(0.003)
    assert frame_skew_s(FrameSet({"l": Frame(img, 10.0, 0)})) == 0.0


def test_an_explicit_start_never_records_a_step_twice(tmp_path, rig):
    stage, _ = rig
    cam = FakeStereo(stage, streams=("left",))
    plan = _plan([{"A": 0}, {"A": 10}, {"A": 20}])
    session = Session.create(tmp_path / "s", meta={})
    run_plan(plan, cam, stage, session, target=None, start=0)
    from rigcal.calib.errors import InputError

    with pytest.raises(InputError, match=r"already holds steps \[1, 2\] at or after start 1; .* start at 3"):
        run_plan(plan, cam, stage, session, target=None, start=1)
    assert [r.index for r in session.records()] == [0, 1, 2]
