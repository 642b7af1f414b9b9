"""The calibrate job behind ``rigcal calibrate``, the desktop program and the demos: find the
images, take the detections (stored ones reused), solve with the chosen method, write the result.

:func:`calibrate_session` takes a :class:`CalibrateOptions` and returns a
:class:`CalibrateResult`. For a session, the poses that count are those of
:func:`~rigcal.app.services.views.select_views` (gates passed, frames whole), with their stage
positions in SI; the detections the capture stored are read back when they were found with the
same target and detector method, and the poses without any are detected and stored. The
calibration records what it was solved from as a :class:`~rigcal.calib.io.calibration_yaml.SolveRecord`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from rigcal.app.capture.detections import (
    BagInputOptions,
    ImageViews,
    detect_bag_views,
    detect_views,
    find_images,
    image_size,
    session_views,
)
from rigcal.app.capture.session import Session
from rigcal.app.methods.options import BoardOptions, options_dict
from rigcal.app.methods.registry import METHODS, MethodInput, method_spec, run_method
from rigcal.app.services.views import SelectedViews, select_views, unit_of
from rigcal.calib.assess import AssessOptions, Detections, Refit, assess_calibration
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import Cancelled, InputError
from rigcal.calib.image_circle import frame_circles, set_image_circles
from rigcal.calib.io.atomic import check_output_file, output_error
from rigcal.calib.io.calibration_yaml import SolveRecord, set_solve_record, write_calibration
from rigcal.calib.io.stereo_points import stereo_points_format
from rigcal.calib.model_selection import selection_lines, selection_summary
from rigcal.calib.targets import Target, load_target
from rigcal.calib.trace import NULL_TRACE, Trace
from rigcal.calib.units import axis_kind

#: models with more parameters than this (generic ray tables) are summarised by their count
MAX_LISTED_PARAMS = 40


@dataclass(frozen=True)
class CalibrateOptions:
    """One calibration job.

    ``input``: a session folder, an image folder, an image glob or (with ``bag``) a ROS bag;
    ``left``/``right`` globs of a stereo pair inside an image folder. ``method`` a registered
    method and ``method_options`` its options dataclass (None: its defaults). ``target`` a target
    file, short form or spec mapping (None: the session's). ``detector`` the ``calib.detect``
    method. ``out`` the calibration.yaml to write (None: ``SESSION/results/calibration.yaml``,
    else ``./calibration.yaml``); ``recording`` the rerun recording (None: a session's
    ``results/calibration.rrd``, or beside ``out`` with the suffix ``.rrd`` when ``out`` is given;
    no recording otherwise; ``record=False``: none at all).
    ``known_baseline_m`` the rig's baseline as measured or specified (None: a simulated session's
    ``truth.yaml``, else no check); the result is checked against it (:func:`check_known_baseline`).
    ``verdict`` the limits of the verdict's checks (``calib/assess.py``). ``image_size`` (w, h) of
    a stereo point folder (``calib/io/stereo_points.py``) whose files do not state it.
    """

    input: str
    method: str = "bundle"
    method_options: Any = None
    target: str | dict[str, Any] | None = None
    detector: str = "auto"
    left: str | None = None
    right: str | None = None
    bag: BagInputOptions | None = None
    out: Path | None = None
    recording: Path | None = None
    record: bool = True
    points: PointsInput | None = None
    known_baseline_m: float | None = None
    verdict: AssessOptions = field(default_factory=AssessOptions)
    image_size: tuple[int, int] | None = None


@dataclass(frozen=True)
class PointsInput:
    """A point-correspondence file as the input of a point method (``--points``): its ``path``,
    ``format`` (willson, calib1, zhang, csv; None: from the name) and world length ``unit``
    (None: the format's); the sensor constants from ``sensor`` (a SENSOR.yaml; None: pixel units)
    with ``sensor_overrides`` (dx, dy, ncx, nfx) on top; ``image_size`` (width, height) when the
    files do not state it."""

    path: str
    format: str | None = None
    unit: str | None = None
    sensor: str | None = None
    sensor_overrides: dict[str, float] = field(default_factory=dict)
    image_size: tuple[int, int] | None = None


@dataclass
class CalibrateResult:
    """The calibration, its ``summary`` (the ``--json`` figures) and ``text`` (what a person
    reads), the ``files`` written (``calibration``, ``recording``), and what the method was given
    (``inputs``: detections, sizes, images), the session's ``selection`` and a bag's record."""

    calibration: Calibration
    summary: dict[str, Any]
    text: str
    files: dict[str, Path] = field(default_factory=dict)
    inputs: MethodInput | None = None
    selection: SelectedViews | None = None
    bag_record: dict[str, Any] | None = None


class _Both:
    """A trace that reports to the caller's trace and to the recording alike."""

    def __init__(self, first: Trace, second: Trace) -> None:
        self.first, self.second = first, second

    def stage(self, name: str, **data: Any) -> None:
        self.first.stage(name, **data)
        self.second.stage(name, **data)

    def scalar(self, name: str, value: float, step: int) -> None:
        self.first.scalar(name, value, step)
        self.second.scalar(name, value, step)

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.first.progress(done, total, message)
        self.second.progress(done, total, message)

    def cancelled(self) -> bool:
        return self.first.cancelled() or self.second.cancelled()


def resolve_target(spec: str | dict[str, Any] | None) -> Target | None:
    """A target file or short form through ``load_target``, a spec mapping as a Target, None as None."""
    if spec is None:
        return None
    return load_target(spec) if isinstance(spec, str) else Target.from_dict(spec, source="session.yaml target")


def calibrate_session(options: CalibrateOptions, trace: Trace | None = None) -> CalibrateResult:
    """Calibrate ``options.input`` with ``options.method``; writes calibration.yaml (and the
    recording) and returns the result. InputError for what the user must change, DetectionError
    when the target is found nowhere, Cancelled (nothing written) when ``trace`` is cancelled."""
    spec = method_spec(options.method)
    method_options = spec.default_options() if options.method_options is None else options.method_options
    if not isinstance(method_options, spec.options):
        raise InputError(f"--method {spec.name} takes {spec.options.__name__}, not {type(method_options).__name__}")
    if options.points is not None:
        if not spec.point_files:
            raise InputError(f"--points goes with --method {'|'.join(n for n, m in METHODS.items() if m.point_files)}")
        return _calibrate_points(spec.name, method_options, options, trace)
    if spec.self_matching and options.bag is not None:
        raise InputError(f"--method {spec.name} reads a session's image files, not a bag; give a session folder")
    session = Session.open(options.input) if (Path(options.input) / "session.yaml").is_file() else None
    selection = select_views(session) if session is not None else None
    views: ImageViews | None = None
    if session is not None:
        if not selection.views:
            raise InputError(f"session {session.path}: no captured pose counts ({_excluded(selection)})")
        views = session_views(session, selection.names)
    elif options.bag is None and stereo_points_format(options.input) is None:
        views = find_images(options.input, options.left, options.right)
    points = None if session is not None or options.bag is not None else stereo_points_format(options.input)
    if points is not None and (spec.self_matching or spec.point_files):
        raise InputError(f"{options.input} holds {points} corner files: calibrate it with a board method "
                         "(--method bundle or stereo)")
    target_spec = options.target if options.target is not None else (
        session.target_spec if session is not None else None)
    if target_spec is None and not spec.self_matching and points is None:
        raise InputError("give the target: --target FILE.yaml or a short form such as chessboard:10x7:0.030")
    target = resolve_target(target_spec)
    out = Path(options.out) if options.out else (
        session.path / "results" / "calibration.yaml" if session is not None else Path("calibration.yaml"))
    rec_path = None
    if options.record:
        # a calibration written elsewhere (--out) takes its recording along: the session's own
        # results/calibration.rrd belongs to the session's calibration.yaml
        rec_path = Path(options.recording) if options.recording else (
            None if session is None else out.with_suffix(".rrd") if options.out
            else session.path / "results" / "calibration.rrd")
    known = _known_baseline(options, session)
    # a path that cannot take the result is refused before the calibration runs, not after
    check_output_file(out)
    if rec_path is not None:
        check_output_file(rec_path, "--recording")
    recording = _open_recording(rec_path)
    outer = trace if trace is not None else NULL_TRACE
    bag_record = None
    try:
        run_trace = _tee(trace, recording)
        if spec.self_matching:  # the method matches the images itself: it needs only their sizes
            detections = {}
            sizes = {cam: image_size(next(iter(files.values()))) for cam, files in views.files.items() if files}
        elif points is not None:  # the corners are given: the board points come with them
            detections, sizes = _stereo_points(options)
        elif options.bag is not None:
            detections, sizes, bag_record = detect_bag_views(target, options.input, options.bag, trace=run_trace,
                                                             method=options.detector)
        else:
            detections, sizes = detect_views(target, views, trace=run_trace, method=options.detector)
        stage_si, kinds = _stage_positions(selection)
        source = (f"{points} corners {options.input}" if points is not None else f"bag {options.input}"
                  if views is None else views.source)
        inp = MethodInput(method_options, target, detections, sizes, run_trace, session.path if session else None,
                          source, views, stage_si=stage_si, axis_kinds=kinds)
        cal = run_method(spec.name, inp)
        if views is not None:  # a circular fisheye's lit disc bounds the verdict's whole-image figures
            set_image_circles(cal, frame_circles(views.files))
        rejected = rejected_corners(detections)
        if rejected:
            cal.extra["rejected_corners"] = rejected
        if bag_record is not None:
            cal.extra["bag"] = bag_record
        run_trace.progress(0, 1, "verdict: fit, uncertainty over the image, cross-validation")
        cal.verdict = assess_calibration(cal, detections or None, options.verdict,
                                         refit=_board_refit(cal, sizes) if isinstance(method_options, BoardOptions)
                                         else None)
        run_trace.stage("verdict", **cal.verdict.to_dict())
        run_trace.progress(1, 1, "verdict: " + cal.verdict.status)
        if recording is not None:
            recording.calibration(cal, None if target is None else target.corners()[1])
    finally:
        if recording is not None:
            recording.close()
    if outer.cancelled():
        raise Cancelled("the calibration was cancelled; nothing was written")
    set_solve_record(cal, _record(spec.name, method_options, options, target, session, views, detections))
    files = _write(cal, out, rec_path)
    figures, text = summary(cal), human_summary(cal)
    check = check_known_baseline(cal, *known, target=target)
    if check is not None:
        figures["known_baseline"] = check
        text += "\n  " + known_baseline_text(check)
    return CalibrateResult(cal, figures, text, files, inp, selection, bag_record)


def _stereo_points(options: CalibrateOptions) -> tuple[dict[str, dict[str, Any]], dict[str, tuple[int, int]]]:
    """The detections and image sizes of a stereo point folder (its sizes from ``image_size``
    when the files do not state them)."""
    from rigcal.calib.io.stereo_points import read_stereo_points

    sp = read_stereo_points(options.input)
    size = options.image_size or sp.image_size
    if size is None:
        raise InputError(f"{options.input}: the corner files do not state the image size; give --image-size WxH")
    return sp.detections, {cam: tuple(size) for cam in sp.detections}


def _board_refit(cal: Calibration, sizes: dict[str, tuple[int, int]]) -> Refit:
    """The board methods' refit of a subset of views, with the model and options ``cal`` was solved
    with (the model a data-driven choice settled on, not a new choice): the verdict's halves."""
    from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig

    known = {f.name for f in fields(CalibrationOptions)}
    opts = CalibrationOptions(**{k: v for k, v in cal.solve.items() if k in known})
    cams = list(cal.cameras)

    def refit(sub: Detections) -> Calibration:
        return calibrate_rig({c: sub[c] for c in cams if c in sub}, sizes, opts)

    return refit


#: a baseline further than this (relative) from the known one is reported as a disagreement
KNOWN_BASELINE_TOLERANCE = 0.02


def _known_baseline(options: CalibrateOptions, session: Session | None) -> tuple[float | None, str]:
    """The rig's known baseline (m) and where it comes from: ``--known-baseline``, else the
    ``nominal_baseline_m`` the session's plan states, else a simulated session's ``truth.yaml``
    (``rig.baseline_m``), else (None, "")."""
    if options.known_baseline_m is not None:
        if not options.known_baseline_m > 0:
            raise InputError(f"--known-baseline must be a length in metres > 0, got {options.known_baseline_m}")
        return float(options.known_baseline_m), "--known-baseline"
    from rigcal.app.capture.plan import nominal_baseline

    nominal = None if session is None else nominal_baseline(session.meta.get("plan"))
    if nominal is not None:
        return nominal, "the plan's nominal_baseline_m"
    if session is None or not session.truth_path.is_file():
        return None, ""
    from rigcal.calib.io.yamlsafe import load_yaml, read_text

    truth = load_yaml(read_text(session.truth_path), str(session.truth_path))
    rig = truth.get("rig") if isinstance(truth, dict) else None
    value = rig.get("baseline_m") if isinstance(rig, dict) else None
    if not isinstance(value, (int, float)) or not value > 0:
        return None, ""
    return float(value), "truth.yaml"


def check_known_baseline(cal: Calibration, known_m: float | None, source: str,
                         target: Target | None = None) -> dict[str, Any] | None:
    """The estimated baseline against a known one: ``{"known_m", "estimated_m", "ratio", "source",
    "ok", "message"}`` (``ok`` within :data:`KNOWN_BASELINE_TOLERANCE`); None when either is missing.
    A target's scale error scales every length, so a ratio away from 1 points at the square size;
    with ``target`` the message gives the square size the known baseline implies."""
    if known_m is None or cal.baseline_m is None:
        return None
    ratio = float(cal.baseline_m) / known_m
    ok = abs(ratio - 1.0) <= KNOWN_BASELINE_TOLERANCE
    if ok:
        message = (f"baseline agrees with the known {known_m * 1e3:.3f} mm ({source}) "
                   f"within {KNOWN_BASELINE_TOLERANCE:.0%}: ratio {ratio:.4f}")
    else:
        square = getattr(target, "square", None)
        implied = (f"the squares measure about {square / ratio * 1e3:.2f} mm, not the {square * 1e3:.2f} mm given"
                   if isinstance(square, float) else f"the true square is {1 / ratio:.4f} x the one given")
        message = (f"warning: baseline {cal.baseline_m * 1e3:.3f} mm disagrees with the known {known_m * 1e3:.3f} mm "
                   f"({source}) by {abs(ratio - 1.0):.1%} (ratio {ratio:.4f}): the board's square size is probably "
                   f"wrong: every length scales with it, and {implied}; measure the printed board and give "
                   "it with --target")
    return {"known_m": known_m, "estimated_m": float(cal.baseline_m), "ratio": ratio, "source": source,
            "ok": ok, "message": message}


def known_baseline_text(check: dict[str, Any]) -> str:
    """The known-baseline check as one line."""
    return str(check["message"])


def _open_recording(path: Path | None) -> Any:
    """The rerun recording at ``path`` (None: none)."""
    if path is None:
        return None
    from rigcal.app.output.recording import Recording

    return Recording(path)


def _tee(trace: Trace | None, recording: Any) -> Trace:
    """The trace a solver reports to: the caller's, the recording's, or both."""
    if recording is None:
        return trace if trace is not None else NULL_TRACE
    return recording if trace is None else _Both(trace, recording)


def _write(cal: Calibration, out: Path, recording: Path | None) -> dict[str, Path]:
    """Write calibration.yaml at ``out``; the files of the result."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise output_error(e, out.parent, "the calibration was not written") from None
    write_calibration(cal, out)
    return {"calibration": out} | ({"recording": recording} if recording is not None else {})


def _calibrate_points(method: str, method_options: Any, options: CalibrateOptions,
                      trace: Trace | None) -> CalibrateResult:
    """A point method on a point-correspondence file (seed 000 §10.2–10.4)."""
    import dataclasses

    from rigcal.calib.io.points import read_points, read_sensor
    from rigcal.calib.point_methods import calibrate_points
    from rigcal.calib.tsai import Sensor

    pin = options.points
    pts = read_points(pin.path, pin.format, unit=pin.unit)
    sensor = read_sensor(pin.sensor) if pin.sensor else Sensor()
    if pin.sensor_overrides:
        sensor = dataclasses.replace(sensor, **pin.sensor_overrides)
    size = pin.image_size or sensor.image_size or pts.image_size
    out = Path(options.out) if options.out else Path("calibration.yaml")
    rec_path = Path(options.recording) if options.record and options.recording else None
    check_output_file(out)
    if rec_path is not None:
        check_output_file(rec_path, "--recording")
    recording = _open_recording(rec_path)
    try:
        run_trace = _tee(trace, recording)
        cal = calibrate_points(method, pts.views, size, sensor, fix_center=method_options.fix_center,
                               start=method_options.start, focal_length=method_options.focal_length, trace=run_trace)
        # the method names its views in the order of the file's
        names = [v.name for v in cal.views] if len(cal.views) == len(pts.views) else list(range(len(pts.views)))
        cal.verdict = assess_calibration(
            cal, {"cam0": {n: PointView(p, q) for n, (p, q) in zip(names, pts.views)}}, options.verdict)
        if recording is not None:
            recording.calibration(cal)
    finally:
        if recording is not None:
            recording.close()
    cal.solve.update(points=str(pts.source), points_format=pts.format)
    set_solve_record(cal, SolveRecord(method=method, options=options_dict(method_options), input=str(pts.source),
                                      views=tuple(str(i) for i in range(len(pts.views)))))
    return CalibrateResult(cal, points_summary(cal), points_text(cal), _write(cal, out, rec_path))


@dataclass(frozen=True)
class PointView:
    """One view of a point file as the verdict reads detections: world points ``p_board`` (N, 3)
    metres and their pixels ``q`` (N, 2)."""

    p_board: Any
    q: Any


def points_summary(cal: Calibration) -> dict[str, Any]:
    """The ``--json`` figures of a point method: the one camera's model, intrinsics and σ, the
    residuals, and the method's notes (pinhole equivalent, limitation, origin moved, conversion)."""
    cam = cal.cameras["cam0"]
    out = {"method": cal.method, "model": cam.model.name, "intrinsics": cam.model.params_dict(), "sigma": cam.sigma,
           "rms_px": cal.residuals.rms_px, "views": cal.residuals.views, "points": cal.residuals.points}
    for key in ("pinhole_equivalent", "limitation", "origin_moved", "conversion_max_px"):
        if key in cal.extra:
            out[key] = cal.extra[key]
    if "opencv_conversion" in cal.extra:
        out["conversion_max_px"] = cal.extra["opencv_conversion"]["max_diff_px"]
    out.update(verdict_summary(cal))
    return out


def points_text(cal: Calibration) -> str:
    cam = cal.cameras["cam0"]
    vals = ", ".join(f"{k} {v:.6g}" for k, v in cam.model.params_dict().items())
    text = (f"{cal.method}: {cam.model.name} {vals}; RMS {cal.residuals.rms_px:.4f} px over "
            f"{cal.residuals.points} points in {cal.residuals.views} view(s)")
    if "limitation" in cal.extra:
        text += f"\nnote: {cal.extra['limitation']}"
    if any(cal.extra.get("origin_moved", [])):
        text += ("\nnote: the world origin was moved out of view for Tsai's linear step (a condition of "
                 "Tsai's method: Tsai 1987; Jain, Kasturi & Schunck, Machine Vision 1995, §10.2)")
    return text + "\n" + verdict_text(cal)


def _excluded(selection: SelectedViews) -> str:
    return "; ".join(f"{k}: {v}" for k, v in selection.excluded.items()) or "none captured"


def _stage_positions(selection: SelectedViews | None) -> tuple[dict[str, dict[str, float]], dict[str, str]]:
    """Commanded stage positions of the counted views in SI, and each axis' kind."""
    if selection is None:
        return {}, {}
    stage_si = {v.name: dict(v.commanded_si) for v in selection.views if v.commanded_si}
    axes = {a for pos in stage_si.values() for a in pos}
    return stage_si, {a: axis_kind(unit_of(a, selection.units)) for a in axes}


def _record(method: str, method_options: Any, options: CalibrateOptions, target: Target | None,
            session: Session | None, views: ImageViews | None, detections: dict[str, Any]) -> SolveRecord:
    from rigcal.app import __version__

    if views is not None:
        names = sorted({v for files in views.files.values() for v in files}, key=lambda n: (len(n), n))
    else:
        names = sorted({v for dets in detections.values() for v in dets}, key=lambda n: (len(n), n))
    detector = None if not detections else {"method": options.detector, "version": __version__}
    return SolveRecord(method=method, options=options_dict(method_options), detector=detector,
                       target=None if target is None else target.to_dict(),
                       input=str(session.path) if session is not None else options.input, views=tuple(names))


def rejected_corners(detections: dict[str, Any]) -> dict[str, dict[str, list[int]]]:
    """camera -> view -> ids of the corners the detector's grid check dropped (``Detection.rejected``),
    for the views that had any."""
    out: dict[str, dict[str, list[int]]] = {}
    for cam, views in (detections or {}).items():
        for view, det in views.items():
            ids = [int(i) for i in getattr(det, "rejected", ())]
            if ids:
                out.setdefault(cam, {})[view] = ids
    return out


def summary(cal: Calibration) -> dict[str, Any]:
    """The figures a script wants from a calibration (the ``--json`` object)."""
    out: dict[str, Any] = {
        "method": cal.method,
        "rms_px": cal.residuals.rms_px,
        "views": cal.residuals.views,
        "points": cal.residuals.points,
        "outliers": cal.residuals.outliers,
        "cameras": {},
    }
    for name, cam in cal.cameras.items():
        entry: dict[str, Any] = {"model": cam.model.name, "rms_px": cam.rms_px}
        if len(cam.model.param_names) <= MAX_LISTED_PARAMS:
            entry.update(params=cam.model.params_dict(), sigma=cam.sigma)
        else:  # a ray table: thousands of values belong in the file, not the summary
            entry["parameters"] = len(cam.model.param_names)
        out["cameras"][name] = entry
    if cal.baseline_m is not None:
        out["baseline_m"] = cal.baseline_m
    if isinstance(cal.extra.get("chain"), dict):
        out["chain"] = cal.extra["chain"]
    if cal.extra.get("skipped_views"):
        out["skipped_views"] = list(cal.extra["skipped_views"])
    if cal.extra.get("rejected_corners"):
        named = cal.extra["rejected_corners"]
        out["rejected_corners"] = {"count": sum(len(ids) for views in named.values() for ids in views.values()),
                                   "cameras": named}
    selection = selection_summary(cal)  # --model auto: the chosen model and every candidate's score
    if selection is not None:
        out["model_selection"] = selection
    out.update(verdict_summary(cal))
    return out


def verdict_summary(cal: Calibration) -> dict[str, Any]:
    """``ok`` (the verdict passed) and the verdict's dict, for ``--json``: a calibration without a
    verdict is not ok."""
    if cal.verdict is None:
        return {"ok": False, "verdict": None}
    return {"ok": cal.verdict.passed, "verdict": cal.verdict.to_dict()}


def verdict_text(cal: Calibration) -> str:
    """The verdict as the printout shows it: the one line, then the checks' table."""
    if cal.verdict is None:
        return "NOT TRUSTWORTHY: no verdict was made of this calibration"
    table = cal.verdict.table()
    return cal.verdict.line() + ("\n" + "\n".join("  " + row for row in table.splitlines()) if table else "")


def human_summary(cal: Calibration) -> str:
    """The calibration as a person reads it: RMS, parameters ± σ, baseline, the worst rejected corners."""
    lines = [f"{cal.method}: rms {cal.residuals.rms_px:.4f} px, {cal.residuals.views} views, "
             f"{cal.residuals.points} corners, {cal.residuals.outliers} outliers rejected"]
    for name, cam in cal.cameras.items():
        if len(cam.model.param_names) > MAX_LISTED_PARAMS:
            ps = f"{len(cam.model.param_names)} parameters (see the file)"
        else:
            ps = "  ".join(
                f"{n} {v:.6g} ± {cam.sigma.get(n, float('nan')):.2g}" for n, v in cam.model.params_dict().items()
            )
        lines.append(f"  {name} ({cam.model.name}, rms {cam.rms_px:.4f} px): {ps}")
    if cal.baseline_m is not None:
        lines.append(f"  baseline {cal.baseline_m * 1000:.3f} mm")
    if isinstance(cal.extra.get("chain"), dict):  # selfcal: the named chain and the stages that ran
        lines.append("  " + cal.extra["chain"]["text"])
    if cal.outliers:
        worst = sorted(cal.outliers, key=lambda o: -o.residual_px)[:8]
        lines.append("  rejected corners (view/camera/id: px): " + ", ".join(
            f"{o.view}/{o.camera}/{o.corner_id}: {o.residual_px:.2f}" for o in worst
        ) + (" …" if len(cal.outliers) > 8 else ""))
    named = cal.extra.get("rejected_corners") or {}
    if named:
        listed = [f"{cam}/{view}: {' '.join(map(str, ids))}"
                  for cam, views in named.items() for view, ids in views.items()]
        count = sum(len(ids) for views in named.values() for ids in views.values())
        lines.append(f"  {count} corners found but dropped by the grid check (not where their neighbours put them; "
                     "camera/view: ids): " + ", ".join(listed[:8]) + (" …" if len(listed) > 8 else ""))
    for s in cal.extra.get("skipped_views") or []:  # views the start could not use, and why
        lines.append(f"  view {s['view']} of {s['camera']} left out: {s['reason']}")
    lines += ["  " + line for line in selection_lines(cal)]
    lines.append(verdict_text(cal))
    return "\n".join(lines)
