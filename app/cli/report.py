"""``rigcal report SESSION``: write a self-contained report.html of a session's calibration.

Rig and devices, target, coverage, residuals per view and camera, parameters ± σ, the stage
validation with pass/fail (seed 002 §5, Table 4), projection uncertainty and cross-validation
difference heatmaps, software version and date; the same figures go to a rerun recording.
"""

from __future__ import annotations

import argparse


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


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rigcal.app.cli import emit
    from rigcal.app.output.report import build_inputs, write_report
    from rigcal.calib.errors import FileFormatError, InputError
    from rigcal.calib.io.atomic import check_output_file

    session = Path(args.session)
    if not (session / "session.yaml").is_file():
        raise FileFormatError(f"{session} is not a session folder (no session.yaml)")
    cal = Path(args.calibration) if args.calibration else session / "results" / "calibration.yaml"
    if not cal.is_file():
        raise FileFormatError(f"calibration {cal} does not exist; run rigcal calibrate {session} first "
                              "or give --calibration")
    if not (args.distance > 0):
        raise InputError(f"--distance {args.distance}: give a positive distance in metres")
    out = Path(args.out) if args.out else session / "results" / "report.html"
    recording = None if args.no_recording else out.with_suffix(".rrd")
    # the report takes a while (cross-validation): a path it cannot be written to is refused first
    check_output_file(out)
    if recording is not None:
        check_output_file(recording, "--out (its recording)")
    inp = build_inputs(session, cal, tolerance_items=args.tolerance, compare_path=args.compare,
                       distance_m=args.distance, cross_validation=not args.no_cross_validation)
    summary = write_report(inp, out, recording)
    v = inp.validation
    human = [f"wrote {out} ({summary['bytes'] / 1e6:.2f} MB, {len(summary['figures'])} figures)"]
    if recording:
        human.append(f"figures logged to {recording}")
    if v is not None:
        human.append(f"stage validation {'PASS' if v.passed else 'FAIL'}"
                     + (f" ({', '.join(c.name for c in v.failed)})" if v.failed else ""))
    emit(args, summary, "\n".join(human))
    return 0
