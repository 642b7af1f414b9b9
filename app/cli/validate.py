"""``rigcal validate SESSION --calibration CAL``: does the stage move as commanded, seen through
the calibration? A turntable session is validated by circle fits of every grid point's
trajectory (seed 002 §5, Table 4), a linear-stage session by straightness and step length.

Exit status 0 when every tolerance holds, 1 when one fails, 2 on bad input. Tolerances come
from the plan's ``validation: {tolerances: {...}}`` (or the session's), then ``--tolerance
NAME=VALUE`` on the command line. Arguments -> :class:`ValidateOptions` ->
``app/services/validate.py`` ``validate_session`` -> print.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rigcal.app.services.validate import ValidateOptions, ValidationResult


#: shown at the end of ``rigcal validate --help``
EXAMPLES = (
    "rigcal validate demo-session",
    "rigcal validate demo-session --tolerance circle_rms_percent=3 --out validation.yaml",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session folder (poses.jsonl with the commanded stage positions)")
    p.add_argument("--calibration", help="calibration.yaml made from this session's frames "
                   "(default SESSION/results/calibration.yaml)")
    p.add_argument("--tolerance", action="append", default=[], metavar="NAME=VALUE",
                   help="override a tolerance (repeatable; 'off' disables it): step_deg, circle_rms_percent, "
                   "circle_rms_mm, planarity_mm, axis_agreement_deg, reprojection_px, straightness_mm, step_mm")
    p.add_argument("--axis", help="the stage axis to validate (default: the plan's first axis)")
    p.add_argument("--out", help="also write the validation as YAML to this file")
    from rigcal.app.output.progress import add_progress_argument

    add_progress_argument(p)


def options_from_args(args: argparse.Namespace) -> ValidateOptions:
    """The command line's arguments as the validate service's options."""
    from rigcal.app.services.validate import ValidateOptions
    from rigcal.calib.validate import parse_tolerance_items

    return ValidateOptions(args.session, args.calibration, parse_tolerance_items(args.tolerance), "--tolerance",
                           args.axis)


def human_text(v: ValidationResult) -> str:
    """The validation as a person reads it: degrees and millimetres."""
    r = v.report
    lines = [f"{r.kind} validation of {v.calibration_path} on {len(r.views)} poses of axis {v.axis}"]
    if r.turntable is not None:
        d = r.turntable.to_dict()
        ax = ", ".join(f"{x:+.5f}" for x in d["axis_rig"])
        # a generic calibration's frame is its rays' own (origin at the centre, z along the middle ray)
        generic = v.calibration.method.startswith("generic")
        frame = "the generic rays' frame" if generic else "the rig frame"
        lines.append(f"axis ({ax}) in {frame}; circles and rotations agree within "
                     f"{d['axis_agreement_deg']:.4f} deg")
        lines.append(f"circle fits: RMS {d['circle_rms_m'] * 1e3:.4f} mm = {d['circle_rms_percent']:.4f} % of the "
                     f"{d['scene_size_m'] * 1e3:.1f} mm scene (Ramalingam, Sturm & Lodha 2005, Table 4: 0.49-2.40 %); "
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
        lines.append(f"  {'PASS' if c.passed else 'FAIL'}  {c.name}: {c.written_value:.4g} {c.written_unit} "
                     f"(limit {c.written_limit:g})")
    if v.views.excluded:
        lines.append(f"left out: {', '.join(f'pose {k} ({why})' for k, why in v.views.excluded.items())}")
    lines.append(f"stage validation {'PASS' if r.passed else 'FAIL'}")
    lines.append(f"calibration: {v.calibration_line()}")
    lines.append(f"validation {'PASS' if v.passed else 'FAIL'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from rigcal.app.cli import emit
    from rigcal.app.output.progress import progress_trace
    from rigcal.app.services.validate import validate_session, write_validation
    from rigcal.calib.io.atomic import check_output_file

    if args.out:
        check_output_file(args.out)  # before the validation, not after it
    v = validate_session(options_from_args(args), progress_trace(args))
    summary = v.summary()
    if args.out:
        write_validation(v, Path(args.out))
        summary["written"] = str(args.out)
    emit(args, summary, human_text(v))
    return 0 if v.passed else 1
