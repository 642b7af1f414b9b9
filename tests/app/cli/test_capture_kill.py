"""kill -9 at 20 random moments of a capture: nothing completed is lost, resume finishes the plan;
SIGTERM and SIGHUP stop the stage as Ctrl-C does."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from rigcal.app.capture.session import Session
from rigcal.testing.capture_fakes import noise_image  # noqa: E402

N_STEPS = 300
KILLS = 20
PLAN = f"""\
schema_version: 1
camera: fake:noise
stage: {{device: fake:fast, axes: {{A: {{unit: deg, min: -1000, max: 1000}}}}}}
poses:
  - sweep: {{A: [0, {N_STEPS - 1}, 1]}}
"""


def _start(args: list[str], preexec_fn=None) -> tuple[subprocess.Popen, list[str], threading.Condition]:
    p = subprocess.Popen([sys.executable, "-m", "rigcal.testing.run_capture", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=preexec_fn)
    lines: list[str] = []
    cond = threading.Condition()

    def read() -> None:
        for line in p.stderr:
            with cond:
                lines.append(line)
                cond.notify_all()
        with cond:
            lines.append("")  # end of output
            cond.notify_all()

    threading.Thread(target=read, daemon=True).start()
    return p, lines, cond


def _wait_lines(lines: list[str], cond: threading.Condition, n: int) -> None:
    with cond:
        assert cond.wait_for(lambda: len(lines) >= n or "" in lines, timeout=30), "the capture never started"


def _check_session(path: Path, announced: set[int], before: set[int]) -> set[int]:
    s = Session.open(path)  # every session opens
    recs = s.records()
    idx = [r.index for r in recs]
    assert idx == list(range(len(idx))), "records must be the steps before the one in flight, in order"
    done = set(idx)
    assert announced <= done, f"poses reported done were lost: {sorted(announced - done)[:5]}"
    assert before <= done
    for r in recs[-3:] if before else recs:  # the newest records: whole, right frames
        for i, cam in enumerate(("cam0", "cam1")):
            img = cv2.imread(str(r.frames[cam]), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(img, noise_image(r.commanded["A"], i)), (r.index, cam)
        assert r.commanded == {"A": float(r.index)}
    return done


def test_sigkill_at_random_moments_then_resume(tmp_path):
    rng = np.random.default_rng(20261213)
    plan = tmp_path / "plan.yaml"
    plan.write_text(PLAN)
    out = tmp_path / "session"
    done: set[int] = set()
    killed_running = 0
    t0 = time.monotonic()
    for k in range(KILLS):
        args = ["--plan", str(plan), "--out", str(out)] if k == 0 else ["--resume", str(out)]
        p, lines, cond = _start(args)
        if k % 7 == 3:
            # a moment anywhere from start-up (imports, opening the session, cleaning) to the first poses
            time.sleep(float(rng.uniform(0.05, 0.6)))
        else:
            # after a random number of poses, at a random moment inside the next one; counting poses
            # keeps the test's length independent of how fast the disk syncs
            _wait_lines(lines, cond, int(rng.integers(1, 12)))
            time.sleep(float(rng.uniform(0.0, 0.02)))
        if p.poll() is None:
            killed_running += 1
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        announced = {int(m.group(1)) for line in list(lines) for m in [re.search(r"step (\d+):", line)] if m}
        done = _check_session(out, announced, done)
        assert len(done) < N_STEPS, "the plan finished before all kills; make it longer"
    assert killed_running == KILLS
    # the in-flight pose may have left frames without a record: resume overwrites them
    p, lines, _ = _start(["--resume", str(out), "--json"])
    stdout = p.stdout.read()  # stderr belongs to the reader thread
    p.wait(60)
    assert p.returncode == 0, "".join(lines[-5:])
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["state"] == "done" and summary["captured"] == N_STEPS - len(done)
    assert summary["start_index"] == len(done) and summary["skipped"] == len(done)
    final = _check_session(out, set(), done)
    assert final == set(range(N_STEPS))
    recs = Session.open(out).records()
    assert len(recs) == N_STEPS  # no pose twice
    for r in recs:
        img = cv2.imread(str(r.frames["cam1"]), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(img, noise_image(r.commanded["A"], 1))
    assert not list(out.rglob(".tmp-*"))
    elapsed = time.monotonic() - t0
    print(f"{KILLS} kills, {len(done)} poses before the last resume, {elapsed:.1f} s")


# ---- SIGTERM and SIGHUP hold the stage as Ctrl-C does ------------------------------------------

@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_hold_a_grbl_stage_and_leave_a_resumable_session(tmp_path, sig):
    from rigcal.drivers.sim.grbl_emulator import GrblEmulator
    from rigcal.drivers.sim.pty_server import PtyServer

    # 500 deg/min at 5x: the 0 -> 90 deg move takes about 2.2 s; a board without DTR reset keeps
    # its position for the resume
    emu = GrblEmulator(speedup=5.0, boot_s=0.2, reset_on_open=False)
    srv = PtyServer(emu, link=tmp_path / "ttygrbl").start()
    try:
        spec = f"grbl:{srv.path}?timeout_s=0.5&boot_timeout_s=1&poll_interval_s=0.005"
        plan = tmp_path / "plan.yaml"
        plan.write_text(f"schema_version: 1\ncamera: fake:noise\nstage: {{device: '{spec}', axes: "
                        "{A: {unit: deg, min: -360, max: 360}}}\nposes:\n  - {A: 0}\n  - {A: 90}\n  - {A: 45}\n")
        out = tmp_path / "s"
        p, lines, cond = _start(["--plan", str(plan), "--out", str(out)])
        _wait_lines(lines, cond, 1)  # pose 0 is on disk; the move to 90 starts
        time.sleep(0.5)
        holds_before = emu.realtime.count(ord("!"))
        p.send_signal(sig)
        stdout = p.stdout.read()
        p.wait(20)
        assert p.returncode == 1, "".join(lines[-5:])
        assert "aborted, 1 poses captured" in stdout and f"stopped by {sig.name}" in stdout
        assert f"resume with rigcal capture --resume {out}" in stdout
        assert emu.realtime.count(ord("!")) > holds_before  # the feed hold went out
        stopped_at = float(emu.mpos[0])
        assert 1.0 < stopped_at < 80.0, stopped_at  # held on the way, short of 90
        time.sleep(0.3)
        assert float(emu.mpos[0]) == stopped_at  # and it stays there
        assert [r.index for r in Session.open(out).records()] == [0]
        p, lines, _ = _start(["--resume", str(out), "--json"])
        summary = json.loads(p.stdout.read().strip().splitlines()[-1])
        p.wait(30)
        assert p.returncode == 0, "".join(lines[-5:])
        assert summary["state"] == "done" and summary["captured"] == 2 and summary["start_index"] == 1
        assert [r.commanded["A"] for r in Session.open(out).records()] == [0.0, 90.0, 45.0]
    finally:
        srv.stop()


def test_a_capture_started_under_nohup_outlives_sighup(tmp_path):
    plan = tmp_path / "plan.yaml"
    plan.write_text(PLAN.replace(f"[0, {N_STEPS - 1}, 1]", "[0, 149, 1]"))
    out = tmp_path / "s"

    def nohup() -> None:
        signal.signal(signal.SIGHUP, signal.SIG_IGN)

    p, lines, cond = _start(["--plan", str(plan), "--out", str(out), "--json"], preexec_fn=nohup)
    _wait_lines(lines, cond, 2)
    p.send_signal(signal.SIGHUP)
    summary = json.loads(p.stdout.read().strip().splitlines()[-1])
    p.wait(30)
    assert p.returncode == 0 and summary["state"] == "done" and summary["captured"] == 150
