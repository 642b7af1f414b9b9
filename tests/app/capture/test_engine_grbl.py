"""The engine on the GRBL driver over a pty (the emulator): an emergency stop mid-move halts the
axis short of its target, the run ends aborted with nothing half-recorded, and resume finishes on
a board that kept its position; a board that rebooted when the port reopened is refused until the
operator re-homes. A work offset on the controller never moves the stage past a machine limit."""

from __future__ import annotations

import threading
import time

import pytest

from rigcal.app.capture.engine import run_plan
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.drivers.grbl import GrblTimeoutError
from rigcal.drivers.sim.grbl_emulator import GrblEmulator
from rigcal.drivers.sim.pty_server import PtyServer
from rigcal.drivers.specs import open_stage
from rigcal.testing.capture_fakes import NoiseCamera  # noqa: E402

SPEEDUP = 5.0  # 500 deg/min max rate: a 90 deg move takes about 2.2 s of wall time


def test_emergency_stop_mid_move_on_grbl_then_resume(tmp_path):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.2, reset_on_open=False)  # reopening keeps the position
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        plan = load_plan({"schema_version": 1, "poses": [{"A": 0}, {"A": 90}, {"A": 45}],
                          "stage": {"device": f"grbl:{srv.path}",
                                    "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}}})
        opts = dict(timeout_s=0.5, boot_timeout_s=1.0, poll_interval_s=0.005)
        session = Session.create(tmp_path / "s", meta={"plan": plan.raw})
        engines = []

        class StopDuringTheLongMove:
            def capture_pose(self, i, *a):
                if i == 0:  # the 0 -> 90 deg move starts next; stop it a moment after it starts
                    threading.Timer(0.3, engines[0].emergency_stop).start()

        summary = run_plan(plan, NoiseCamera(), open_stage(plan.stage, **opts), session, target=None,
                           recorder=StopDuringTheLongMove(), on_engine=engines.append)
        assert summary.state == "aborted" and "emergency stop" in summary.error
        assert [r.index for r in session.records()] == [0]
        stopped_at = float(emu.mpos[0])
        assert 1.0 < stopped_at < 80.0, stopped_at  # halted on the way, well short of 90

        again = run_plan(plan, NoiseCamera(), open_stage(plan.stage, **opts), Session.open(tmp_path / "s"),
                         target=None)
        assert again.state == "done" and again.start_index == 1 and again.captured == 2
        recs = Session.open(tmp_path / "s").records()
        assert [r.commanded["A"] for r in recs] == [0.0, 90.0, 45.0]
        assert [r.reported["A"] for r in recs] == pytest.approx([0.0, 90.0, 45.0], abs=0.002)
        assert float(emu.mpos[0]) == pytest.approx(45.0, abs=0.002)
    finally:
        srv.stop()


@pytest.mark.parametrize("mask", [0, 1], ids=["WPos reports", "MPos reports"])
def test_a_work_offset_on_the_controller_never_takes_a_pose_past_its_limit(tmp_path, mask):
    # the issue: G10 L20 P1 X-300 (WCO:300), limit ±360, pose {A: 300} went to MPos 600 and the
    # run said "done" with commanded = reported = 300
    emu = GrblEmulator(speedup=50.0, boot_s=0.2, settings={10: mask})
    emu.execute("G10 L20 P1 X-300")
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        plan = load_plan({"schema_version": 1, "poses": [{"A": 300}],
                          "stage": {"device": f"grbl:{srv.path}",
                                    "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}}})
        opts = dict(timeout_s=0.5, boot_timeout_s=1.0, poll_interval_s=0.005)
        stage = open_stage(plan.stage, axes=plan.driver_axes, **opts)
        session = Session.create(tmp_path / "s", meta={"plan": plan.raw})
        summary = run_plan(plan, NoiseCamera(), stage, session, target=None)
        assert summary.state == "done" and summary.captured == 1
        assert float(emu.mpos[0]) == pytest.approx(300.0, abs=0.002)  # machine 300, never 600
        (rec,) = Session.open(tmp_path / "s").records()
        assert rec.commanded == {"A": 300.0} and rec.reported["A"] == pytest.approx(300.0, abs=0.002)
        assert -360.0 <= float(emu.mpos[0]) <= 360.0
    finally:
        srv.stop()


def test_a_controller_falling_silent_mid_move_ends_the_run_within_about_one_timeout(tmp_path):
    # the move times out (1 timeout), the engine's stop and final reference read must not wait
    # a full timeout each again (they did: about 3 timeouts in all)
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.2)
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        plan = load_plan({"schema_version": 1, "poses": [{"A": 0}, {"A": 90}],
                          "stage": {"device": f"grbl:{srv.path}",
                                    "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}}})
        stage = open_stage(plan.stage, axes=plan.driver_axes, timeout_s=1.0, boot_timeout_s=1.0,
                           poll_interval_s=0.005)
        session = Session.create(tmp_path / "s", meta={"plan": plan.raw})
        srv.arm(b"X90.000 F500.000\n?", mute=True)  # silent from the first status request of the move
        with pytest.raises(GrblTimeoutError):
            run_plan(plan, NoiseCamera(), stage, session, target=None)
        t_end = time.monotonic()
        t_move = next(t for t, b in stage.link.log.written if b"X90.000" in b)
        assert (t_end - t_move) / stage.timeout_s <= 1.5
        assert [r.index for r in Session.open(tmp_path / "s").records()] == [0]
    finally:
        srv.stop()
