"""Validate a calibration on its session's stage motion: the one path behind ``rigcal validate``,
the desktop program's validation panel, the report and the demos.

A turntable session is validated by circle fits of every grid point's trajectory (seed 002 §5,
Table 4), a linear-stage session by straightness and step length (``calib/validate.py``). Which
poses count is :func:`~rigcal.app.services.views.select_views`'s rule (gates passed, frames
whole), with the commanded positions in SI. Tolerances are the defaults, then the session's plan
(``plan.validation.tolerances``, then ``validation.tolerances`` in session.yaml), then the
caller's overrides; all are written by people in degrees and millimetres and converted to SI once,
here. The target is the one the calibration was solved with, else the session's.

A simulated session carries ``truth.yaml`` beside it; :func:`compare_with_truth` compares the
estimate with it (no simulator needed: the file says everything).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.app.capture.session import Session
from rigcal.app.services.views import SelectedViews, select_views, unit_of
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.geometry import rotation_angle
from rigcal.calib.targets import Target, load_target
from rigcal.calib.trace import Trace
from rigcal.calib.turntable import axis_angle_error_rad, axis_distance_m
from rigcal.calib.units import axis_kind
from rigcal.calib.validate import (
    Tolerances,
    ValidationReport,
    validate_linear_calibration,
    validate_turntable_calibration,
)

#: the simulated truth comparison's limits (the simulated truth is exact, so these are tight)
TRUTH_AXIS_TOLERANCE_RAD = math.radians(0.1)
TRUTH_AXIS_POSITION_TOLERANCE_M = 0.0005
TRUTH_BASELINE_TOLERANCE = 0.001  # relative
TRUTH_OVERTRAVEL_TOLERANCE_RAD = math.radians(0.02)  # measured against the injected over-travel per move


@dataclass(frozen=True)
class ValidateOptions:
    """What to validate. ``session``: the session folder; ``calibration``: its calibration.yaml
    (default ``SESSION/results/calibration.yaml``); ``tolerances``: overrides by the names people
    write (``{"step_deg": 0.2, "planarity_mm": "off"}``), applied over the plan's, labelled
    ``tolerance_source`` in error messages; ``axis``: the stage axis (default the plan's first)."""

    session: str | Path
    calibration: str | Path | None = None
    tolerances: Mapping[str, Any] = field(default_factory=dict)
    tolerance_source: str = "tolerances"
    axis: str | None = None


@dataclass
class ValidationResult:
    """What :func:`validate_session` computed: the session, the poses that counted, the
    calibration and target, the axis (with the unit its plan gives it), the report, and the
    comparison with ``truth.yaml`` when the session is simulated (else None)."""

    session: Session
    views: SelectedViews
    calibration: Calibration
    calibration_path: Path
    target: Target
    axis: str
    unit: str
    report: ValidationReport
    truth: dict[str, Any] | None = None

    @property
    def calibration_passed(self) -> bool:
        """The calibration's own verdict (a calibration without one is not vouched for)."""
        return self.calibration.verdict is not None and self.calibration.verdict.passed

    @property
    def passed(self) -> bool:
        """The bench's verdict: the stage validation's checks and the calibration's own verdict
        (the truth comparison is shown beside it, never instead)."""
        return self.report.passed and self.calibration_passed

    def calibration_line(self) -> str:
        v = self.calibration.verdict
        return ("NOT TRUSTWORTHY: the calibration carries no verdict; calibrate again" if v is None
                else v.line())

    def summary(self) -> dict[str, Any]:
        """Plain figures for JSON and YAML, in the units people read: ``ok`` is :attr:`passed`,
        ``pass`` the stage validation's checks alone, ``calibration_verdict`` the calibration's."""
        out: dict[str, Any] = {"ok": self.passed, "session": str(self.session.path),
                               "calibration": str(self.calibration_path), "axis": self.axis, "unit": self.unit,
                               "excluded": {str(k): v for k, v in self.views.excluded.items()}}
        out.update(self.report.to_dict())
        out["calibration_verdict"] = (None if self.calibration.verdict is None
                                      else self.calibration.verdict.to_dict())
        if self.truth is not None:
            out["truth"] = self.truth
        return out


def write_validation(result: ValidationResult, path: Path) -> None:
    """``validation.yaml`` of a validation, as every caller writes it (the command line's ``--out``,
    the desktop program, the demos): :meth:`ValidationResult.summary` — ``ok`` the verdict,
    ``pass`` and ``checks`` the stage's, ``calibration_verdict``, and ``truth`` when simulated."""
    from rigcal.calib.io.atomic import atomic_write_text
    from rigcal.calib.io.yamlsafe import dump_yaml, plain_data

    atomic_write_text(path, dump_yaml(plain_data(result.summary())))


def plan_tolerances(meta: Mapping[str, Any]) -> dict[str, Any]:
    """Tolerances written in the session, by the names people write: ``plan.validation.tolerances``
    then ``validation.tolerances``."""
    out: dict[str, Any] = {}
    plan = meta.get("plan") if isinstance(meta.get("plan"), dict) else {}
    for where in (plan.get("validation"), meta.get("validation")):
        if isinstance(where, dict) and isinstance(where.get("tolerances"), dict):
            out.update(where["tolerances"])
    return out


def session_tolerances(session: Session, overrides: Mapping[str, Any] | None = None,
                       source: str = "tolerances") -> Tolerances:
    """The defaults, then the session's plan, then ``overrides`` (by the names people write): in SI."""
    tol = Tolerances().updated(plan_tolerances(session.meta), f"{session.path / 'session.yaml'} tolerances")
    return tol.updated(dict(overrides or {}), source)


def validation_target(session: Session, cal: Calibration) -> Target:
    """The target: the one the calibration was solved with, else the session's (a relative
    YAML path resolves against the session folder)."""
    spec = cal.solve.get("target") if isinstance(cal.solve, dict) else None
    if spec is None:
        spec = session.target_spec
        if isinstance(spec, str) and spec.lower().endswith((".yaml", ".yml")) and not Path(spec).is_absolute():
            spec = str(session.path / spec)
    if spec is None:
        raise InputError(f"neither the calibration nor {session.path / 'session.yaml'} names the target")
    return load_target(spec)


def _choose_axis(session: Session, views: SelectedViews, axis: str | None) -> str:
    names = list(views.units) or sorted({a for v in views.views for a in v.commanded_si})
    if not names:
        raise InputError(f"session {session.path}: the poses carry no commanded stage positions")
    chosen = axis or names[0]
    if chosen not in names:
        raise InputError(f"axis {chosen}: the session's stage has axes {', '.join(names)}; choose one of them")
    return chosen


def validate_session(options: ValidateOptions, trace: Trace | None = None) -> ValidationResult:
    """Validate the calibration on the session's stage motion; ``trace`` gets the progress.
    InputError subclasses on bad input (no calibration, no poses, an unknown axis or tolerance)."""
    from rigcal.calib.io.calibration_yaml import read_calibration
    from rigcal.calib.trace import NULL_TRACE

    tr = trace if trace is not None else NULL_TRACE
    tr.progress(0, 3, "reading the session and its calibration")

    session = Session.open(Path(options.session))
    cal_path = Path(options.calibration) if options.calibration else session.results_dir / "calibration.yaml"
    if not cal_path.is_file():
        raise FileFormatError(f"calibration {cal_path} does not exist; run rigcal calibrate {options.session} "
                              "first or give the calibration")
    cal = read_calibration(cal_path)
    views = select_views(session)
    if not views.views:
        raise InputError(f"session {session.path} has no captured pose that passed its gates")
    axis = _choose_axis(session, views, options.axis)
    unit = unit_of(axis, views.units)
    tol = session_tolerances(session, options.tolerances, options.tolerance_source)
    target = validation_target(session, cal)
    commanded = views.commanded_si(axis)  # radians or metres, in capture order
    p_board = target.corners()[1]
    tr.progress(1, 3, f"validating on the {axis} motion")
    if axis_kind(unit) == "rotary":
        report = validate_turntable_calibration(cal, commanded, p_board, tol)
    else:
        report = validate_linear_calibration(cal, commanded, p_board, tol)
    tr.progress(2, 3, "comparing with the truth" if session.truth_path.is_file() else "validated")
    truth = compare_with_truth(cal, read_truth(session), report) if session.truth_path.is_file() else None
    tr.progress(3, 3, "done")
    return ValidationResult(session, views, cal, cal_path, target, axis, unit, report, truth)


# --- simulated sessions: the estimate against truth.yaml ------------------------------------


def read_truth(session: Session) -> dict[str, Any]:
    """``truth.yaml`` of a simulated session: the true rig in the calibration.yaml shape and the
    true stage (``stage``: axis_rig, point_on_axis_rig, step_error_deg …)."""
    from rigcal.calib.io.yamlsafe import load_yaml, read_text

    truth = load_yaml(read_text(session.truth_path), str(session.truth_path))
    if not isinstance(truth, dict) or not isinstance(truth.get("cameras"), dict):
        raise FileFormatError(f"{session.truth_path} holds no true cameras; it is not a simulated session's truth")
    return truth


def compare_with_truth(cal: Calibration, truth: Mapping[str, Any], report: ValidationReport) -> dict[str, Any]:
    """The estimate against the simulated truth: intrinsics (in σ), each camera's rotation,
    the baseline, and the turntable axis and over-travel measured by ``report``.

    ``pass``: axis within 0.1°, its position within 0.5 mm, baseline within 0.1 %, over-travel
    within 0.02° of the injected one. Figures in the units people read (degrees, metres).
    """
    out: dict[str, Any] = {"cameras": {}}
    # a generic calibration (seed 002) has rays, not intrinsics, in a camera frame of its rays' own
    # (calib/generic/calibrate.py): only what no frame changes is compared — over-travel, circles
    generic = any(c.model.name.startswith("generic") for c in cal.cameras.values())
    if generic:
        out["frame"] = "the generic rays' own: intrinsics, baseline and axis are not compared"
    for name, true in truth["cameras"].items():
        if name not in cal.cameras or generic:
            continue
        cam = cal.cameras[name]
        errs = {}
        for n in ("fx", "fy", "cx", "cy"):
            e = cam.model.param(n) - float(true["intrinsics"][n])
            s = cam.sigma.get(n)
            errs[n] = {"error": e, "sigma": s, "z": e / s if s else None}
        R_true = np.asarray(true["T_rig_cam"], dtype=float)[:3, :3]
        out["cameras"][name] = {"intrinsics": errs,
                                "rotation_error_deg": math.degrees(rotation_angle(cam.T_rig_cam[:3, :3].T @ R_true))}
    true_baseline = float((truth.get("rig") or {}).get("baseline_m", float("nan")))
    est = cal.baseline_m if cal.baseline_m is not None else float("nan")
    out["baseline"] = {"estimate_m": cal.baseline_m, "truth_m": true_baseline,
                       "relative_error": (est - true_baseline) / true_baseline}
    checks_ok = generic or abs(out["baseline"]["relative_error"]) <= TRUTH_BASELINE_TOLERANCE
    tv, stage = report.turntable, truth.get("stage") or {}
    if tv is not None and "axis_rig" in stage:
        true_dir = np.asarray(stage["axis_rig"], dtype=float)
        true_point = np.asarray(stage["point_on_axis_rig"], dtype=float)
        true_over = math.radians(float(stage.get("step_error_deg", 0.0)))
        step_err = np.degrees(tv.step_error_rad)
        out["turntable"] = {
            "axis_rig": tv.axis.direction.tolist(),
            "point_on_axis_rig": tv.axis.point.tolist(),
            "axis_error_deg": math.degrees(axis_angle_error_rad(tv.axis.direction, true_dir)),
            "circle_axis_error_deg": math.degrees(axis_angle_error_rad(tv.circle_axis_direction, true_dir)),
            "axis_position_error_m": axis_distance_m(true_point, true_dir, tv.axis.point),
            "step_error_deg": {"mean": float(np.mean(step_err)), "max_abs": float(np.max(np.abs(step_err))),
                               "per_step": step_err.tolist()},
            "overtravel_deg": {"measured": math.degrees(tv.overtravel_rad), "truth": math.degrees(true_over),
                               "error": math.degrees(tv.overtravel_rad - true_over)},
            "circle_rms_m": tv.circle_rms_m,
            "circle_rms_percent": tv.circle_rms_percent,
            "planarity_rms_m": tv.planarity_rms_m,
        }
        checks_ok = bool(
            checks_ok
            and (generic or axis_angle_error_rad(tv.axis.direction, true_dir) <= TRUTH_AXIS_TOLERANCE_RAD)
            and (generic or out["turntable"]["axis_position_error_m"] <= TRUTH_AXIS_POSITION_TOLERANCE_M)
            and abs(tv.overtravel_rad - true_over) <= TRUTH_OVERTRAVEL_TOLERANCE_RAD
        )
    # the stage validation a technician sees (it fails when the stage over-travels: that is the
    # stage's fault, and the comparison's job is to measure it right)
    out["stage_validation"] = {"pass": report.passed, "checks": [c.to_dict() for c in report.checks],
                               "failed": [c.name for c in report.failed]}
    out["pass"] = bool(checks_ok)
    out["tolerances"] = {"axis_deg": math.degrees(TRUTH_AXIS_TOLERANCE_RAD),
                         "axis_position_m": TRUTH_AXIS_POSITION_TOLERANCE_M,
                         "baseline_relative": TRUTH_BASELINE_TOLERANCE,
                         "overtravel_deg": math.degrees(TRUTH_OVERTRAVEL_TOLERANCE_RAD)}
    return out
