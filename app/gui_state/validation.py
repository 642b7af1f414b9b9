"""Validation and export as the application runs them.

Validation goes through ``app/services/validate.py`` ``validate_session``, as ``rigcal validate``
does (circle fits, planarity, axis agreement, step error against the commanded angles, with
the plan's tolerances); a simulated session (with ``truth.yaml``) is also compared with its
truth, shown beside the verdict (a bench has no truth). The figures
go to ``results/validation.yaml`` and a short report ``results/report.md``. Export writes the
calibration in every chosen format through ``calib/io/formats.py`` ``write_any``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rigcal.app.capture.session import Session
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import InputError
from rigcal.calib.io.atomic import atomic_write_text

from .errors import log
from .observable import Observable

EXPORT_FORMATS = ("rigcal", "opencv", "ros", "kalibr", "json")


@dataclass
class CheckRow:
    name: str
    value: float
    limit: float
    unit: str
    passed: bool
    description: str


@dataclass
class ValidationOutcome:
    passed: bool
    checks: list[CheckRow]
    figures: dict[str, Any]
    truth: dict[str, Any] | None
    path: Path
    report: Path
    report_text: str


def report_markdown(session: Session, cal: Calibration, checks: list[CheckRow], passed: bool,
                    truth: dict[str, Any] | None, axis: str = "A", views: int = 0,
                    excluded: dict[int, str] | None = None) -> str:
    """The short validation report of the panel: verdict, calibration, checks (degrees, mm),
    the poses left out and why, and the truth comparison of a simulated session."""
    lines = [f"# Validation of {session.path.name}", "",
             f"Result: **{'PASS' if passed else 'FAIL'}** on {views} poses of axis {axis}", "",
             f"Calibration: {cal.method}, RMS {cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners "
             f"in {cal.residuals.views} views, {cal.residuals.outliers} outliers.", ""]
    if cal.baseline_m is not None:
        lines += [f"Baseline: {cal.baseline_m * 1000:.3f} mm", ""]
    lines += ["| check | value | limit | result |", "|---|---|---|---|"]
    for c in checks:  # a "|" in a description (|measured − commanded|) must not split its cell
        description = c.description.replace("|", "\\|")
        lines.append(f"| {c.name} ({description}) | {c.value:.5g} {c.unit} | {c.limit:g} {c.unit} | "
                     f"{'pass' if c.passed else 'FAIL'} |")
    if excluded:
        lines += ["", "Left out: " + "; ".join(f"pose {k} ({why})" for k, why in excluded.items())]
    if truth is not None:
        t = truth["turntable"]
        lines += ["", "Against the simulated truth:",
                  f"- axis direction error {t['axis_error_deg']:.4f} deg, position error "
                  f"{t['axis_position_error_m'] * 1000:.3f} mm",
                  f"- baseline relative error {truth['baseline']['relative_error']:+.2e}",
                  f"- truth check {'pass' if truth['pass'] else 'FAIL'}"]
    return "\n".join(lines) + "\n"


class ValidationState(Observable):
    """Events: ``finished`` (ValidationOutcome), ``exported`` (list of files)."""

    def __init__(self) -> None:
        super().__init__()
        self.outcome: ValidationOutcome | None = None
        self.exported: list[str] = []
        self.refits: dict[str, float] = {}
        #: format -> why its export failed (the last export)
        self.failed: dict[str, str] = {}

    def validate(self, session_dir: str | Path, calibration: str | Path | None = None,
                 tolerances: dict[str, Any] | None = None, axis: str | None = None) -> ValidationOutcome:
        """Validate through ``app/services/validate.py`` (the command line's path: the same poses,
        axis, units, tolerances and target); ``tolerances`` override the plan's by the names
        people write. Writes ``results/validation.yaml`` and ``results/report.md``."""
        from rigcal.app.services.validate import ValidateOptions, validate_session, write_validation

        result = validate_session(ValidateOptions(session_dir, calibration, dict(tolerances or {}),
                                                  "validation tolerances", axis))
        session, cal, report = result.session, result.calibration, result.report
        checks = [CheckRow(c.name, c.written_value, c.written_limit, c.written_unit, c.passed, c.description)
                  for c in report.checks]
        passed = result.passed  # the bench's verdict; the truth comparison is shown beside it
        figures = result.summary()
        path = session.results_dir / "validation.yaml"
        write_validation(result, path)
        text = report_markdown(session, cal, checks, passed, result.truth, result.axis, len(report.views),
                               result.views.excluded)
        report_path = session.results_dir / "report.md"
        atomic_write_text(report_path, text)
        outcome = ValidationOutcome(passed, checks, figures, result.truth, path, report_path, text)
        self.outcome = outcome
        log.info("validated %s: %s", session.path, "pass" if passed else "FAIL")
        self.notify("finished", outcome=outcome)
        return outcome

    def export(self, calibration: str | Path, formats: list[str] | tuple[str, ...],
               out_dir: str | Path | None = None, approximate: bool = False) -> list[str]:
        """Write ``calibration`` in each of ``formats`` into ``out_dir`` (default: beside
        it, in ``results/`` as ``rigcal export`` does). ``approximate``: refit a model a format
        holds when it cannot hold the camera exactly (the largest difference in px is kept in
        :attr:`refits`); else such a format raises LossyConversionError naming what to do."""
        from rigcal.calib.io.formats import default_output, read_any, write_any

        src = Path(calibration)
        if not src.is_file():
            raise InputError(f"no calibration at {src}; calibrate the session first (calibrate panel)")
        unknown = [f for f in formats if f not in EXPORT_FORMATS]
        if unknown or not formats:
            raise InputError(f"export formats {unknown or 'none'}: choose among {', '.join(EXPORT_FORMATS)}")
        cal, _ = read_any(src)
        folder = Path(out_dir) if out_dir is not None else src.parent  # results/, as the command line
        folder.mkdir(parents=True, exist_ok=True)
        written: list[str] = []
        self.refits, self.failed = {}, {}
        first_error: Exception | None = None
        for fmt in formats:  # one format that fails does not stop the others
            try:
                out = folder / default_output(src, fmt, len(cal.cameras)).name
                report = write_any(cal, fmt, out, None, approximate)
            except Exception as e:
                log.warning("export to %s failed: %s", fmt, e)
                self.failed[fmt] = str(e) or type(e).__name__
                first_error = first_error or e
                continue
            written += list(report.written)
            for h in report.held:
                if h.refit is not None:
                    self.refits[f"{fmt}/{h.camera}"] = float(h.refit.max_px)
        self.exported = written
        if first_error is not None and not written:
            raise first_error  # nothing was written: the export failed as a whole
        log.info("exported %s: %s; failed: %s", src, written, self.failed or "none")
        self.notify("exported", files=written)
        return written


def load_outcome(session_dir: str | Path) -> ValidationOutcome | None:
    """What the validate panel shows of a session validated before (``results/validation.yaml``
    and ``results/report.md``), or None when it was not validated."""
    from rigcal.calib.io.yamlsafe import load_yaml

    session = Session.open(session_dir)
    path, report = session.results_dir / "validation.yaml", session.results_dir / "report.md"
    if not path.is_file():
        return None
    figures = load_yaml(path.read_text(encoding="utf-8"), str(path))
    if not isinstance(figures, dict):
        raise InputError(f"{path}: expected a mapping of validation figures; validate the session again")
    # written by write_validation: the stage's checks at the top, ``ok`` the verdict with the calibration's
    checks = [CheckRow(str(c["name"]), float(c["value"]), float(c["limit"]), str(c.get("unit", "")),
                      bool(c["pass"]), str(c.get("description", "")))
              for c in figures.get("checks") or []]
    text = report.read_text(encoding="utf-8") if report.is_file() else ""
    return ValidationOutcome(bool(figures.get("ok")), checks, figures, figures.get("truth"), path, report, text)


def write_session_report(session_dir: str | Path, calibration: str | Path | None = None) -> Path:
    """The session's report page (``results/report.html``), as ``rigcal report SESSION`` writes it."""
    from rigcal.app.services.report import ReportOptions, write_report

    result = write_report(ReportOptions(session=Path(session_dir),
                                        calibration=None if calibration is None else Path(calibration)))
    log.info("report of %s written to %s", session_dir, result.path)
    return result.path
