"""``rigcal calibrate``: calibrate a camera or a rig from a session, image folders or point files."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from rigcal.app.cli.points_args import add_point_arguments
    from rigcal.app.methods.registry import METHODS

    p.add_argument("input", metavar="INPUT", nargs="?",
                   help="a session folder, an image folder, an image glob, or a ROS bag (.bag, .db3, .mcap, a rosbag2 "
                   "folder) (not with --points)")
    p.add_argument("--method", default="bundle", choices=list(METHODS),
                   help="; ".join(f"{n}: {h}" for n, (_, h) in METHODS.items()))
    p.add_argument("--target", "-t", help="target YAML file or short form, e.g. chessboard:10x7:0.030 "
                   "(default: the session's target)")
    p.add_argument("--model", default="pinhole",
                   help="pinhole (k1 k2 p1 p2 k3), pinhole4, rational, fisheye, or a model name "
                   "(pinhole-opencv, kannala-brandt)")
    p.add_argument("--distortion", help="comma-separated distortion terms of pinhole-opencv, e.g. k1,k2,p1,p2")
    p.add_argument("--fix", default="", help="comma-separated parameters held at their start value")
    p.add_argument("--fix-aspect-ratio", action="store_true", help="hold fx/fy = 1 (OpenCV's CALIB_FIX_ASPECT_RATIO)")
    p.add_argument("--outliers", choices=["reject", "keep"], default="reject",
                   help="reject corners far off the fit (default), or keep all (plain least squares, as OpenCV)")
    p.add_argument("--detector", default="auto", choices=["auto", "sb", "classic", "opencv-sample"],
                   help="chessboard detector: auto (SB finder + cornerSubPix sized to the squares), sb (the SB "
                   "finder alone), classic (findChessboardCorners + cornerSubPix), opencv-sample (exactly OpenCV's "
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
    p.add_argument("--lattice-step", type=float,
                   help="generic methods: pixel lattice step of the calibrated rays (default: 1/40 of the width)")
    add_point_arguments(p)
    from rigcal.app.methods.selfcal import add_selfcal_arguments

    add_selfcal_arguments(p)


def run(args: argparse.Namespace) -> int:
    from rigcal.app.cli import emit
    from rigcal.app.methods.registry import POINT_FILE_METHODS, SELF_MATCHING_METHODS, MethodInput, run_method
    from rigcal.app.services.inputs import detect_views, find_images, human_summary, summary
    from rigcal.calib.errors import InputError
    from rigcal.calib.io.atomic import check_output_file, output_error
    from rigcal.calib.io.calibration_yaml import write_calibration
    from rigcal.calib.targets import Target, load_target
    from rigcal.calib.trace import NULL_TRACE

    if args.points:
        if args.input:
            raise InputError("give either INPUT (images or a session) or --points FILE, not both")
        if args.method not in POINT_FILE_METHODS:
            raise InputError(f"--points goes with --method {'|'.join(POINT_FILE_METHODS)}")
        from rigcal.app.cli.points_args import run_points

        return run_points(args)
    if not args.input:
        raise InputError("give INPUT (a session, an image folder or a glob), or --method tsai --points FILE")
    bag = _bag_input(args)
    views = None if bag is not None else find_images(args.input, args.left, args.right)
    session = Path(args.input) if (Path(args.input) / "session.yaml").is_file() else None
    target_spec = args.target
    if target_spec is None and session is not None:
        from rigcal.app.capture.session import Session

        target_spec = Session.open(session).target_spec
    self_matching = args.method in SELF_MATCHING_METHODS
    if bag is not None and self_matching:
        raise InputError(f"--method {args.method} reads a session's image files, not a bag; give a session folder")
    if target_spec is None and not self_matching:
        raise InputError("give the target: --target FILE.yaml or a short form such as chessboard:10x7:0.030")
    target = None if target_spec is None else (
        load_target(target_spec) if isinstance(target_spec, str)
        else Target.from_dict(target_spec, source="session.yaml target"))
    out = Path(args.out) if args.out else (
        session / "results" / "calibration.yaml" if session is not None else Path("calibration.yaml")
    )
    rec_path = args.recording or (str(session / "results" / "calibration.rrd") if session is not None else None)
    # a path that cannot take the result is refused before the calibration runs, not after
    check_output_file(out)
    if rec_path:
        check_output_file(rec_path, "--recording")
    recording = None
    if rec_path:
        from rigcal.app.output.recording import Recording

        recording = Recording(rec_path)
    try:
        trace = recording or NULL_TRACE
        if self_matching:  # the method matches the images itself
            detections, sizes = {}, {}
        elif bag is not None:
            from rigcal.app.services.inputs import detect_bag_views

            detections, sizes, bag_record = detect_bag_views(target, args.input, bag, trace=trace,
                                                             method=args.detector)
        else:
            detections, sizes = detect_views(target, views, trace=trace, method=args.detector)
        source = f"bag {args.input}" if views is None else views.source
        cal = run_method(args.method, MethodInput(args, target, detections, sizes, trace, session, source))
        if bag is not None:
            cal.extra["bag"] = bag_record
        if recording is not None:
            recording.calibration(cal, None if target is None else target.corners()[1])
    finally:
        if recording is not None:
            recording.close()
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise output_error(e, out.parent, "the calibration was not written") from None
    write_calibration(cal, out)
    result = summary(cal)
    result.update(ok=True, calibration=str(out), recording=rec_path)
    text = human_summary(cal)
    if bag is not None:
        result["bag"] = _bag_summary(bag_record)
        text += "\n" + _bag_text(bag_record)
    emit(args, result, text + f"\nwrote {out}")
    return 0


def _bag_input(args: argparse.Namespace):
    """The bag options when INPUT is a bag (None otherwise); --topics/--max-skew/--select refused elsewhere."""
    from rigcal.app.capture.frame_selection import parse_selection
    from rigcal.app.services.inputs import BagInputOptions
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
