"""The command line as tests call it: ``rigcal … --json`` through ``main`` in this process.

:func:`run_json` captures what the command prints itself (no pytest fixture), so module-scoped
fixtures can run a command once for several tests; :func:`calibrate_keeping_detections` also
hands back the detections the run made, for tests that calibrate the same frames again.
"""

from __future__ import annotations

import contextlib
import io
import json
from typing import Any

import pytest


def run_json(args: list[str]) -> tuple[int, dict[str, Any]]:
    """``rigcal ARGS --json --no-progress``: the exit status and the printed object."""
    from rigcal.app.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main([*args, "--json", "--no-progress"])
    return rc, json.loads(buf.getvalue().strip().splitlines()[-1])


def calibrate_keeping_detections(args: list[str]) -> tuple[int, dict[str, Any], Any]:
    """``rigcal calibrate ARGS --json``: the exit status, the printed object, and the detections
    the run made (``detect_views``' result: detections by camera and view, image sizes)."""
    import rigcal.app.services.calibrate as service

    seen: dict[str, Any] = {}
    real = service.detect_views

    def keep(*a: Any, **k: Any) -> Any:
        seen["detections"] = real(*a, **k)
        return seen["detections"]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(service, "detect_views", keep)
        rc, s = run_json(["calibrate", *args])
    return rc, s, seen["detections"]
