"""The demo runs the demo tests share: each scenario captured, calibrated and validated once per
test session through ``rigcal.app.cli.main``, as ``make demo`` runs it (the default plan)."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from rigcal.app.cli import main


def run_demo(out: Path, *args: str) -> tuple[int, str]:
    """``rigcal demo --out OUT ARGS…``: (exit status, what it printed)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["demo", "--out", str(out), "--no-progress", *args])
    return status, buf.getvalue()


@pytest.fixture(scope="session")
def stereo_demo_json(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, dict]:
    """``rigcal demo --json`` (turntable-stereo, its whole plan): session, exit status, summary."""
    out = tmp_path_factory.mktemp("demo-json") / "session"
    status, text = run_demo(out, "--json")
    return out, status, json.loads(text.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def stereo_demo_text(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    """``rigcal demo`` as ``make demo`` runs it: session, exit status, printout."""
    out = tmp_path_factory.mktemp("demo-text") / "session"
    status, text = run_demo(out)
    return out, status, text


@pytest.fixture(scope="session")
def turntable_only_demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, dict]:
    """``rigcal demo --scenario turntable-only --json``: session, exit status, summary."""
    out = tmp_path_factory.mktemp("demo-turntable-only") / "session"
    status, text = run_demo(out, "--scenario", "turntable-only", "--json")
    return out, status, json.loads(text.strip().splitlines()[-1])
