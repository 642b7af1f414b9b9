"""``rigcal report SESSION``: write a self-contained report.html of a session's calibration.

Rig and devices, target, coverage, residuals per view and camera, parameters ± σ, the stage
validation with pass/fail (seed 002 §5, Table 4), projection uncertainty and cross-validation
difference heatmaps, software version and date; the same figures go to a rerun recording.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rigcal.app.services.report import ReportOptions


#: shown at the end of ``rigcal report --help``
EXAMPLES = (
    "rigcal report demo-session",
    "rigcal report demo-session --compare other/calibration.yaml --out compare.html",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session folder (frames, poses.jsonl, results/calibration.yaml)")
    p.add_argument("--calibration", help="calibration.yaml to report (default SESSION/results/calibration.yaml)")
    p.add_argument("--out", help="report file (default SESSION/results/report.html)")
    p.add_argument("--compare", metavar="CAL", help="another calibration of the same cameras: add its "
                   "projection difference")
    p.add_argument("--distance", type=float, default=1.0, help="distance (m) of the rig-frame points whose "
                   "projection uncertainty is reported (default 1.0)")
    p.add_argument("--tolerance", action="append", default=[], metavar="NAME=VALUE",
                   help="override a stage validation tolerance (see rigcal validate --help)")
    p.add_argument("--no-cross-validation", action="store_true", help="do not calibrate the two halves")
    p.add_argument("--no-recording", action="store_true", help="do not write the figures to a rerun recording")
    from rigcal.app.output.progress import add_progress_argument

    add_progress_argument(p)


def options_from_args(args: argparse.Namespace) -> ReportOptions:
    """The command line's arguments as the report service's options."""
    from rigcal.app.services.report import ReportOptions
    from rigcal.calib.validate import parse_tolerance_items

    return ReportOptions(args.session, args.calibration, args.out, args.compare, args.distance,
                         parse_tolerance_items(args.tolerance), "--tolerance",
                         cross_validation=not args.no_cross_validation, record=not args.no_recording)


def run(args: argparse.Namespace) -> int:
    from rigcal.app.cli import emit
    from rigcal.app.output.progress import progress_trace
    from rigcal.app.services.report import write_report

    r = write_report(options_from_args(args), progress_trace(args))
    human = [r.verdict.line, f"wrote {r.path} ({r.bytes / 1e6:.2f} MB, {len(r.figures)} figures)"]
    if r.recording:
        human.append(f"figures logged to {r.recording}")
    v = r.validation
    if v is not None:
        human.append(f"stage validation {'PASS' if v.passed else 'FAIL'}"
                     + (f" ({', '.join(c.name for c in v.failed)})" if v.failed else ""))
    emit(args, r.to_dict(), "\n".join(human))
    # the page is written either way; the exit status is its badge's
    return 0 if r.verdict.passed else 1
