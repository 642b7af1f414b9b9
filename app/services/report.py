"""The report: gather what ``report.html`` shows from a session and its calibration, render it,
and log its figures to a rerun recording.

:func:`gather_report` reads the calibration, validates the stage motion through the validate
service (``validate_session``: the poses that count, the plan's tolerances, SI units), takes the
corners the capture stored (``app/capture/detections.py``: no image is detected again when the
session holds them), cross-validates by halves, computes the projection uncertainty and the
difference to another calibration. Parts that cannot be computed are stated as such in the
report. :func:`write_report` renders the page (``app/output/report``) and the recording.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.app.capture.session import Session
from rigcal.app.output.report import ReportInputs, write_html
from rigcal.app.output.report.verdicts import SessionVerdict, report_verdict
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import FileFormatError, InputError, RigcalError
from rigcal.calib.rig_from_boards import CalibrationOptions
from rigcal.calib.trace import NULL_TRACE, Trace
from rigcal.calib.validate import ValidationReport


@dataclass(frozen=True)
class ReportOptions:
    """What to report. ``session``: the session folder (None: a calibration alone, without
    frames, validation or cross-validation); ``calibration``: its calibration.yaml (default
    ``SESSION/results/calibration.yaml``); ``out``: the page (default
    ``SESSION/results/report.html``); ``compare``: another calibration of the same cameras, whose
    projection difference is shown; ``distance_m``: distance of the rig-frame points whose
    projection uncertainty is reported (metres); ``tolerances``: stage validation overrides by
    the names people write; ``cross_validation``: calibrate the two halves; ``record``: write the
    figures to ``<out>.rrd``; ``grid_step_px``: the pixel grid of the heatmaps."""

    session: str | Path | None
    calibration: str | Path | None = None
    out: str | Path | None = None
    compare: str | Path | None = None
    distance_m: float = 1.0
    tolerances: Mapping[str, Any] = field(default_factory=dict)
    tolerance_source: str = "tolerances"
    cross_validation: bool = True
    record: bool = True
    grid_step_px: float = 16.0


@dataclass
class ReportResult:
    """A written report: the page, its recording (or None), its figures' names, its size, and
    what it shows (``inputs``)."""

    path: Path
    recording: Path | None
    figures: list[str]
    bytes: int
    inputs: ReportInputs

    @property
    def validation(self) -> ValidationReport | None:
        return self.inputs.validation

    @property
    def verdict(self) -> SessionVerdict:
        """The report's badge and line: the calibration's verdict with the stage validation."""
        return report_verdict(self.inputs)

    def to_dict(self) -> dict[str, Any]:
        """``ok`` is the badge: a report of a result that cannot be vouched for is not ok."""
        v = self.verdict
        return {"ok": v.passed, "report": str(self.path), "figures": list(self.figures), "bytes": self.bytes,
                "recording": str(self.recording) if self.recording else None, "verdict": v.to_dict(),
                **self.inputs.summary()}


def calibration_path(options: ReportOptions) -> Path:
    """The calibration to report; refuses a session folder without session.yaml, a missing
    calibration and a distance that is not positive."""
    session = Path(options.session) if options.session is not None else None
    if session is not None and not (session / "session.yaml").is_file():
        raise FileFormatError(f"{session} is not a session folder (no session.yaml)")
    if options.calibration is not None:
        cal = Path(options.calibration)
    elif session is not None:
        cal = session / "results" / "calibration.yaml"
    else:
        raise InputError("a report needs a session or a calibration")
    if not cal.is_file():
        raise FileFormatError(f"calibration {cal} does not exist; run rigcal calibrate {session} first "
                              "or give --calibration")
    if not (options.distance_m > 0):
        raise InputError(f"--distance {options.distance_m}: give a positive distance in metres")
    return cal


def output_paths(options: ReportOptions, calibration: Path) -> tuple[Path, Path | None]:
    """The page and its recording (None without ``record``), refused when they cannot be
    written: before the work, which takes a while (cross-validation)."""
    from rigcal.calib.io.atomic import check_output_file

    if options.out is not None:
        out = Path(options.out)
    elif options.session is not None:
        out = Path(options.session) / "results" / "report.html"
    else:
        out = calibration.with_name("report.html")
    recording = out.with_suffix(".rrd") if options.record else None
    check_output_file(out)
    if recording is not None:
        check_output_file(recording, "--out (its recording)")
    return out, recording


def write_report(options: ReportOptions, trace: Trace | None = None) -> ReportResult:
    """Gather, render and write the report of ``options``; ``trace`` gets the progress."""
    from rigcal.app.output.recording import log_report

    out, recording = output_paths(options, calibration_path(options))
    inp = gather_report(options, trace)
    page, figures = write_html(inp, out)
    if recording is not None:
        log_report(recording, figures, inp)
    return ReportResult(out, recording, [f.name for f in figures], len(page.encode("utf-8")), inp)


def gather_report(options: ReportOptions, trace: Trace | None = None,
                  detections: dict[str, dict[str, Any]] | None = None) -> ReportInputs:
    """Everything the report shows, as plain data. ``detections`` (camera -> view -> Detection)
    replace the session's stored ones (tests, callers that hold them)."""
    from rigcal.app import __version__
    from rigcal.calib.assess import verdict_sigma
    from rigcal.calib.compare import PixelGrid, coverage_mask, projection_difference
    from rigcal.calib.io.calibration_yaml import read_calibration
    from rigcal.calib.validate import cross_validate, observed_pixels

    tr = trace if trace is not None else NULL_TRACE
    cal_path = calibration_path(options)
    cal = read_calibration(cal_path)
    step = options.grid_step_px
    inp = ReportInputs(title="Calibration report", calibration=cal, calibration_path=cal_path,
                       distance_m=options.distance_m, software=f"rigcal {__version__}",
                       created=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"))
    if options.session is not None:
        session = Session.open(Path(options.session))
        inp.session_meta, inp.session_path = dict(session.meta), session.path
        inp.title = f"Calibration report: {session.path.name}"
        tr.progress(0, 4, "validating the stage motion")
        _validate(inp, options, cal_path)
        if detections is None and inp.target is not None:
            tr.progress(1, 4, "reading the stored detections")
            detections = session_detections(session, inp.target, tr)
    elif isinstance(cal.solve.get("target"), dict):
        from rigcal.calib.targets import load_target

        inp.target = load_target(cal.solve["target"])
    inp.detections = detections
    regions: dict[str, np.ndarray] = {}
    for cam, cr in cal.cameras.items():
        grid = PixelGrid.over(cr.model.image_size, step)
        if detections and cam in detections and len(observed_pixels(detections[cam])) >= 3:
            regions[cam] = coverage_mask(observed_pixels(detections[cam]), grid)
    tr.progress(2, 4, "projection uncertainty")
    try:  # the σ the verdict judged: on its grid, at its distance, the reference model's beside
        inp.uncertainty = {c: verdict_sigma(cal, c) for c in cal.cameras}
        inp.uncertainty_rig = {c: verdict_sigma(cal, c, mode="rig", distance_m=options.distance_m)
                               for c in cal.cameras}
        inp.uncertainty_seen = {}
        for c, u in inp.uncertainty.items():
            if detections and c in detections and len(observed_pixels(detections[c])) >= 3:
                inp.uncertainty_seen[c] = coverage_mask(observed_pixels(detections[c]), u.grid)
    except InputError as e:
        inp.uncertainty, inp.uncertainty_error = None, str(e)
    tr.progress(3, 4, "cross-validation")
    if options.cross_validation and detections:
        sizes = {c: tuple(cal.cameras[c].model.image_size) for c in detections if c in cal.cameras}
        try:
            inp.cross = cross_validate({c: detections[c] for c in sizes}, sizes, options_from_solve(cal.solve),
                                       grid_step_px=step)
        except RigcalError as e:
            inp.cross_error = str(e)
    elif not detections:
        inp.cross_error = "no detections (give a session with its frames)"
    if inp.validation is not None and inp.validation.turntable is not None and detections:
        inp.stage_fit = stage_fit(cal, detections, inp.validation)
    if options.compare is not None:
        other = read_comparison(Path(options.compare))
        inp.comparison_path = Path(options.compare)
        inp.comparison = {cam: projection_difference(cr.model, other.cameras[cam].model, grid_step_px=step,
                                                     region=regions.get(cam))
                          for cam, cr in cal.cameras.items() if cam in other.cameras}
    tr.progress(4, 4, "done")
    return inp


def read_comparison(path: Path) -> Calibration:
    """The calibration ``--compare`` names: a calibration.yaml, rigcal's own ``truth.yaml`` of a
    simulated session (the true rig, with the stage and target beside it), or another format."""
    from rigcal.calib.io.calibration_yaml import calibration_from_dict, read_calibration
    from rigcal.calib.io.formats import detect_format, read_any
    from rigcal.calib.io.yamlsafe import load_yaml, read_text

    if detect_format(path) != "rigcal":
        return read_any(path)[0]
    d = load_yaml(read_text(path), str(path))
    if not (isinstance(d, dict) and d.get("method") == "truth"):
        return read_calibration(path)
    # the truth has no residuals (nothing was solved) and holds the stage and target beside the rig
    d = {**d, "residuals": d.get("residuals") or {"rms_px": None, "views": 0, "points": 0}}
    try:
        return calibration_from_dict(d, strict=False)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


def _validate(inp: ReportInputs, options: ReportOptions, cal_path: Path) -> None:
    """The stage validation and the target, through the validate service; what stops it is kept
    as ``validation_error`` (the page states it)."""
    from rigcal.app.services.validate import ValidateOptions, validate_session, validation_target

    try:
        v = validate_session(ValidateOptions(options.session, cal_path, dict(options.tolerances),
                                             options.tolerance_source))
    except InputError as e:
        inp.validation_error = str(e)
        try:
            inp.target = validation_target(Session.open(Path(options.session)), inp.calibration)
        except InputError as e2:
            inp.validation_error = f"{e}; {e2}"
        return
    inp.validation, inp.target = v.report, v.target


def session_detections(session: Session, target: Any, trace: Trace = NULL_TRACE) -> dict[str, dict[str, Any]]:
    """The session's corners per camera and view (pose index as text): those the capture or an
    earlier job stored, detected (and stored) only where none fit ``target``."""
    from rigcal.app.capture.detections import detect_views, session_views

    detections, _sizes = detect_views(target, session_views(session), trace=trace)
    return detections


def options_from_solve(solve: dict[str, Any]) -> CalibrationOptions:
    """The options a calibration was solved with (``Calibration.solve``), to solve parts again."""
    keys = ("model", "model_options", "fix", "fix_aspect_ratio", "aspect_ratio", "outliers", "outlier_k")
    return CalibrationOptions(**{k: solve[k] for k in keys if k in solve})


def stage_fit(cal: Calibration, detections: dict[str, dict[str, Any]], v: ValidationReport) -> dict[str, Any] | None:
    """The turntable axis fitted with the board poses tied to the commanded angles (the
    stage-to-rig fit of ``calib/handeye.py``, cameras held): its σ and reprojection RMS. A stage
    that turns other than commanded shows here as an RMS well above the calibration's."""
    from rigcal.calib.bundle import BoardObservation
    from rigcal.calib.handeye import fit_stage_axis
    from rigcal.calib.turntable import axis_angle_error_rad

    tv = v.turntable
    index = {n: i for i, n in enumerate(v.views)}
    poses = {view.name: view.T_rig_board for view in cal.views}
    obs = [BoardObservation(c, index[k], d.ids, d.q, d.p_board) for c in detections if c in cal.cameras
           for k, d in detections[c].items() if k in index and len(d.ids)]
    try:
        ax = fit_stage_axis({c: cr.model for c, cr in cal.cameras.items()},
                            {c: cr.T_rig_cam for c, cr in cal.cameras.items()}, obs,
                            {index[n]: float(a) for n, a in zip(v.views, tv.commanded_rad)},
                            {index[n]: poses[n] for n in v.views}, refine_cameras=False)
    except RigcalError:
        return None
    return {"rms_px": dict(ax.rms_px), "sigma_direction_deg": math.degrees(ax.sigma_direction_rad),
            "sigma_point_m": ax.sigma_point_m,
            "axis_agreement_deg": math.degrees(axis_angle_error_rad(ax.direction, tv.axis.direction))}
