"""One ``rigcal demo`` session for the whole test run: what ``make demo`` runs, with fewer poses.

:func:`shared_demo` runs ``rigcal demo --out … --poses 5 --json`` through the command line once
per process (in a fresh temporary folder) and returns the session folder, the exit status and the
printed summary. Tests that write into a session copy it first; the others only read it.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import tempfile
from pathlib import Path
from typing import Any


@functools.cache
def shared_demo(poses: int = 5) -> tuple[Path, int, dict[str, Any]]:
    """(session folder, exit status, ``--json`` summary) of ``rigcal demo --poses POSES``."""
    from rigcal.app.cli import main

    out = Path(tempfile.mkdtemp(prefix="rigcal-demo-test-")) / "demo-session"  # as make demo names it
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["demo", "--out", str(out), "--poses", str(poses), "--json", "--no-progress"])
    return out, status, json.loads(buf.getvalue().strip().splitlines()[-1])
