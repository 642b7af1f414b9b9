"""The ``turntable-step-error`` scenario end to end at full size (rendered frames): slow."""

from __future__ import annotations

import pytest

from rigcal.app.demos.scenarios import SCENARIOS, DemoRequest


@pytest.mark.slow
def test_step_error_scenario_measures_the_injected_overtravel(tmp_path):
    s = SCENARIOS["turntable-step-error"].run(DemoRequest(out=tmp_path / "s", progress=False))
    t = s["validation"]["turntable"]
    assert t["axis_error_deg"] < 0.1
    assert abs(t["overtravel_deg"]["measured"] - 0.1) < 0.02
    assert s["validation"]["stage_validation"]["failed"] == ["step_deg"]
    assert s["ok"] is True
