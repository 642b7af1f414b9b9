"""The session store's writers on a failing disk: no temporary frame, no half pose line, no
half-made session; each failure a one-line OutputError naming the file and keeping what was stored."""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest

from rigcal.app.capture.session import PoseRecord, Session
from rigcal.calib.io.atomic import OutputError

_REAL_FSYNC = os.fsync


def _fail_fsync(monkeypatch, text: str, code: int) -> None:
    def fsync(fd: int) -> None:
        if text in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(code, os.strerror(code))
        _REAL_FSYNC(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def _pose(s: Session, i: int) -> PoseRecord:
    img = np.full((12, 16), 10 * i, np.uint8)
    frames = {c: s.write_frame(c, i, img) for c in ("cam0", "cam1")}
    return PoseRecord(i, {"A": 10.0 * i}, {"A": 10.0 * i}, frames, 0.0, {}, 1000.0 + i)


def test_a_pose_line_that_cannot_be_made_durable_is_cut_back(tmp_path, monkeypatch):
    s = Session.create(tmp_path / "s", meta={})
    s.append_record(_pose(s, 0))
    before = (tmp_path / "s" / "poses.jsonl").read_bytes()
    rec = _pose(s, 1)
    _fail_fsync(monkeypatch, "poses.jsonl", errno.ENOSPC)
    with pytest.raises(OutputError) as e:
        s.append_record(rec)
    assert e.value.exit_status == 1
    assert str(e.value).startswith(f"{tmp_path / 's' / 'poses.jsonl'}: no space left on the disk — ")
    assert str(e.value).endswith("the poses stored before are kept; resume with rigcal capture --resume once fixed")
    assert (tmp_path / "s" / "poses.jsonl").read_bytes() == before
    assert [r.index for r in Session.open(tmp_path / "s").records()] == [0]


def test_a_frame_on_a_full_disk_leaves_no_temporary_file(tmp_path, monkeypatch):
    s = Session.create(tmp_path / "s", meta={})
    s.write_frame("cam0", 0, np.zeros((12, 16), np.uint8))
    _fail_fsync(monkeypatch, "000001.png", errno.ENOSPC)
    with pytest.raises(OutputError, match=r"frames/cam0/000001\.png: no space left on the disk"):
        s.write_frame("cam0", 1, np.zeros((12, 16), np.uint8))
    assert sorted(p.name for p in (tmp_path / "s" / "frames" / "cam0").iterdir()) == ["000000.png"]


def test_a_session_that_cannot_be_created_leaves_nothing(tmp_path, monkeypatch):
    _fail_fsync(monkeypatch, "session.yaml", errno.EROFS)
    with pytest.raises(OutputError, match=r"the file system is read-only .*; no session was created"):
        Session.create(tmp_path / "a" / "b", meta={})
    assert list(tmp_path.iterdir()) == []
