"""The verdict a person reads off a session: the calibration's own verdict
(``Calibration.verdict``, :mod:`rigcal.calib.verdict`) joined with the stage validation's checks
(:class:`~rigcal.calib.validate.ValidationReport`), as one badge and one line.

The badge is PASS only when the calibration carries a verdict, that verdict passes, and the stage
validation (where the session has one) passes too. A calibration written without a verdict is
never shown as passing: it says ``no verdict: calibrate again``. The report, the desktop program
and the recording show what :func:`session_verdict` returns.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

from rigcal.calib.verdict import NOT_TRUSTWORTHY, TRUSTWORTHY, Verdict, VerdictCheck

#: what a calibration without a stored verdict says (files written before verdicts existed)
NO_VERDICT = "no verdict: calibrate again (this calibration was written without its checks)"

#: what fixes a failed stage-validation check, by the check's name (``calib/validate.py``)
VALIDATION_ACTIONS: dict[str, str] = {
    "step_deg": "check the turntable's steps per degree, backlash and settle time, then capture the sweep again",
    "step_mm": "check the stage's steps per millimetre, backlash and settle time, then capture the sweep again",
    "circle_rms_percent": "fix the board rigidly to the platter and calibrate again with views that fill the image",
    "circle_rms_mm": "fix the board rigidly to the platter and calibrate again with views that fill the image",
    "planarity_mm": "fix the board rigidly to the platter and check the stage's bearing for wobble",
    "axis_agreement_deg": "fix the board rigidly to the platter; calibrate again with views that fill the image",
    "reprojection_px": "calibrate again: check focus, the board's flatness and its square size",
    "straightness_mm": "check the stage's guide for play and fix the board rigidly to the carriage",
}


@dataclass(frozen=True)
class SessionVerdict:
    """The badge (``passed``) and the ``line`` beside it; the rows of the calibration's checks and
    of the stage validation's (None: the session has no stage validation)."""

    passed: bool
    line: str
    calibration: list[VerdictCheck] | None
    validation: list[VerdictCheck] | None

    @property
    def badge(self) -> str:
        return "PASS" if self.passed else "FAIL"

    def to_dict(self) -> dict[str, Any]:
        def rows(lines: list[VerdictCheck] | None) -> list[dict[str, Any]] | None:
            return None if lines is None else [
                {"check": c.label, "value": c.value, "limit": c.limit, "unit": c.unit, "pass": c.passed,
                 "detail": c.detail, "action": c.action, "advisory": c.advisory} for c in lines]

        return {"pass": self.passed, "badge": self.badge, "line": self.line,
                "calibration_checks": rows(self.calibration), "validation_checks": rows(self.validation)}


def calibration_lines(verdict: Verdict | None) -> list[VerdictCheck] | None:
    """The calibration verdict's checks as rows (None without a verdict)."""
    if verdict is None:
        return None
    return [c if not (c.passed and c.action) else replace(c, action="") for c in verdict.checks]


def validation_lines(checks: Iterable[Any]) -> list[VerdictCheck]:
    """Stage-validation checks as rows in the units people read, with the action of each failed
    one: ``calib.validate.Check`` (SI, with ``written_value``…) or rows that hold the written
    figures as ``value``, ``limit``, ``unit`` (the desktop program's, read back from validation.yaml)."""
    out = []
    for c in checks:
        value, limit, unit = (getattr(c, "written_value", c.value), getattr(c, "written_limit", c.limit),
                              getattr(c, "written_unit", c.unit))
        out.append(VerdictCheck(c.name, float(value), float(limit), unit, bool(c.passed), c.description,
                                "" if c.passed else VALIDATION_ACTIONS.get(c.name, "capture the stage sweep again")))
    return out


def session_verdict(verdict: Verdict | None, validation: Iterable[Any] | None = None) -> SessionVerdict:
    """The badge and line of a calibration's ``verdict`` with the stage ``validation``'s checks
    (rows as :func:`validation_lines` takes them; None: no stage validation)."""
    val = None if validation is None else validation_lines(validation)
    val_failed = [c for c in (val or []) if not c.passed]
    if verdict is None:
        cal_ok, line = False, f"{NOT_TRUSTWORTHY}: {NO_VERDICT}"
    else:
        cal_ok, line = verdict.passed, verdict.line()
    if val_failed:
        what = "; ".join(f"{c.label} {c.value:.4g} {c.unit} over the limit {c.limit:g} {c.unit}" for c in val_failed)
        actions = "; ".join(dict.fromkeys(c.action for c in val_failed if c.action))
        tail = f"stage validation FAIL: {what}" + (f" — {actions}" if actions else "")
        line = f"{NOT_TRUSTWORTHY}: calibration {TRUSTWORTHY.lower()}, but {tail}" if cal_ok else f"{line}; {tail}"
    return SessionVerdict(cal_ok and not val_failed, line, calibration_lines(verdict), val)


def report_verdict(inp: Any) -> SessionVerdict:
    """:func:`session_verdict` of a report's inputs (``ReportInputs``)."""
    v = inp.validation
    return session_verdict(inp.calibration.verdict, None if v is None else v.checks)
