"""The rerun recording: what each hook writes, read back from the .rrd file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigcal.app.output.recording import Recording, recorded_entities
from rigcal.drivers.protocols import Frame, FrameSet


@dataclass
class Det:
    ids: np.ndarray
    q: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


def test_stage_images_scalars_and_capture_frames(tmp_path):
    path = tmp_path / "r.rrd"
    with Recording(path) as rec:
        rec.stage("stereo/disparity", image=np.linspace(0, 1, 64 * 48).reshape(48, 64), pairs=12)
        rec.stage("bundle/residuals", camera="cam0", view=3, q=np.zeros((4, 2)), residuals=np.ones((4, 2)))
        rec.scalar("bundle/round1/cost", 1.5, 1)
        frames = FrameSet({"left": Frame(np.zeros((48, 64), np.uint8), 0.0, 0),
                           "right": Frame(np.zeros((48, 64), np.uint8), 0.0, 0)})
        rec.capture_pose(0, frames, {"cam0": Det(np.arange(3), np.ones((3, 2)))}, {"A": 10.0}, {"found": True})
    entities = recorded_entities(path)
    for e in ("/solver/stereo/disparity/image", "/residuals/cam0/view_3", "/residuals/cam0/rms",
              "/solver/bundle/round1/cost", "/capture/cam0/image", "/capture/cam1/image",
              "/capture/cam0/image/corners", "/stage/A", "/capture/gates", "/solver/log"):
        assert e in entities, e
    assert "/capture/cam1/image/corners" not in entities  # cam1 found nothing: no empty points logged


def test_a_stage_s_small_vectors_are_written_in_its_log_line(tmp_path):
    from rerun.chunk import RrdReader

    path = tmp_path / "r.rrd"
    with Recording(path) as rec:
        rec.stage("selfcal/plane_at_infinity", A=np.array([0.1, -0.2, 0.3, 1.0]), sv=np.arange(20.0), motions=5)
    lines = [t for ch in RrdReader(str(path)).stream() if str(ch.entity_path) == "/solver/log"
             for row in ch.to_record_batch().column("TextLog:text").to_pylist() for t in row]
    assert lines == ["selfcal/plane_at_infinity: A=[0.1 -0.2 0.3 1], motions=5"]  # the long sv is left out


def test_a_recording_that_cannot_be_created_is_a_recording_error_with_the_reason(tmp_path, monkeypatch):
    import builtins
    import errno

    import pytest

    from rigcal.app.output.recording import RecordingError

    (tmp_path / "file").write_text("x\n")
    with pytest.raises(RecordingError) as e:
        Recording(tmp_path / "file" / "r.rrd")  # rerun's own RuntimeError before
    assert e.value.exit_status == 2
    assert str(e.value) == (f"recording {tmp_path / 'file' / 'r.rrd'}: {tmp_path / 'file'} is a file, not a folder "
                            "— give a path through folders only; no recording was started")
    real_open = builtins.open

    def read_only(path, *a, **k):
        if str(path).endswith("r.rrd"):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(builtins, "open", read_only)
    with pytest.raises(RecordingError) as e:
        Recording(tmp_path / "r.rrd")
    assert e.value.exit_status == 1
    assert str(e.value) == (f"recording {tmp_path / 'r.rrd'}: the file system is read-only — write to a folder on "
                            "a writable disk; no recording was started")
