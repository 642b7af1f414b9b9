"""The rerun recording of a capture session: one ``recording.rrd`` per session, however often the
session is resumed.

A resume writes a new file that starts with every chunk of the existing recording (read back with
rerun's ``RrdReader``), then the resumed part, and puts it in place of the old one when it closes,
atomically: a resume that dies leaves the old recording whole and a ``.tmp-`` file that the next
resume removes. (Appending to the file is not possible: rerun 0.41 ends an ``.rrd`` with a footer
and a checksum, and two files concatenated do not read back.) A recording a crash left torn,
which rerun cannot read, is kept beside it as ``recording-torn-<time>.rrd`` — the viewer may still
show its beginning — and a new one starts.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

from rigcal.app.capture.session import Session, fsync_dir
from rigcal.app.output.recording import Recording

TORN_NAME = "recording-torn-{time}.rrd"


def open_session_recording(session: Session) -> Any:
    """The Recording to write a run of ``session`` into (closing it completes the file)."""
    path = session.recording_path
    if not path.exists():
        return Recording(path)
    try:
        from rerun.chunk import RrdReader

        with warnings.catch_warnings():  # a file without its footer (a crash) is read by a scan
            warnings.simplefilter("ignore")
            chunks = RrdReader(str(path)).stream()
    except Exception:  # rerun raises RuntimeError for a torn or foreign file
        path.rename(path.with_name(TORN_NAME.format(time=time.strftime("%Y%m%d-%H%M%S"))))
        return Recording(path)
    return ContinuedRecording(path, chunks)


class ContinuedRecording:
    """A Recording written beside ``final`` under a ``.tmp-`` name that holds ``chunks`` first
    and replaces ``final`` when it closes; every other attribute is the inner Recording's."""

    def __init__(self, final: Path, chunks: Any) -> None:
        self.final = Path(final)
        self.inner = Recording(self.final.with_name(f".tmp-{self.final.name}"))
        self.inner.rec.send_chunks(chunks)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def close(self) -> None:
        self.inner.close()
        if self.inner.path.exists():
            self.inner.path.replace(self.final)
            fsync_dir(self.final.parent)
