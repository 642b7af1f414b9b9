"""Calibration as the application runs and shows it.

:class:`CalibrationState` solves a session with a method of ``app/methods/registry.py`` (the same registry
as ``rigcal calibrate --method``) in the calling thread, reporting progress and honouring cancel
through :class:`GuiTrace`, logs every stage to ``results/calibration.rrd`` and writes
``results/calibration.yaml``. It keeps what the calibrate panel shows: the parameter table
(value ± σ per camera), the RMS per camera and per view, and the residual vectors per view
(detected − projected corner, pixels) computed from the result and the detections.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.app.capture.session import Session
from rigcal.app.methods.options import MODEL_ALIASES
from rigcal.app.methods.registry import METHODS, method_spec
from rigcal.app.output.report.verdicts import SessionVerdict, session_verdict
from rigcal.app.services.calibrate import CalibrateOptions, calibrate_session
from rigcal.calib.calibration import Calibration
from rigcal.calib.detect import METHODS as DETECTOR_METHODS
from rigcal.calib.errors import Cancelled, InputError
from rigcal.calib.geometry import invert_T, transform_points
from rigcal.calib.targets import Target, load_target

from .errors import log
from .observable import Observable


class GuiTrace:
    """A solver Trace for the panel: stage names are kept (``stages``), progress goes to ``state``
    as ``progress`` events, and ``cancelled()`` reads ``cancel``. The calibrate service sends the
    stages on to the rerun recording too."""

    def __init__(self, state: Observable, cancel: threading.Event) -> None:
        self.state = state
        self.cancel = cancel
        self.stages: list[str] = []

    def stage(self, name: str, **data: Any) -> None:
        self.stages.append(name)

    def scalar(self, name: str, value: float, step: int) -> None:
        pass  # iterations belong to the recording; the panel shows progress and the result

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.state.notify("progress", done=done, total=total, message=message)
        if self.cancel.is_set():  # detection has no iterations of its own to stop at
            raise Cancelled("the calibration was cancelled; nothing was written")

    def cancelled(self) -> bool:
        return self.cancel.is_set()


@dataclass
class ParamRow:
    camera: str
    name: str
    value: float
    sigma: float | None


@dataclass
class ViewResiduals:
    """Residuals of one camera in one view: ``q`` (N, 2) detected px, ``r`` (N, 2) detected −
    projected px, ``outlier`` (N,) bool for corners the solver rejected."""

    camera: str
    view: str
    q: np.ndarray
    r: np.ndarray
    outlier: np.ndarray

    @property
    def rms_px(self) -> float:
        keep = ~self.outlier
        return float(np.sqrt(np.mean(np.sum(self.r[keep] ** 2, axis=1)))) if keep.any() else float("nan")


@dataclass
class CalibrationOutcome:
    calibration: Calibration
    path: Path
    recording: Path
    summary: dict[str, Any]
    params: list[ParamRow]
    view_rms: list[tuple[str, dict[str, float]]]
    residuals: dict[str, dict[str, ViewResiduals]] = field(default_factory=dict)
    stages: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> SessionVerdict:
        """The calibration's verdict as the panel shows it (``no verdict: calibrate again`` for a
        calibration.yaml written without one: never a pass)."""
        return session_verdict(self.calibration.verdict)


#: the corner detectors of ``rigcal calibrate --detector`` (``calib.detect``)
DETECTORS = DETECTOR_METHODS


def method_options(method: str, model: str, choices: dict[str, Any] | None = None) -> Any:
    """The options of ``method`` as the panel sets them: the spec's defaults (one of the option
    dataclasses of ``app/methods/options.py``, as the command line fills it), with the chosen
    camera ``model`` and the fields of ``choices`` (``fix``, ``fix_aspect_ratio``, ``outliers``…)
    that the method's options have; the others are left out."""
    options = method_spec(method).default_options()
    if options is None:
        return None
    names = {f.name for f in dataclasses.fields(options)}
    given = {"model": model} | dict(choices or {})
    return dataclasses.replace(options, **{k: v for k, v in given.items() if k in names})


def option_fields(method: str) -> set[str]:
    """The names of the option fields of ``method`` (what of the panel's options applies)."""
    options = method_spec(method).default_options()
    return set() if options is None else {f.name for f in dataclasses.fields(options)}


def session_target(session: Session) -> Target:
    spec = session.target_spec
    if spec is None:
        raise InputError(f"session {session.path} names no target in session.yaml; it cannot be calibrated here")
    return load_target(spec) if isinstance(spec, str) else Target.from_dict(spec, source="session.yaml target")


def parameter_rows(cal: Calibration) -> list[ParamRow]:
    rows = []
    for cam, res in cal.cameras.items():
        for name, value in res.model.params_dict().items():
            rows.append(ParamRow(cam, name, float(value), res.sigma.get(name)))
    return rows


def view_residuals(cal: Calibration, detections: dict[str, dict[str, Any]]) -> dict[str, dict[str, ViewResiduals]]:
    """Per camera and view: detected corners minus the result's projection of the board points."""
    rejected = {(o.view, o.camera, int(o.corner_id)) for o in cal.outliers}
    out: dict[str, dict[str, ViewResiduals]] = {}
    for v in cal.views:
        for cam, res in cal.cameras.items():
            det = detections.get(cam, {}).get(v.name)
            if det is None or not len(det):
                continue
            T_cam_board = invert_T(res.T_rig_cam) @ v.T_rig_board
            q = np.asarray(det.q, dtype=float).reshape(-1, 2)
            pred = res.model.project(transform_points(T_cam_board, np.asarray(det.p_board, dtype=float)))
            ids = np.asarray(det.ids).reshape(-1)
            mask = np.array([(v.name, cam, int(i)) in rejected for i in ids], dtype=bool)
            out.setdefault(cam, {})[v.name] = ViewResiduals(cam, v.name, q, q - pred, mask)
    return out


class CalibrationState(Observable):
    """Events: ``progress`` (done, total, message), ``finished`` (CalibrationOutcome), ``cleared``."""

    methods = tuple(METHODS)
    models = ("auto", *MODEL_ALIASES)  # auto first: the default, the model chosen from the data

    def __init__(self) -> None:
        super().__init__()
        self.method = "bundle"
        self.model = "auto"
        #: fields of the method's options dataclass chosen in the panel (fix, outliers…)
        self.options: dict[str, Any] = {}
        self.detector = "auto"
        self.outcome: CalibrationOutcome | None = None

    def run(self, session_dir: str | Path, cancel: threading.Event | None = None, *,
            method: str | None = None, model: str | None = None, options: dict[str, Any] | None = None,
            detector: str | None = None) -> CalibrationOutcome:
        """Calibrate ``session_dir`` with ``method`` / ``model``; ``options`` set fields of the
        method's options dataclass (``fix``, ``fix_aspect_ratio``, ``outliers``), ``detector`` the
        corner detector (the command line's ``--fix``, ``--outliers``, ``--detector``)."""
        method = method or self.method
        model = model or self.model
        options = self.options if options is None else options
        detector = detector or self.detector
        if detector not in DETECTORS:
            raise InputError(f"unknown detector {detector!r}; choose one of {', '.join(DETECTORS)}")
        if method not in METHODS:
            raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
        cancel = cancel or threading.Event()
        session = Session.open(session_dir)
        session_target(session)  # a session without a target is refused before anything runs
        trace = GuiTrace(self, cancel)
        result = calibrate_session(CalibrateOptions(input=str(session.path), method=method, detector=detector,
                                                    method_options=method_options(method, model, options)), trace)
        cal = result.calibration
        detections = result.inputs.detections if result.inputs is not None else {}
        outcome = CalibrationOutcome(
            calibration=cal, path=result.files["calibration"], recording=result.files["recording"],
            summary=result.summary, params=parameter_rows(cal),
            view_rms=sorted(((v.name, dict(v.rms_px)) for v in cal.views), key=lambda nv: natural_key(nv[0])),
            residuals=view_residuals(cal, detections), stages=list(trace.stages),
        )
        self.outcome = outcome
        log.info("calibrated %s with %s/%s: rms %.4f px", session.path, method, model, cal.residuals.rms_px)
        self.notify("finished", outcome=outcome)
        return outcome


def rerun_viewer_command(recording: str | Path) -> list[str]:
    """The command that opens the rerun viewer on ``recording`` (the ``rerun`` of this environment)."""
    exe = Path(sys.executable).with_name("rerun")
    if exe.is_file():
        return [str(exe), str(recording)]
    found = shutil.which("rerun")
    if found:
        return [found, str(recording)]
    return [sys.executable, "-m", "rerun", str(recording)]


def open_rerun_viewer(recording: str | Path, launch: Any = subprocess.Popen) -> Any:
    """Start the viewer on ``recording`` (a file that must exist) without waiting for it."""
    p = Path(recording)
    if not p.is_file():
        raise InputError(f"no recording at {p}; run a capture or a calibration first")
    return launch(rerun_viewer_command(p))


def natural_key(name: str) -> tuple[int, int | str]:
    """Sort key of view names: numbers in numeric order (0, 1, 2, 10), then the others by name."""
    return (0, int(name)) if name.isdigit() else (1, name)


def load_outcome(session_dir: str | Path) -> CalibrationOutcome | None:
    """What the calibrate panel shows of a session calibrated before (``results/calibration.yaml``,
    the residuals from the session's stored detections), or None when it has no calibration."""
    from rigcal.app.capture.detections import load_detections
    from rigcal.calib.io.calibration_yaml import read_calibration

    session = Session.open(session_dir)
    path = session.results_dir / "calibration.yaml"
    if not path.is_file():
        return None
    cal = read_calibration(path, strict=False)
    detections: dict[str, dict[str, Any]] = {}
    for record in session.records():
        for cam, det in (load_detections(session, record.index) or {}).items():
            detections.setdefault(cam, {})[str(record.index)] = det
    r = cal.residuals
    summary = {"method": cal.method, "rms_px": r.rms_px, "views": r.views, "points": r.points, "outliers": r.outliers}
    views = sorted(((v.name, dict(v.rms_px)) for v in cal.views), key=lambda nv: natural_key(nv[0]))
    return CalibrationOutcome(calibration=cal, path=path, recording=session.results_dir / "calibration.rrd",
                              summary=summary, params=parameter_rows(cal), view_rms=views,
                              residuals=view_residuals(cal, detections))
