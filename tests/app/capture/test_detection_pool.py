"""Batch detection in a process pool: the serial path's detections, in order; no pool for a small
batch; a pool that cannot start or breaks leaves the rest to this process; no process left behind;
and ``rigcal calibrate`` on a simulated session gives the same calibration with the pool."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import shutil
import threading
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pytest

import rigcal.app.capture.detection_worker as W
import rigcal.app.capture.detections as D
from rigcal.app.cli import main


@pytest.fixture(scope="module")
def small():
    """The shared small simulated session (8 poses × 2 cameras, 640×400, ChArUco) and its frames."""
    from rigcal.testing.report_sessions import shared_session

    s = shared_session(0.0)
    frames = sorted(Path(s["session"], "frames").glob("*/*.png"))
    assert len(frames) == 16
    return s, frames


def _same(a: list[D.ImageDetection], b: list[D.ImageDetection]) -> bool:
    """Every field of every detection equal, bit for bit, and the sizes."""
    return len(a) == len(b) and all(
        x.size == y.size and all(np.array_equal(getattr(x.detection, f.name), getattr(y.detection, f.name))
                                 for f in dataclasses.fields(x.detection))
        for x, y in zip(a, b))


def _front_then_pool(monkeypatch, chunks: int) -> list:
    """Make the order of the batch's two sides fixed: this process takes ``chunks`` chunks from
    the front, then the pool (once up) takes the rest; returns the list of what take_front gave."""
    front: list = []
    taken, handed = threading.Event(), threading.Event()
    real_front, real_hand = D._SharedBatch.take_front, D._SharedBatch.hand_to_pool

    def take_front(batch):
        if len(front) == chunks:
            taken.set()
            assert handed.wait(60), "the pool was not handed its chunks"
        k = real_front(batch)
        front.append(k)
        return k

    def hand_to_pool(batch, pool, method):
        assert taken.wait(60), "this process did not take its chunks"
        real_hand(batch, pool, method)
        handed.set()

    monkeypatch.setattr(D._SharedBatch, "take_front", take_front)
    monkeypatch.setattr(D._SharedBatch, "hand_to_pool", hand_to_pool)
    return front


def test_pool_gives_the_serial_detections_in_order_and_leaves_no_process(small, monkeypatch):
    """This process detects from the front until the pool is up (held here until it has done two
    chunks), the workers the rest; the detections are the serial ones, delivered in order."""
    s, frames = small
    frames = frames * 4  # 64 images: 16 chunks, more than the pool's queue holds
    target = s["world"].target
    serial = D.detect_images(target, frames, workers=1)
    assert all(len(r.detection) > 20 for r in serial)

    started, children = [], set()
    real_start = D._start_pool

    def start(target, workers):
        pool = real_start(target, workers)
        started.append(workers)
        return pool

    front = _front_then_pool(monkeypatch, 2)
    monkeypatch.setattr(D, "_start_pool", start)
    seen: list[int] = []

    def on_done(i, r):
        seen.append(i)
        children.update(p.pid for p in multiprocessing.active_children())

    D.DETECTION_COUNTER.reset()
    pooled = D.detect_images(target, frames, workers=2, min_serial_s=0.0, on_done=on_done)
    assert started == [2] and len(children) == 2  # the pool ran, with two workers
    assert front[:3] == [0, 1, None]  # this process took the first two chunks, the pool the rest
    assert _same(serial, pooled) and seen == list(range(len(frames)))
    assert D.DETECTION_COUNTER.count == len(frames)
    # once the pool is up this process detects no more beside its workers (three detectors on two
    # cores would contend): the pool did all but the probe and the two front chunks, give or take
    # one chunk taken back should a worker stall on a loaded machine
    pool_share = len(frames) - D._SERIAL_PROBE - 2 * D.POOL_CHUNK
    assert pool_share - D.POOL_CHUNK <= D.DETECTION_COUNTER.pooled <= pool_share
    assert multiprocessing.active_children() == []
    for pid in children:  # joined, not only told to stop
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_a_small_batch_is_detected_without_a_pool(small, monkeypatch):
    s, frames = small

    def no_pool(*a):
        raise AssertionError("a pool was started for 16 small frames")

    monkeypatch.setattr(D, "_start_pool", no_pool)
    assert len(D.detect_images(s["world"].target, frames, workers=2)) == len(frames)


class _FakePool:
    """A stand-in for the process pool: ``shut`` says whether it was shut down."""

    shut = False

    def shutdown(self, wait, cancel_futures):
        self.shut = True


class _BreakingPool(_FakePool):
    """A pool whose workers die after ``good`` chunks (its futures done at once, in this process)."""

    def __init__(self, good: int) -> None:
        self.good, self.chunks = good, 0

    def submit(self, fn, *args):
        from concurrent.futures import Future

        f = Future()
        if fn is W.detect_files:
            self.chunks += 1
            if self.chunks > self.good:
                f.set_exception(BrokenProcessPool("a worker died"))
                return f
        f.set_result(fn(*args))
        return f


def test_a_broken_or_unstartable_pool_leaves_the_rest_to_this_process(small, monkeypatch):
    s, frames = small
    target = s["world"].target
    serial = D.detect_images(target, frames[:6], workers=1)
    pool = _BreakingPool(good=2)
    monkeypatch.setattr(W, "_TARGET", target)
    monkeypatch.setattr(D, "_start_pool", lambda t, w: pool)
    assert _same(serial, D.detect_images(target, frames[:6], workers=2, min_serial_s=0.0)) and pool.shut

    def cannot(t, w):
        raise OSError("no more processes")

    monkeypatch.setattr(D, "_start_pool", cannot)
    assert _same(serial, D.detect_images(target, frames[:6], workers=2, min_serial_s=0.0))


def test_calibrate_on_a_simulated_session_with_the_pool(small, tmp_path, capsys, monkeypatch):
    """The user's path: ``rigcal calibrate SESSION`` detects the frames (no stored corners) on both
    cores, stores exactly the corners the serial detection found, and solves with all of them."""
    s, _ = small
    dst = tmp_path / "session"
    shutil.copytree(s["session"], dst, ignore=shutil.ignore_patterns("detections", "results"))
    monkeypatch.setattr(D, "POOL_MIN_SERIAL_S", 0.0)
    monkeypatch.setattr(D, "usable_cores", lambda: 2)
    started = []
    real_start = D._start_pool
    monkeypatch.setattr(D, "_start_pool", lambda t, w: started.append(w) or real_start(t, w))
    # exit 1 when the verdict fails (8 poses): the solve and the stored corners are there either way
    assert main(["calibrate", str(dst), "--json", "--model", "pinhole"]) in (0, 1)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert started == [2]
    serial = s["detections"]  # detect_views on the same frames in this process
    n = 0
    for pose in range(8):
        stored = D.load_detections(D.Session.open(dst), pose)
        for cam in ("cam0", "cam1"):
            a, b = stored[cam], serial[cam][str(pose)]
            assert np.array_equal(a.ids, b.ids) and np.array_equal(a.q, b.q)
            n += len(a)
    assert out["points"] + out["outliers"] == n


def test_the_fork_server_starts_before_the_first_detection(small, monkeypatch):
    """A batch that could outlast the serial limit starts the pool's fork server at once (it imports
    while this process detects the first images); a small one does not start it."""
    s, frames = small
    events: list[str] = []
    real_detect = D._detect_file
    monkeypatch.setattr(D, "_start_fork_server", lambda ctx: events.append("fork server"))
    monkeypatch.setattr(D, "_detect_file", lambda *a: events.append("detect") or real_detect(*a))
    monkeypatch.setattr(D, "_detect_beside_pool", lambda *a: None)  # the rest in this process
    D.detect_images(s["world"].target, frames * 2, workers=2)  # 32 images: 3.2 s at 0.1 s each
    assert events[:2] == ["fork server", "detect"] and events.count("fork server") == 1
    events.clear()
    D.detect_images(s["world"].target, frames, workers=2)  # 16 images: 1.6 s at most
    assert events == ["detect"] * len(frames)


class _IdlePool(_FakePool):
    """A pool whose workers never start a chunk: every one stays pending (cancellable)."""

    def __init__(self) -> None:
        self.futures = []

    def submit(self, fn, *args):
        from concurrent.futures import Future

        f = Future()
        if fn is W.ready:
            f.set_result(0)
        self.futures.append(f)
        return f


def test_this_process_takes_back_the_chunks_no_worker_started(small, monkeypatch):
    s, frames = small
    target = s["world"].target
    serial = D.detect_images(target, frames, workers=1)
    pool = _IdlePool()
    monkeypatch.setattr(D, "_start_pool", lambda t, w: pool)
    front = _front_then_pool(monkeypatch, 1)
    D.DETECTION_COUNTER.reset()
    assert _same(serial, D.detect_images(target, frames, workers=2, min_serial_s=0.0)) and pool.shut
    handed = pool.futures[1:]  # after the readiness task: 14 images, 4 chunks, the first this process's
    assert front == [0, None] and len(handed) == 3 and all(f.cancelled() for f in handed)  # all taken back
    assert D.DETECTION_COUNTER.count == len(frames) and D.DETECTION_COUNTER.pooled == 0


_EXIT_SCRIPT = """
import json, multiprocessing, sys
from pathlib import Path
from multiprocessing import forkserver, resource_tracker
import rigcal.app.capture.detections as D
from rigcal.calib.targets import load_target
if __name__ == "__main__":
    frames = [Path(p) for p in json.loads(sys.argv[1])]
    D._SharedBatch.take_front = lambda batch: None  # the pool's chunks from the start: its workers run
    kids = set()
    D.detect_images(load_target(json.loads(sys.argv[2])), frames, workers=2, min_serial_s=0.0,
                    on_done=lambda i, r: kids.update(p.pid for p in multiprocessing.active_children()))
    print(json.dumps({"server": forkserver._forkserver._forkserver_pid, "workers": sorted(kids),
                      "tracker": resource_tracker._resource_tracker._pid, "pooled": D.DETECTION_COUNTER.pooled}))
"""


def test_no_process_outlives_the_program(small, tmp_path):
    """The fork server stays for the program's next batches, and ends with it, as do the workers
    and the standard library's resource tracker, where the pool started one."""
    import subprocess
    import sys
    import time

    s, frames = small
    script = tmp_path / "batch.py"
    script.write_text(_EXIT_SCRIPT)
    spec = json.dumps(s["world"].target.to_dict())
    done = subprocess.run([sys.executable, str(script), json.dumps([str(p) for p in frames * 4]), spec],
                          capture_output=True, text=True, timeout=120, check=True)
    pids = json.loads(done.stdout.strip().splitlines()[-1])
    assert pids["server"] and len(pids["workers"]) == 2 and pids["pooled"] >= 3 * D.POOL_CHUNK
    deadline = time.monotonic() + 10
    alive = [pids["server"], *pids["workers"], *([pids["tracker"]] if pids["tracker"] else [])]
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if _alive(p)]
        time.sleep(0.05)
    assert alive == []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return not Path(f"/proc/{pid}/stat").read_text().split(") ")[-1].startswith("Z")


def test_a_daemonic_process_detects_alone(small, monkeypatch):
    """A daemonic process (the desktop program's device host is one) may not start processes: its
    batch is detected in it, no fork server started."""
    s, frames = small

    def no(*a):
        raise AssertionError("a daemonic process started a pool or a fork server")

    monkeypatch.setattr(D, "_start_fork_server", no)
    monkeypatch.setattr(D, "_start_pool", no)
    monkeypatch.setattr(multiprocessing.current_process(), "_config",
                        {**multiprocessing.current_process()._config, "daemon": True})
    D.DETECTION_COUNTER.reset()
    assert len(D.detect_images(s["world"].target, frames * 2, workers=2, min_serial_s=0.0)) == 32
    assert D.DETECTION_COUNTER.count == 32 and D.DETECTION_COUNTER.pooled == 0
