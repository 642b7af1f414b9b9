"""A plan states the rig's nominal baseline (``nominal_baseline_m``); ``rigcal calibrate`` says
when the result disagrees with it, with the square size the disagreement implies."""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path

import pytest

from rigcal.app.capture.plan import PlanError, parse_plan_text
from rigcal.app.capture.session import Session
from rigcal.app.cli import main
from rigcal.testing.report_sessions import shared_session


def session_stating(tmp_path: Path, nominal_m: float) -> Path:
    """The shared simulated session (true baseline about 100.2 mm) whose plan states ``nominal_m``."""
    out = tmp_path / "session"
    shutil.copytree(shared_session(0.0)["session"], out, ignore=shutil.ignore_patterns("results"))
    s = Session.open(out)
    s.update_meta(plan={**s.meta["plan"], "nominal_baseline_m": nominal_m})
    return out


def calibrate(session: Path, *extra: str) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", str(session), "--method", "stereo", "--model", "pinhole", *extra])
    return rc, buf.getvalue()


def test_a_wrong_nominal_baseline_in_the_plan_is_a_disagreement_with_the_square_size_it_implies(tmp_path):
    session = session_stating(tmp_path, 0.090)
    rc, text = calibrate(session)
    true_m = shared_session(0.0)["world"].truth_dict()["rig"]["baseline_m"]
    assert rc in (0, 1), text
    line = next(x.strip() for x in text.splitlines() if "the plan's nominal_baseline_m" in x)
    ratio = float(line.split("(ratio ")[1].split(")")[0])
    # the estimate is within 0.5 % of the truth, so the ratio to the stated 90 mm is truth / 90 mm
    assert ratio == pytest.approx(true_m / 0.090, rel=5e-3)
    assert line.startswith("warning: baseline ") and "disagrees with the known 90.000 mm" in line
    estimated_mm = float(line.split("warning: baseline ")[1].split(" mm")[0])
    assert f"by {abs(estimated_mm / 90.0 - 1):.1%}" in line
    # a 30 mm square scaled by the nominal over the estimate
    square_mm = float(line.split("the squares measure about ")[1].split(" mm")[0])
    assert square_mm == pytest.approx(30.0 / ratio, abs=0.01)



def test_the_command_line_s_known_baseline_comes_before_the_plan_s_and_the_plan_s_before_the_truth(tmp_path):
    from rigcal.app.services.calibrate import CalibrateOptions, _known_baseline

    session = Session.open(session_stating(tmp_path, 0.100))
    assert _known_baseline(CalibrateOptions(str(session.path), known_baseline_m=0.12), session) == (
        0.12, "--known-baseline")
    assert _known_baseline(CalibrateOptions(str(session.path)), session) == (0.1, "the plan's nominal_baseline_m")
    session.update_meta(plan={k: v for k, v in session.meta["plan"].items() if k != "nominal_baseline_m"})
    assert _known_baseline(CalibrateOptions(str(session.path)), session)[1] == "truth.yaml"


def test_a_plan_s_nominal_baseline_is_a_positive_length():
    base = ("schema_version: 1\ncamera: sim:stereo\nstage: {device: sim:turntable, axes: {A: {unit: deg, min: 0, "
            "max: 90}}}\nposes:\n  - {A: 0}\n")
    assert parse_plan_text(base + "nominal_baseline_m: 0.1\n").raw["nominal_baseline_m"] == 0.1
    with pytest.raises(PlanError, match=r"line 6, field nominal_baseline_m: must be at least 1e-09, found -0.1"):
        parse_plan_text(base + "nominal_baseline_m: -0.1\n")
    with pytest.raises(PlanError, match=r"field nominal_baseline_m: must be a number, found '100 mm'"):
        parse_plan_text(base + "nominal_baseline_m: 100 mm\n")
