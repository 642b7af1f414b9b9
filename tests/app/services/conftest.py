"""Sessions for the service tests: the small rendered turntable session of
``rigcal.testing.report_sessions``, copied and rewritten by ``rigcal.testing.session_variants``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from rigcal.testing.session_variants import session_variant


@pytest.fixture(scope="session")
def small_session() -> dict[str, Any]:
    """The shared small session (8 poses, calibrated), read only."""
    from rigcal.testing.report_sessions import shared_session

    return shared_session(0.0)


@pytest.fixture
def variant(small_session, tmp_path) -> Callable[..., Path]:
    """``variant(name, **changes)``: a rewritten copy of the small session (see session_variant)."""
    return lambda name, **kw: session_variant(small_session["session"], tmp_path / name, **kw)
