"""Validation and export as the application runs them.

Validation of a turntable session: ``calib/validate.py`` ``validate_turntable_calibration``
(circle fits, planarity, axis agreement, step error against the commanded angles, with
tolerances); a simulated session (with ``truth.yaml``) is also compared with its truth by the
demo's ``validate_against_truth``, shown beside the verdict (a bench has no truth). The figures
go to ``results/validation.yaml`` and a short report ``results/report.md``. Export writes the
calibration in every chosen format through ``calib/io/formats.py`` ``write_any``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from rigcal.app.capture.session import Session
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import DegenerateInputError, InputError
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.yamlsafe import plain_data

from .calibration import session_target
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


def commanded_angles(session: Session, axis: str = "A") -> dict[str, float]:
    """View name (the record index) -> commanded angle (deg), in capture order."""
    out = {}
    for r in session.records():
        if axis in r.commanded:
            out[str(r.index)] = float(r.commanded[axis])
    if not out:
        raise DegenerateInputError(f"session {session.path} has no pose with a commanded {axis} angle; "
                                   "validation needs a turntable sweep")
    return out


def _truth_check(cal: Calibration, session: Session) -> dict[str, Any] | None:
    """The demo's comparison with the simulated truth, when the session is the current simulated world's."""
    if not session.truth_path.is_file():
        return None
    from rigcal.app.demos.turntable import validate_against_truth
    from rigcal.drivers.sim.devices import current_world

    world = current_world()
    from rigcal.calib.io.yamlsafe import load_yaml, read_text

    truth = load_yaml(read_text(session.truth_path), str(session.truth_path)) or {}
    import numpy as np

    # the truth file must describe the world the GUI's simulated devices share (same rig, same stage)
    same = (set(world.cameras) == set(cal.cameras) == set(truth.get("cameras", {}))
            and np.allclose(truth.get("stage", {}).get("T_rig_stage", np.zeros((4, 4))), world.T_rig_stage)
            and all(np.isclose(truth["cameras"][c]["intrinsics"]["fx"], world.cameras[c][0].param("fx"))
                    for c in world.cameras))
    if not same:
        log.info("truth.yaml of %s is not the current simulated world; no truth comparison", session.path)
        return None
    return validate_against_truth(cal, world, {str(r.index): r for r in session.records()})


def report_markdown(session: Session, cal: Calibration, checks: list[CheckRow], passed: bool,
                    truth: dict[str, Any] | None) -> str:
    lines = [f"# Validation of {session.path.name}", "",
             f"Result: **{'PASS' if passed else 'FAIL'}**", "",
             f"Calibration: {cal.method}, RMS {cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners "
             f"in {cal.residuals.views} views, {cal.residuals.outliers} outliers.", ""]
    if cal.baseline_m is not None:
        lines += [f"Baseline: {cal.baseline_m * 1000:.3f} mm", ""]
    lines += ["| check | value | limit | result |", "|---|---|---|---|"]
    for c in checks:
        lines.append(f"| {c.name} ({c.description}) | {c.value:.5g} {c.unit} | {c.limit:g} {c.unit} | "
                     f"{'pass' if c.passed else 'FAIL'} |")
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

    def validate(self, session_dir: str | Path, calibration: str | Path | None = None,
                 tolerances: dict[str, Any] | None = None) -> ValidationOutcome:
        from rigcal.calib.validate import Tolerances, validate_turntable_calibration

        session = Session.open(session_dir)
        cal_path = Path(calibration) if calibration else session.results_dir / "calibration.yaml"
        if not cal_path.is_file():
            raise InputError(f"no calibration at {cal_path}; calibrate the session first (calibrate panel)")
        cal = read_calibration(cal_path)
        tol = Tolerances().updated(tolerances or {}, "validation tolerances")
        report = validate_turntable_calibration(cal, commanded_angles(session), session_target(session).corners()[1],
                                                tol)
        checks = [CheckRow(c.name, float(c.value), float(c.limit), c.unit, c.passed, c.description)
                  for c in report.checks]
        truth = _truth_check(cal, session)
        passed = report.passed  # the bench's verdict; the truth comparison is shown beside it
        figures = report.to_dict()
        if truth is not None:
            figures["truth"] = truth
        figures["pass"] = passed
        path = session.results_dir / "validation.yaml"
        atomic_write_text(path, yaml.safe_dump(plain_data(figures), sort_keys=False))
        text = report_markdown(session, cal, checks, passed, truth)
        report_path = session.results_dir / "report.md"
        atomic_write_text(report_path, text)
        outcome = ValidationOutcome(passed, checks, figures, truth, path, report_path, text)
        self.outcome = outcome
        log.info("validated %s: %s", session.path, "pass" if passed else "FAIL")
        self.notify("finished", outcome=outcome)
        return outcome

    def export(self, calibration: str | Path, formats: list[str] | tuple[str, ...],
               out_dir: str | Path | None = None, approximate: bool = False) -> list[str]:
        """Write ``calibration`` in each of ``formats`` into ``out_dir`` (default: ``exports/``
        beside it). ``approximate``: refit a model a format holds when it cannot hold the camera
        exactly (the largest difference in px is kept in :attr:`refits`); else such a format
        raises LossyConversionError naming what to do."""
        from rigcal.calib.io.formats import default_output, read_any, write_any

        src = Path(calibration)
        if not src.is_file():
            raise InputError(f"no calibration at {src}; calibrate the session first (calibrate panel)")
        unknown = [f for f in formats if f not in EXPORT_FORMATS]
        if unknown or not formats:
            raise InputError(f"export formats {unknown or 'none'}: choose among {', '.join(EXPORT_FORMATS)}")
        cal, _ = read_any(src)
        folder = Path(out_dir) if out_dir is not None else src.parent / "exports"
        folder.mkdir(parents=True, exist_ok=True)
        written: list[str] = []
        self.refits = {}
        for fmt in formats:
            out = folder / default_output(src, fmt, len(cal.cameras)).name
            report = write_any(cal, fmt, out, None, approximate)
            written += list(report.written)
            for h in report.held:
                if h.refit is not None:
                    self.refits[f"{fmt}/{h.camera}"] = float(h.refit.max_px)
        self.exported = written
        log.info("exported %s: %s", src, written)
        self.notify("exported", files=written)
        return written
