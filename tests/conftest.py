"""Test-wide set-up: Qt offscreen before any QApplication, and the shared data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from rigcal.testing.shared_data import SHARED_DATA  # noqa: E402 (after the Qt platform is set)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The public calibration data beside the repo; fails (never skips) when it is missing."""
    if not SHARED_DATA.is_dir():
        pytest.fail(
            f"shared calibration data not found at {SHARED_DATA}; "
            "check out ../shared beside the repo or set RIGCAL_SHARED_DATA"
        )
    return SHARED_DATA
