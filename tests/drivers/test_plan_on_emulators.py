"""A turntable plan runs unchanged on grbl: and zaber: (emulators on ptys) through the run engine;
the session records commanded and reported positions per pose."""

from __future__ import annotations

import json

import pytest

from rigcal.app.capture.engine import run_plan
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.drivers.sim.grbl_emulator import GrblEmulator
from rigcal.drivers.sim.pty_server import PtyServer
from rigcal.drivers.sim.zaber_emulator import ZaberEmulator
from rigcal.drivers.specs import open_camera, open_stage
from rigcal.drivers.v4l2.fake_kernel import FakeKernel, VirtualClock

SPEEDUP = 50.0
POSES = [0.0, 30.0, -45.0, 90.0]


def turntable_plan(stage_spec: str):
    # the plan a sim:turntable run uses, with only the device changed
    return load_plan({"schema_version": 1, "camera": "v4l2-y8i:/dev/video0",
                      "stage": {"device": stage_spec, "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}},
                      "settle_s": 0.01, "poses": [{"A": a} for a in POSES]})


def stereo_camera():
    clock = VirtualClock()
    kernel = FakeKernel(clock=clock, formats={"Y8I": [(32, 24)]})
    return open_camera("v4l2-y8i:/dev/video0", opener=lambda p: kernel, clock=clock)


def run(tmp_path, plan, stage, home):
    session = Session.create(tmp_path / "session", meta={"target": None, "plan": plan.raw, "rig": {},
                                                         "devices": {"camera": plan.camera, "stage": plan.stage}})
    summary = run_plan(plan, stereo_camera(), stage, session, target=None, coverage=False, home=home)
    return summary, session


@pytest.mark.parametrize("kind", ["grbl", "zaber"])
def test_turntable_plan_runs_on_the_emulated_stage(tmp_path, kind):
    if kind == "grbl":
        emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5)
        opts = dict(timeout_s=0.5, boot_timeout_s=0.5, poll_interval_s=0.005)
    else:
        emu = ZaberEmulator(speedup=SPEEDUP, homed=False, limit_min=-1_536_000, limit_max=1_536_000)
        opts = dict(timeout_s=0.3, poll_interval_s=0.005)
    srv = PtyServer(emu, link=tmp_path / f"tty{kind}").start()
    try:
        plan = turntable_plan(f"{kind}:{srv.path}")
        stage = open_stage(plan.stage, **opts)
        assert stage.axes["A"].unit == "deg" and stage.axes["A"].min == -360.0
        summary, session = run(tmp_path, plan, stage, home=(kind == "zaber"))
        assert summary.state == "done" and summary.captured == len(POSES)
        records = session.records()
        assert [r.commanded for r in records] == [{"A": a} for a in POSES]
        tol = 0.002 if kind == "grbl" else 0.000234375 / 2
        for r, a in zip(records, POSES):
            assert r.reported["A"] == pytest.approx(a, abs=tol)
            assert set(r.frames) == {"cam0", "cam1"} and r.skew_s == 0.0
        lines = [json.loads(x) for x in (session.path / "poses.jsonl").read_text().splitlines()]
        assert [ln["commanded"]["A"] for ln in lines] == POSES
        final = emu.mpos[0] if kind == "grbl" else emu.axes[(1, 1)].pos * 0.000234375
        assert final == pytest.approx(POSES[-1], abs=tol)
    finally:
        srv.stop()


def test_a_plan_in_radians_moves_grbl_in_degrees(tmp_path):
    emu = GrblEmulator(speedup=SPEEDUP, boot_s=0.5)
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        poses = [0.0, 0.5, -0.25]
        plan = load_plan({"schema_version": 1, "camera": "v4l2-y8i:/dev/video0", "settle_s": 0.01,
                          "stage": {"device": f"grbl:{srv.path}",
                                    "axes": {"A": {"unit": "rad", "min": -3.2, "max": 3.2}}},
                          "poses": [{"A": a} for a in poses]})
        stage = open_stage(plan.stage, axes=plan.driver_axes, timeout_s=0.5, boot_timeout_s=0.5,
                           poll_interval_s=0.005)
        summary, session = run(tmp_path, plan, stage, home=False)
        assert summary.state == "done" and summary.captured == 3
        sent = [line.split()[4] for line in emu.lines if " G53 G1 " in line]
        assert sent == ["X0.000", "X28.648", "X-14.324"]  # degrees on the wire
        assert [r.reported["A"] for r in session.records()] == pytest.approx(poses, abs=2e-5)
        assert float(emu.mpos[0]) == pytest.approx(-14.324, abs=1e-3)
    finally:
        srv.stop()
