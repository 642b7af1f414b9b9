"""``rigcal validate SESSION --calibration CAL``: does the stage move as commanded, seen through
the calibration? A turntable session is validated by circle fits of every grid point's
trajectory (seed 002 §5, Table 4), a linear-stage session by straightness and step length.

Exit status 0 when every tolerance holds, 1 when one fails, 2 on bad input. Tolerances come
from the plan's ``validation: {tolerances: {...}}`` (or the session's), then ``--tolerance
NAME=VALUE`` on the command line.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: axis units a plan may give -> (kind of stage, factor to SI: degrees stay degrees, lengths -> m)
UNITS = {"deg": ("turntable", 1.0), "rad": ("turntable", 57.29577951308232), "m": ("linear", 1.0),
         "mm": ("linear", 1e-3), "um": ("linear", 1e-6)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session folder (poses.jsonl with the commanded stage positions)")
    p.add_argument("--calibration", help="calibration.yaml made from this session's frames "
                   "(default SESSION/results/calibration.yaml)")
    p.add_argument("--tolerance", action="append", default=[], metavar="NAME=VALUE",
                   help="override a tolerance (repeatable; 'off' disables it): step_deg, circle_rms_percent, "
                   "circle_rms_mm, planarity_mm, axis_agreement_deg, reprojection_px, straightness_mm, step_mm")
    p.add_argument("--axis", help="the stage axis to validate (default: the plan's first axis)")
    p.add_argument("--out", help="also write the validation as YAML to this file")


@dataclass
class SessionValidation:
    """What ``rigcal validate`` computed: the session, its calibration and target, the report."""

    session: Any
    calibration: Any
    calibration_path: Path
    target: Any
    axis: str
    unit: str
    report: Any

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"ok": self.report.passed, "session": str(self.session.path),
                               "calibration": str(self.calibration_path), "axis": self.axis, "unit": self.unit}
        out.update(self.report.to_dict())
        return out


def _stage_axes(meta: dict[str, Any]) -> dict[str, dict[str, Any]]:
    stage = (meta.get("plan") or {}).get("stage") or {}
    axes = stage.get("axes") if isinstance(stage, dict) else None
    return axes if isinstance(axes, dict) else {}


def plan_tolerances(meta: dict[str, Any]) -> dict[str, Any]:
    """Tolerances written in the session: ``plan.validation.tolerances`` then ``validation.tolerances``."""
    out: dict[str, Any] = {}
    for where in ((meta.get("plan") or {}).get("validation"), meta.get("validation")):
        if isinstance(where, dict) and isinstance(where.get("tolerances"), dict):
            out.update(where["tolerances"])
    return out


def session_target(session: Any, cal: Any) -> Any:
    """The target: the one the calibration was solved with, else the session's."""
    from rigcal.calib.errors import InputError
    from rigcal.calib.targets import load_target

    spec = cal.solve.get("target") if isinstance(cal.solve, dict) else None
    if spec is None:
        spec = session.target_spec
        if isinstance(spec, str) and spec.lower().endswith((".yaml", ".yml")) and not Path(spec).is_absolute():
            spec = str(session.path / spec)
    if spec is None:
        raise InputError(f"neither the calibration nor {session.path / 'session.yaml'} names the target")
    return load_target(spec)


def session_validation(
    session_dir: str | Path,
    calibration_path: str | Path | None = None,
    tolerance_items: list[str] | tuple[str, ...] = (),
    axis: str | None = None,
) -> SessionValidation:
    """Validate ``calibration_path`` (default the session's results/calibration.yaml) on the
    session's stage motion. Raises InputError subclasses on bad input."""
    from rigcal.app.capture.session import Session
    from rigcal.calib.errors import FileFormatError, InputError
    from rigcal.calib.io.calibration_yaml import read_calibration
    from rigcal.calib.validate import Tolerances, validate_linear_calibration, validate_turntable_calibration

    session = Session.open(Path(session_dir))
    cal_path = Path(calibration_path) if calibration_path else session.results_dir / "calibration.yaml"
    if not cal_path.is_file():
        raise FileFormatError(f"calibration {cal_path} does not exist; run rigcal calibrate {session_dir} first "
                              "or give --calibration")
    cal = read_calibration(cal_path)
    records = session.records()
    if not records:
        raise InputError(f"session {session_dir} has no captured poses")
    axes = _stage_axes(session.meta)
    names = list(axes) or sorted({a for r in records for a in r.commanded})
    if not names:
        raise InputError(f"session {session_dir}: the poses carry no commanded stage positions")
    axis = axis or names[0]
    if axis not in names:
        raise InputError(f"--axis {axis}: the session's stage has axes {', '.join(names)}")
    unit = str((axes.get(axis) or {}).get("unit", "deg"))
    if unit not in UNITS:
        raise InputError(f"axis {axis} has unit {unit!r}; validate knows {', '.join(UNITS)}")
    kind, factor = UNITS[unit]
    commanded = {}
    for r in records:  # in capture order; a pose captured again replaces its earlier line
        if r.ok and axis in r.commanded:
            commanded.pop(str(r.index), None)
            commanded[str(r.index)] = float(r.commanded[axis]) * factor
    tol = Tolerances().updated(plan_tolerances(session.meta), f"{session.path / 'session.yaml'} tolerances")
    tol = tol.with_overrides(list(tolerance_items))
    target = session_target(session, cal)
    p_board = target.corners()[1]
    if kind == "turntable":
        report = validate_turntable_calibration(cal, commanded, p_board, tol)
    else:
        report = validate_linear_calibration(cal, commanded, p_board, tol)
    return SessionValidation(session, cal, cal_path, target, axis, unit, report)


def human_text(v: SessionValidation) -> str:
    r = v.report
    lines = [f"{r.kind} validation of {v.calibration_path} on {len(r.views)} poses of axis {v.axis}"]
    if r.turntable is not None:
        d = r.turntable.to_dict()
        ax = ", ".join(f"{x:+.5f}" for x in d["axis_rig"])
        lines.append(f"axis ({ax}) in the rig frame; circles and rotations agree within "
                     f"{d['axis_agreement_deg']:.4f} deg")
        lines.append(f"circle fits: RMS {d['circle_rms_m'] * 1e3:.4f} mm = {d['circle_rms_percent']:.4f} % of the "
                     f"{d['scene_size_m'] * 1e3:.1f} mm scene (seed 002 Table 4: 0.49-2.40 %); "
                     f"planarity {d['planarity_rms_m'] * 1e3:.4f} mm")
        lines.append(f"steps: error mean {d['step_error_mean_deg']:+.4f} deg, "
                     f"max |{d['step_error_max_abs_deg']:.4f}| deg, "
                     f"over-travel {d['overtravel_deg']:+.4f} deg per move, scale {d['scale_error'] * 100:+.3f} %")
    if r.linear is not None:
        d = r.linear.to_dict()
        lines.append(f"straightness RMS {d['straightness_rms_m'] * 1e3:.4f} mm "
                     f"(max {d['straightness_max_m'] * 1e3:.4f}); "
                     f"step error max |{d['step_error_max_abs_m'] * 1e3:.4f}| mm, "
                     f"scale {d['scale_error'] * 100:+.3f} %")
    for c in r.checks:
        lines.append(f"  {'PASS' if c.passed else 'FAIL'}  {c.name}: {c.value:.4g} {c.unit} (limit {c.limit:g})")
    lines.append(f"validation {'PASS' if r.passed else 'FAIL'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import yaml

    from rigcal.app.cli import emit
    from rigcal.calib.io.atomic import atomic_write_text, check_output_file

    if args.out:
        check_output_file(args.out)  # before the validation, not after it
    v = session_validation(args.session, args.calibration, args.tolerance, args.axis)
    summary = v.summary()
    if args.out:
        atomic_write_text(args.out, yaml.safe_dump(summary, sort_keys=False))
        summary["written"] = str(args.out)
    emit(args, summary, human_text(v))
    return 0 if v.report.passed else 1
