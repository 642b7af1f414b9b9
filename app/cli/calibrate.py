"""``rigcal calibrate``: calibrate a camera or a rig from a session, image folders or point files."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rigcal.app.capture.detections import BagInputOptions
    from rigcal.app.services.calibrate import CalibrateOptions
    from rigcal.calib.assess import AssessOptions


#: shown at the end of ``rigcal calibrate --help``
EXAMPLES = (
    "rigcal calibrate demo-session",
    "rigcal calibrate demo-session --method stereo --json",
    "rigcal calibrate images/ --target chessboard:10x7:0.030 --method tsai",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from rigcal.app.methods.registry import METHODS, add_method_arguments

    p.add_argument("input", metavar="INPUT", nargs="?",
                   help="a session folder, an image folder, an image glob, a ROS bag (.bag, .db3, .mcap, a rosbag2 "
                   "folder), or a folder of stereo corner files (OpenCV's left.xml/right.xml/object.xml, NiftyCal's "
                   "Left/ Right/ chessboard_*.txt or Left/RightImagePoints.xml; with --image-size) (not with --points)")
    p.add_argument("--method", default="bundle", choices=list(METHODS),
                   help="; ".join(f"{n}: {s.help}" for n, s in METHODS.items()))
    p.add_argument("--target", "-t", help="target YAML file or short form, e.g. chessboard:10x7:0.030 "
                   "(default: the session's target)")
    p.add_argument("--detector", default="auto", choices=["auto", "sb", "classic", "opencv-sample"],
                   help="chessboard detector: auto (the classic finder + cornerSubPix sized to the squares where the "
                   "grid check verifies it, else the SB finder + the same refinement), sb (the SB finder alone), "
                   "classic (findChessboardCorners + cornerSubPix), opencv-sample (exactly OpenCV's "
                   "calibration sample, to reproduce its results)")
    p.add_argument("--left", help="glob of the left camera's images inside INPUT (stereo)")
    p.add_argument("--right", help="glob of the right camera's images inside INPUT (stereo)")
    p.add_argument("--topics", help="a bag's image topics, one per camera, left first, e.g. "
                   "/left/image_raw,/right/image_raw (default: the bag's one image topic)")
    p.add_argument("--max-skew", type=float, help="a bag: largest header-stamp difference within a stereo pair, "
                   "seconds (default 0.010); frames without a partner are dropped and counted")
    p.add_argument("--select", help="a bag: which frame sets become views: motion[:PX] (the target moved PX pixels "
                   "since the last kept view; default, PX 1%% of the diagonal), time:S (S seconds apart), "
                   "motion:PX,time:S, or all")
    p.add_argument("--out", "-o", help="calibration.yaml to write (default: SESSION/results/calibration.yaml, "
                   "or ./calibration.yaml)")
    p.add_argument("--recording", help="rerun recording to write (default: SESSION/results/calibration.rrd)")
    p.add_argument("--uncertainty-limit", type=float, default=0.5, metavar="PX",
                   help="the verdict's limit on the projection σ anywhere in the image, px (default 0.5): a "
                   "calibration whose uncertainty exceeds it somewhere is NOT TRUSTWORTHY (exit 1)")
    add_method_arguments(p)
    from rigcal.app.output.progress import add_progress_argument

    add_progress_argument(p)


def verdict_options(args: argparse.Namespace) -> AssessOptions:
    """The verdict's limits of the command line's arguments."""
    from rigcal.calib.assess import AssessOptions
    from rigcal.calib.errors import InputError

    limit = getattr(args, "uncertainty_limit", 0.5)
    if not (limit > 0):
        raise InputError(f"--uncertainty-limit must be a positive number of pixels, got {limit}")
    return AssessOptions(uncertainty_limit_px=float(limit))


def calibrate_options(args: argparse.Namespace) -> CalibrateOptions:
    """The calibrate service's options of the command line's arguments (the method's own through its spec)."""
    from rigcal.app.methods.registry import method_spec
    from rigcal.app.services.calibrate import CalibrateOptions

    spec = method_spec(args.method)
    return CalibrateOptions(input=args.input, method=spec.name, method_options=spec.options_from_args(args),
                            target=args.target, detector=args.detector, left=args.left, right=args.right,
                            bag=_bag_input(args), out=Path(args.out) if args.out else None,
                            recording=Path(args.recording) if args.recording else None,
                            known_baseline_m=args.known_baseline, verdict=verdict_options(args),
                            image_size=_size(args))


def run(args: argparse.Namespace) -> int:
    from rigcal.app.cli import emit
    from rigcal.app.services.calibrate import calibrate_session
    from rigcal.calib.errors import InputError

    if args.points:
        if args.input:
            raise InputError("give either INPUT (images or a session) or --points FILE, not both")
        from rigcal.app.cli.points_args import run_points

        return run_points(args)
    if not args.input:
        raise InputError("give INPUT (a session, an image folder or a glob), or --method tsai --points FILE")
    from rigcal.app.output.progress import progress_trace

    result = calibrate_session(calibrate_options(args), progress_trace(args))
    out = result.files["calibration"]
    rec = result.files.get("recording")
    summary = dict(result.summary)
    summary.update(calibration=str(out), recording=None if rec is None else str(rec))
    text = result.text
    if result.selection is not None and result.selection.excluded:
        summary["excluded"] = {str(k): v for k, v in result.selection.excluded.items()}
        text += f"\n  {len(result.selection.excluded)} pose(s) left out: " + "; ".join(
            f"{k} {v}" for k, v in result.selection.excluded.items())
    if result.bag_record is not None:
        summary["bag"] = _bag_summary(result.bag_record)
        text += "\n" + _bag_text(result.bag_record)
    passed = bool(summary.get("ok"))
    emit(args, summary, text + f"\nwrote {out}" + ("" if passed else " (marked verdict: fail)"))
    # the result is written either way; the exit status is the verdict's
    return 0 if passed else 1


def _size(args: argparse.Namespace) -> tuple[int, int] | None:
    from rigcal.app.cli.points_args import parse_image_size

    return parse_image_size(getattr(args, "image_size", None))


def _bag_input(args: argparse.Namespace) -> BagInputOptions | None:
    """The bag options when INPUT is a bag (None otherwise); --topics/--max-skew/--select refused elsewhere."""
    from rigcal.app.capture.detections import BagInputOptions
    from rigcal.app.capture.frame_selection import parse_selection
    from rigcal.calib.errors import InputError
    from rigcal.drivers.bag import DEFAULT_MAX_SKEW_S, is_bag

    if not is_bag(args.input):
        given = [o for o, v in (("--topics", args.topics), ("--max-skew", args.max_skew), ("--select", args.select))
                 if v is not None]
        if given:
            raise InputError(f"{', '.join(given)} go with a ROS bag INPUT (.bag, .db3, .mcap); {args.input} is not one")
        return None
    if args.left or args.right:
        raise InputError("a bag's cameras are its topics: give --topics LEFT,RIGHT instead of --left/--right")
    skew = DEFAULT_MAX_SKEW_S if args.max_skew is None else args.max_skew
    if not skew >= 0:
        raise InputError(f"--max-skew must be a number of seconds >= 0, got {args.max_skew}")
    topics = tuple(t.strip() for t in args.topics.split(",") if t.strip()) if args.topics else None
    return BagInputOptions(topics=topics, max_skew_s=skew, selection=parse_selection(args.select))


def _bag_summary(record: dict) -> dict:
    """The bag figures of the ``--json`` object (the kept views' list stays in the file's extra)."""
    sel = record["selection"]
    return {k: record[k] for k in ("file", "topics", "messages", "matched", "unmatched", "stamp_source")} | {
        "select": sel["rule"], "kept": sel["kept"], "dropped": sel["dropped"],
        "dropped_fraction": sel["dropped_fraction"]}


def _bag_text(record: dict) -> str:
    sel = record["selection"]
    unmatched = ", ".join(f"{t} {n}" for t, n in record["unmatched"].items())
    dropped = ", ".join(f"{n} {why.replace('_', ' ')}" for why, n in sel["dropped"].items() if n) or "none"
    return (f"  bag: {record['matched']} frame sets matched (unmatched: {unmatched}); selection {sel['rule']} kept "
            f"{sel['kept']} of {sel['offered']} (dropped: {dropped})")
