"""Batch detection in a process pool: the serial path's detections, in order; no pool for a small
batch; a pool that cannot start or breaks leaves the rest to this process; no process left behind;
and ``rigcal calibrate`` on a simulated session gives the same calibration with the pool."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import shutil
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pytest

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


def test_pool_gives_the_serial_detections_in_order_and_leaves_no_process(small, monkeypatch):
    s, frames = small
    target = s["world"].target
    serial = D.detect_images(target, frames, workers=1)
    assert all(len(r.detection) > 20 for r in serial)

    started, children = [], set()
    real_start = D._start_pool

    def start(target, workers):
        pool = real_start(target, workers)
        started.append(workers)
        return pool

    monkeypatch.setattr(D, "_start_pool", start)
    seen: list[int] = []

    def on_done(i, r):
        seen.append(i)
        children.update(p.pid for p in multiprocessing.active_children())

    D.DETECTION_COUNTER.reset()
    pooled = D.detect_images(target, frames, workers=2, min_serial_s=0.0, on_done=on_done)
    assert started == [2] and len(children) == 2  # the pool ran, with two workers
    assert _same(serial, pooled) and seen == list(range(len(frames)))
    assert D.DETECTION_COUNTER.count == len(frames)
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


class _BreakingPool:
    """A pool whose workers die after ``good`` results."""

    def __init__(self, good: int) -> None:
        self.good, self.shut = good, False

    def map(self, fn, paths, methods):
        for k, (p, m) in enumerate(zip(paths, methods)):
            if k == self.good:
                raise BrokenProcessPool("a worker died")
            yield D._detect_file(D._WORKER_TARGET, Path(p), m)

    def shutdown(self, wait, cancel_futures):
        self.shut = True


def test_a_broken_or_unstartable_pool_leaves_the_rest_to_this_process(small, monkeypatch):
    s, frames = small
    target = s["world"].target
    serial = D.detect_images(target, frames[:6], workers=1)
    pool = _BreakingPool(good=2)
    monkeypatch.setattr(D, "_WORKER_TARGET", target)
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
