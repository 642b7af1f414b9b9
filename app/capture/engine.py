"""The capture sequence engine: plan steps -> messages -> hardware, with explicit states.

Modelled on bluesky's RunEngine: a plan becomes a flat list of messages (:func:`plan_messages`:
``checkpoint``, ``move``, ``settle``, ``controls``, ``capture``) that tests can list without hardware;
:class:`RunEngine` executes them through an executor and a state machine with an explicit
transition table (:data:`TRANSITIONS`):

=========  ========  =========
state      event     new state
=========  ========  =========
idle       start     running
running    pause     paused      (taken at the next checkpoint: between poses)
paused     resume    running
running    abort     stopping    (motion is stopped at once)
paused     abort     stopping
stopping   stopped   aborted
running    finish    done
running    error     failed
paused     error     failed
stopping   error     failed
aborted    reset     idle
done       reset     idle
failed     reset     idle
=========  ========  =========

:meth:`RunEngine.emergency_stop` may be called from any thread at any moment: it calls the
stage's ``stop()`` first, without taking any lock, then aborts (a stop the stage refuses is logged
at error level: the stage may still be moving). Safety rules: every target of the steps still to
run is checked against the stage's soft limits before the first move; a resume whose stage has
another reference than the session stored (power cycle, new zero, another controller) is refused
before anything moves, unless ``home`` re-references it (app/capture/stage_reference.py); the reference is
stored before every move, with the move's target, and after the run; after a pause the current
pose is commanded again (someone may have touched the stage); a pose's record is appended only
after its frames are on disk (see app/capture/session.py), and a pose listed with a frame missing,
truncated or empty is captured again.

The engine's collaborators are protocols, as ``calib/trace.py`` is: the camera and the stage
(``drivers/protocols.py``), a :class:`Detector`, a recorder that follows any of
:class:`PoseRecorder`, :class:`CoverageRecorder` and :class:`StateRecorder` (the session's
rerun Recording follows all three; one that follows none is refused), and a
:class:`ProgressReporter` (or a plain function). A resume counts the poses already captured for
coverage with the corners the capture stored (``app/capture/detections.py``), not detected again.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol, runtime_checkable

import numpy as np

from rigcal.app.capture.gates import GateConfig, evaluate_shot
from rigcal.app.capture.plan import Plan, PlanStep
from rigcal.app.capture.session import PoseRecord, Session
from rigcal.app.capture.stage_reference import (
    REFERENCE_KEY,
    TARGET_KEY,
    changes,
    read_reference,
    refusal,
    rehomed_note,
)
from rigcal.calib.errors import InputError, RigcalError
from rigcal.drivers.errors import CameraError, SoftLimitError
from rigcal.drivers.protocols import Camera, FrameSet, Stage, StageReference, check_soft_limits

#: the last coverage report of a run, in the session's results/ (what a report or the GUI shows)
COVERAGE_FILE = "coverage.yaml"

log = logging.getLogger(__name__)


class State(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"
    ABORTED = "aborted"
    DONE = "done"
    FAILED = "failed"


TERMINAL = frozenset({State.ABORTED, State.DONE, State.FAILED})

#: (state, event) -> next state; anything else is refused with EngineStateError
TRANSITIONS: dict[tuple[State, str], State] = {
    (State.IDLE, "start"): State.RUNNING,
    (State.RUNNING, "pause"): State.PAUSED,
    (State.PAUSED, "resume"): State.RUNNING,
    (State.RUNNING, "abort"): State.STOPPING,
    (State.PAUSED, "abort"): State.STOPPING,
    (State.STOPPING, "stopped"): State.ABORTED,
    (State.RUNNING, "finish"): State.DONE,
    (State.RUNNING, "error"): State.FAILED,
    (State.PAUSED, "error"): State.FAILED,
    (State.STOPPING, "error"): State.FAILED,
    (State.ABORTED, "reset"): State.IDLE,
    (State.DONE, "reset"): State.IDLE,
    (State.FAILED, "reset"): State.IDLE,
}


class EngineStateError(RigcalError):
    """An operation was asked in a state that does not allow it (e.g. resume while running)."""


class EngineMessageError(RigcalError):
    """A message of a kind the engine does not know (a plan or executor out of step with the engine)."""


#: the message kinds an executor understands; any other is refused (EngineMessageError)
MESSAGE_KINDS = frozenset({"checkpoint", "move", "settle", "controls", "capture"})


class StateMachine:
    """The engine's states and transitions, thread-safe; ``listeners`` get (old, event, new)."""

    def __init__(self) -> None:
        self._state = State.IDLE
        self._lock = threading.RLock()
        self.history: list[tuple[State, str, State]] = []
        self.listeners: list[Callable[[State, str, State], None]] = []

    @property
    def state(self) -> State:
        return self._state

    def can(self, event: str) -> bool:
        return (self._state, event) in TRANSITIONS

    def fire(self, event: str) -> State:
        with self._lock:
            key = (self._state, event)
            if key not in TRANSITIONS:
                allowed = sorted(e for (s, e) in TRANSITIONS if s == self._state)
                raise EngineStateError(
                    f"cannot {event} while {self._state.value}; allowed now: {', '.join(allowed) or 'nothing'}"
                )
            old, self._state = self._state, TRANSITIONS[key]
            self.history.append((old, event, self._state))
            new = self._state
        for f in list(self.listeners):
            f(old, event, new)
        return new


@dataclass(frozen=True)
class Msg:
    """One instruction for the executor: ``kind`` and its arguments, and the step it belongs to."""

    kind: str  # checkpoint | move | settle | controls | capture
    step: int
    args: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in MESSAGE_KINDS:
            raise EngineMessageError(f"unknown engine message {self.kind!r} for step {self.step}; "
                                     f"known: {', '.join(sorted(MESSAGE_KINDS))}")


def plan_messages(steps: Iterable[PlanStep], *, start: int = 0,
                  controls: dict[str, Any] | None = None) -> list[Msg]:
    """The messages that run ``steps`` from step index ``start`` (plain data, no hardware).

    A move is sent only when the position changes (and always for the first step run); a settle
    follows every move; ``controls`` are applied once at the beginning, an exposure whenever it
    changes.
    """
    out: list[Msg] = []
    last_pos: dict[str, float] | None = None
    last_exp: float | None = None
    first = True
    for st in steps:
        if st.index < start:
            continue
        out.append(Msg("checkpoint", st.index))
        if first and controls:
            out.append(Msg("controls", st.index, dict(controls)))
        if st.position and st.position != last_pos:
            out.append(Msg("move", st.index, dict(st.position)))
            if st.settle_s > 0:
                out.append(Msg("settle", st.index, {"seconds": st.settle_s}))
            last_pos = dict(st.position)
        if st.exposure is not None and (first or st.exposure != last_exp):
            out.append(Msg("controls", st.index, {"exposure": st.exposure}))
            last_exp = st.exposure
        out.append(Msg("capture", st.index))
        first = False
    return out


@dataclass
class RunSummary:
    """What a run did. ``captured`` counts records written by this run, ``skipped`` steps that were
    already in the session (resume); ``recaptured`` how many of the captured were listed in
    ``poses.jsonl`` already but had a frame missing, truncated or empty; ``rejected`` lists (step,
    reasons) of poses that failed their gates after every retry; ``coverage`` is the last
    CoverageReport as a dict (or None); ``notes`` what the operator should know (re-homing, an
    option without effect on this stage)."""

    state: str
    session: str
    steps_total: int
    start_index: int
    captured: int = 0
    skipped: int = 0
    retries: int = 0
    rejected: list[dict[str, Any]] = field(default_factory=list)
    duration_s: float = 0.0
    error: str | None = None
    coverage: dict[str, Any] | None = None
    recaptured: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.state == State.DONE.value

    def to_dict(self) -> dict[str, Any]:
        return {"state": self.state, "ok": self.ok, "session": self.session, "steps_total": self.steps_total,
                "start_index": self.start_index, "captured": self.captured, "skipped": self.skipped,
                "retries": self.retries, "rejected": self.rejected, "duration_s": self.duration_s,
                "error": self.error, "coverage": self.coverage, "recaptured": self.recaptured,
                "notes": list(self.notes)}


# ---- collaborators -------------------------------------------------------------------------
@runtime_checkable
class Detector(Protocol):
    """Finds the target in one image: ``detector(target, image) -> Detection`` (``calib.detect``:
    ids (N,), q (N, 2) pixels, p_board (N, 3) metres)."""

    def __call__(self, target: Any, image: np.ndarray, /) -> Any: ...


@runtime_checkable
class PoseRecorder(Protocol):
    """Told of every captured pose once its frames are on disk and its record appended."""

    def capture_pose(self, index: int, frameset: FrameSet, detections: dict[str, Any],
                     reported: dict[str, float], gates: dict[str, Any]) -> None: ...


@runtime_checkable
class CoverageRecorder(Protocol):
    """Told of the coverage after every pose (``index``) and at the end (``index`` None)."""

    def coverage(self, index: int | None, report: Any) -> None: ...


@runtime_checkable
class StateRecorder(Protocol):
    """Told of every change of the engine's state (its value: ``running``, ``paused``, …)."""

    def engine_state(self, state: str) -> None: ...


#: what a recorder may follow; it implements one or more of these (Recording implements all)
RECORDER_PROTOCOLS = (PoseRecorder, CoverageRecorder, StateRecorder)
Recorder = PoseRecorder | CoverageRecorder | StateRecorder


@runtime_checkable
class ProgressReporter(Protocol):
    """Told ``done`` of ``total`` steps after each (``Trace.progress`` and ProgressBar have it)."""

    def progress(self, done: int, total: int, message: str = "") -> None: ...


#: a progress reporter, or a plain function ``(done, total, message)``
Progress = ProgressReporter | Callable[[int, int, str], None]


def check_recorder(recorder: Any) -> None:
    """Refuse (TypeError) a recorder that follows none of :data:`RECORDER_PROTOCOLS`: it would
    be given nothing, which is never what its author meant."""
    if recorder is not None and not isinstance(recorder, RECORDER_PROTOCOLS):
        raise TypeError(f"recorder {type(recorder).__name__} implements none of capture_pose, coverage, "
                        "engine_state (app/capture/engine.py PoseRecorder, CoverageRecorder, StateRecorder)")


def check_progress(progress: Any) -> None:
    """Refuse (TypeError) a progress that is neither a ProgressReporter nor a function."""
    if progress is not None and not (isinstance(progress, ProgressReporter) or callable(progress)):
        raise TypeError(f"progress {type(progress).__name__} has no progress(done, total, message) and is "
                        "not a function")


def _record_pose(recorder: Any, *args: Any) -> None:
    if isinstance(recorder, PoseRecorder):
        recorder.capture_pose(*args)


def _record_coverage(recorder: Any, index: int | None, report: Any) -> None:
    if isinstance(recorder, CoverageRecorder):
        recorder.coverage(index, report)


def _record_state(recorder: Any, state: str) -> None:
    if isinstance(recorder, StateRecorder):
        recorder.engine_state(state)


class NullExecutor:
    """Executes nothing: lets the engine run a plan's messages with no hardware (dry runs, tests)."""

    def __init__(self) -> None:
        self.log: list[Msg] = []

    def __call__(self, msg: Msg, engine: RunEngine) -> None:
        self.log.append(msg)


class RunEngine:
    """Runs a plan's messages through an executor with pause, resume, abort and emergency stop.

    ``executor(msg, engine)`` does the work of one message (:class:`HardwareExecutor` on devices,
    :class:`NullExecutor` for none). ``stage`` (optional) is stopped on abort and emergency stop.
    """

    def __init__(self, messages: list[Msg], executor: Callable[[Msg, RunEngine], None], *,
                 stage: Stage | None = None) -> None:
        self.messages = messages
        self.executor = executor
        self.stage = stage
        self.machine = StateMachine()
        self._abort = threading.Event()
        self._pause_requested = threading.Event()
        self._wake = threading.Condition()
        self.current: Msg | None = None
        self.abort_reason: str = ""
        self.resumed = False  # set on resume; the executor commands the current pose again

    # ---- state --------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.machine.state

    @property
    def abort_requested(self) -> bool:
        return self._abort.is_set()

    # ---- controls, callable from any thread ----------------------------------------------
    def pause(self) -> None:
        """Ask for a pause; it takes effect at the next checkpoint (between poses)."""
        if self.state not in (State.IDLE, State.RUNNING):
            raise EngineStateError(f"cannot pause while {self.state.value}")
        self._pause_requested.set()

    def resume(self) -> None:
        """Continue a paused run (a pause asked for but not yet reached is cancelled)."""
        with self._wake:
            if self.state is State.PAUSED:
                self.resumed = True
                self.machine.fire("resume")
            elif self._pause_requested.is_set():
                self._pause_requested.clear()
            else:
                raise EngineStateError(f"cannot resume while {self.state.value}")
            self._pause_requested.clear()
            self._wake.notify_all()

    def abort(self, reason: str = "aborted") -> None:
        """Stop now: motion is stopped at once, the message in flight is the last one run."""
        self.abort_reason = self.abort_reason or reason
        self._abort.set()
        self._stop_stage()
        with self._wake:
            if self.machine.can("abort"):
                self.machine.fire("abort")
            self._wake.notify_all()

    def emergency_stop(self, reason: str = "emergency stop") -> None:
        """Stop the stage first (no lock taken: safe from any thread or a signal handler), then abort."""
        self._stop_stage()
        self.abort(reason)

    def _stop_stage(self) -> None:
        if self.stage is not None:
            try:
                self.stage.stop()
            except Exception as e:
                # stopping must never raise into the caller (a signal handler, the STOP button), but
                # a stop that failed may leave the stage moving: the operator has to know at once
                log.error("the stage did not accept the stop command (%s: %s); it may still be moving: "
                          "use the controller's own stop or power switch", type(e).__name__, e)

    def wait(self, seconds: float) -> bool:
        """Sleep ``seconds`` unless aborted; True when the full time passed."""
        return not self._abort.wait(seconds)

    # ---- the loop -----------------------------------------------------------------------
    def run(self) -> State:
        """Run every message; returns the final state (done or aborted). Errors leave the engine
        failed, with the stage stopped, and are raised."""
        self.machine.fire("start")
        try:
            for msg in self.messages:
                if msg.kind == "checkpoint":
                    self._checkpoint()
                if self._abort.is_set():
                    break
                self.current = msg
                self.executor(msg, self)
                if self._abort.is_set():
                    break
            self.current = None
        except Exception as e:
            self._stop_stage()
            if not self._abort.is_set():
                if self.machine.can("error"):
                    self.machine.fire("error")
                raise
            # the abort itself made the operation in flight fail (a stopped move raises): that is
            # the abort doing its job, not a fault
            self.abort_reason = f"{self.abort_reason} ({e})"
        except BaseException:
            self._stop_stage()
            if self.machine.can("error"):
                self.machine.fire("error")
            raise
        if self._abort.is_set():
            with self._wake:
                if self.machine.can("abort"):
                    self.machine.fire("abort")
                self.machine.fire("stopped")
        else:
            self.machine.fire("finish")
        return self.state

    def _checkpoint(self) -> None:
        with self._wake:
            if self._pause_requested.is_set() and not self._abort.is_set():
                self._pause_requested.clear()
                self.machine.fire("pause")
                while self.state is State.PAUSED and not self._abort.is_set():
                    self._wake.wait(0.5)


# ---- hardware ------------------------------------------------------------------------------


def default_detector() -> Detector:
    from rigcal.app.capture.detections import run_detection

    return run_detection


def resolve_target(target: Any) -> Any:
    """A Target object as is; a file name, short form or mapping through ``load_target``."""
    if target is None or hasattr(target, "corners"):
        return target
    from rigcal.calib.targets import load_target

    return load_target(target)


def camera_names(camera: Camera) -> dict[str, str]:
    """Stream name -> session camera name (``cam0``, ``cam1``… in stream order)."""
    return {s.name: f"cam{i}" for i, s in enumerate(camera.info().streams)}


class HardwareExecutor:
    """Executes messages on a camera and an optional stage, writing the session as poses land."""

    def __init__(self, steps: list[PlanStep], camera: Camera, stage: Stage | None, session: Session, *,
                 target: Any, gates: GateConfig, retries: int, summary: RunSummary,
                 detector: Detector | None = None, recorder: Recorder | None = None,
                 progress: Progress | None = None, coverage: Any = None, grab_timeout_s: float = 2.0,
                 clock: Callable[[], float] = time.time, recapture: Iterable[int] = (),
                 reference: StageReference | None = None) -> None:
        self.steps = {s.index: s for s in steps}
        self.total = len(steps)
        self.camera = camera
        self.stage = stage
        self.session = session
        self.target = target
        self.gates = gates if target is not None else GateConfig(**{**gates.to_dict(), "require_target": False})
        self.retries = retries
        self.summary = summary
        self.detector = detector if detector is not None or target is None else default_detector()
        self.recorder = recorder
        self.progress = progress
        self.coverage = coverage
        self.grab_timeout_s = grab_timeout_s
        self.clock = clock
        self.names = camera_names(camera)
        self.commanded: dict[str, float] = {}
        self.reported: dict[str, float] = {}
        self._must_move = False
        self.done = summary.skipped
        self.recapture = set(recapture)  # steps listed in poses.jsonl whose frames are damaged
        self.reference = reference  # the stage's reference as last read (None: not tracked)

    def __call__(self, msg: Msg, engine: RunEngine) -> None:
        if engine.resumed:  # after a pause the stage may have been touched: command the pose again
            engine.resumed = False
            self._must_move = True
        if msg.kind == "move":
            self._must_move = False
            self._move(msg.args, engine)
        elif msg.kind == "settle":
            engine.wait(float(msg.args["seconds"]))
        elif msg.kind == "controls":
            # the values the camera reports back go into session.yaml, so the capture can be repeated
            read_back = self.camera.set_controls(**msg.args)
            self.session.update_meta(camera_controls={"requested": dict(msg.args), "read_back": read_back or {}})
        elif msg.kind == "capture":
            step = self.steps[msg.step]
            if self._must_move and step.position:
                self._must_move = False
                self._move(step.position, engine)
                if step.settle_s > 0:
                    engine.wait(step.settle_s)
            self._capture(step, engine)
        elif msg.kind != "checkpoint":
            raise EngineMessageError(f"the capture executor does not know message {msg.kind!r} "
                                     f"(step {msg.step})")

    def _move(self, targets: dict[str, float], engine: RunEngine) -> None:
        if self.stage is None:
            raise InputError("the plan moves axes but no stage was given; pass --stage or remove the moves")
        self.commanded = dict(targets)
        if self.reference is not None:
            # before the move, so that a capture killed during it leaves where the stage was going
            self.session.update_meta(**{REFERENCE_KEY: self.reference.to_dict(),
                                        TARGET_KEY: dict(targets)})
        self.stage.move_to(**targets)
        self.reported = {k: float(v) for k, v in self.stage.position().items()}
        if self.reference is not None:
            self.reference = read_reference(self.stage)

    def _images(self, fs: FrameSet) -> dict[str, np.ndarray]:
        missing = [s for s in self.names if s not in fs.frames]
        if missing:
            raise CameraError(self.camera.info().name,
                              f"grab returned streams {sorted(fs.frames)}, missing {missing}")
        return {self.names[s]: fs.frames[s].image for s in self.names}

    def _detect(self, images: dict[str, np.ndarray]) -> dict[str, Any]:
        if self.detector is None:
            return {}
        return {c: self.detector(self.target, img) for c, img in images.items()}

    def _store_detections(self, index: int, dets: dict[str, Any]) -> None:
        """Keep the corners the gates needed beside the frames (``detections/``), so that calibrate,
        report and a resume read them instead of detecting again; only the product's own detector
        says which method found them."""
        from rigcal.app.capture.detections import detector_info, run_detection, store_detections

        if dets and self.detector is run_detection:
            store_detections(self.session, index, dets, detector_info(self.target))

    def _capture(self, step: PlanStep, engine: RunEngine) -> None:
        attempts: list[list[str]] = []
        for _attempt in range(self.retries + 1):
            t = self.clock()
            fs = self.camera.grab(self.grab_timeout_s)
            images = self._images(fs)
            dets = self._detect(images)
            second = None
            if self.gates.motion_check and self.detector is not None and not engine.abort_requested:
                second = self._detect(self._images(self.camera.grab(self.grab_timeout_s)))
            result = evaluate_shot(images, dets, frame_skew_s(fs), self.gates, second)
            attempts.append(list(result.failed))
            if result.ok or engine.abort_requested:
                break
        self.summary.retries += len(attempts) - 1
        frames = {cam: self.session.write_frame(cam, step.index, img) for cam, img in images.items()}
        self._store_detections(step.index, dets)
        gates = result.to_dict()
        gates["attempts"] = attempts
        rec = PoseRecord(
            index=step.index, commanded=dict(self.commanded if step.position else {}),
            reported=dict(self.reported if step.position else {}), frames=frames, skew_s=frame_skew_s(fs),
            gates=gates, time=t, ok=result.ok,
            extra={"pose": step.pose, "shot": step.shot, "repeat": step.repeat, "exposure": step.exposure,
                   "attempts": len(attempts),
                   "timestamps_s": {self.names[s]: float(f.timestamp_s) for s, f in fs.frames.items()
                                    if s in self.names},
                   "sequences": {self.names[s]: int(f.sequence) for s, f in fs.frames.items() if s in self.names}},
        )
        self.session.append_record(rec)
        self.summary.captured += 1
        if step.index in self.recapture:
            self.summary.recaptured += 1
        if not result.ok:
            self.summary.rejected.append({"index": step.index, "pose": step.pose, "failed": result.failed})
        self.done += 1
        _record_pose(self.recorder, step.index, fs, dets, dict(rec.reported), gates)
        if self.coverage is not None and dets:
            self.coverage.add_view(step.index, dets, {c: img.shape[:2] for c, img in images.items()},
                                   dict(rec.reported))
            report = self.coverage.report(suggest=False)  # suggestions once, at the end of the run
            self.summary.coverage = report.to_dict()
            _record_coverage(self.recorder, step.index, report)
        status = "ok" if result.ok else "; ".join(result.failed)
        _report_progress(self.progress, self.done, self.total, f"{step.describe()}: {status}")


def frame_skew_s(fs: FrameSet) -> float:
    """The stereo skew of a grab (seconds): the camera's own figure, else the spread of the frames'
    timestamps (two devices paired by timestamp report none of their own)."""
    if fs.skew_s:
        return float(abs(fs.skew_s))
    ts = [float(f.timestamp_s) for f in fs.frames.values()]
    return max(ts) - min(ts) if len(ts) > 1 else 0.0


def _report_progress(progress: Progress | None, done: int, total: int, message: str) -> None:
    if isinstance(progress, ProgressReporter):
        progress.progress(done, total, message)
    elif progress is not None:
        progress(done, total, message)


def check_plan_limits(steps: Iterable[PlanStep], stage: Stage, device: str = "stage") -> None:
    """Refuse (SoftLimitError naming the step) any target beyond the stage's soft limits, before any move."""
    axes = stage.axes
    for st in steps:
        if not st.position:
            continue
        try:
            check_soft_limits(device, axes, st.position)
        except SoftLimitError as e:
            raise SoftLimitError(device, f"{st.describe()} is refused before the first move: "
                                         f"{str(e).removeprefix(device + ': ')}") from e


def describe_limits(stage: Stage) -> dict[str, str]:
    """Axis -> its soft limits as the stage enforces them, with where each bound comes from when
    the driver tells (``limit_sources()``: GRBL, Zaber), e.g. ``A [0, 300] deg = plan [-360, 360]
    ∩ controller $130 [0, 300]``."""
    sources = getattr(stage, "limit_sources", None)
    given = sources() if callable(sources) else {}
    out = {}
    for name, ax in stage.axes.items():
        text = f"{name} [{ax.min:g}, {ax.max:g}] {ax.unit}"
        parts = given.get(name) if isinstance(given, dict) else None
        if isinstance(parts, str):
            text += f" = {parts}"
        elif parts:
            text += " = " + " ∩ ".join(_limit_source_text(p) for p in parts)
        out[name] = text
    return out


def _limit_source_text(part: Any) -> str:
    """One limit source: a text, a (label, min, max) triple or a mapping with those keys."""
    if isinstance(part, dict):
        part = (part.get("source", part.get("label", "?")), part.get("min"), part.get("max"))
    if isinstance(part, (tuple, list)) and len(part) == 3:
        label, lo, hi = part
        bound = [f"{v:g}" if isinstance(v, (int, float)) else "…" for v in (lo, hi)]
        return f"{label} [{bound[0]}, {bound[1]}]"
    return str(part)


def run_plan(plan: Plan, camera: Camera, stage: Stage | None, session: Session, *, target: Any = None,
             recorder: Recorder | None = None, progress: Progress | None = None,
             detector: Detector | None = None,
             start: int | None = None, open_devices: bool = True, home: bool = False,
             coverage: Any = True, grab_timeout_s: float = 2.0,
             on_engine: Callable[[RunEngine], None] | None = None) -> RunSummary:
    """Run ``plan`` on the devices into ``session``; returns a RunSummary (state done or aborted).

    ``target`` a Target, or what ``load_target`` reads (defaults to the plan's target); ``start``
    the first step index (default: the session's first missing pose, so this also resumes);
    ``open_devices`` opens the devices first and closes them at the end; ``coverage`` True for a
    :class:`rigcal.app.capture.coverage.Coverage` per camera, False for none, or an object with
    ``add_view`` and ``report``; ``on_engine`` receives the RunEngine before it starts (for pause,
    abort and emergency stop from another thread); ``home`` homes the stage after opening it and,
    on a resume, accepts a stage whose reference changed (see app/capture/stage_reference.py; without it
    such a resume raises StageReferenceError before anything moves). Errors stop the stage and are
    raised with the summary as ``error.run_summary``. The session is locked for the run
    (SessionBusyError when another process captures into it).
    """
    check_recorder(recorder)
    check_progress(progress)
    with session.lock():
        return _run_locked(plan, camera, stage, session, target=target, recorder=recorder, progress=progress,
                           detector=detector, start=start, open_devices=open_devices, home=home,
                           coverage=coverage, grab_timeout_s=grab_timeout_s, on_engine=on_engine)


def _run_locked(plan: Plan, camera: Camera, stage: Stage | None, session: Session, *, target: Any,
                recorder: Recorder | None, progress: Progress | None, detector: Detector | None,
                start: int | None, open_devices: bool,
                home: bool, coverage: Any, grab_timeout_s: float,
                on_engine: Callable[[RunEngine], None] | None) -> RunSummary:
    t0 = time.monotonic()
    steps = plan.steps()
    done = session.completed_indices()
    # listed in poses.jsonl but not complete (a frame missing, truncated or empty): captured again
    damaged = {r.index for r in session.records()} - done
    if start is None:
        remaining = [s for s in steps if s.index not in done]
        start = remaining[0].index if remaining else len(steps)
    else:
        if any(i >= start for i in done):
            again = sorted(i for i in done if i >= start)
            raise InputError(f"session {session.path} already holds steps {again[:5]}{'…' if len(again) > 5 else ''} "
                             f"at or after start {start}; poses.jsonl is append-only, so start at "
                             f"{max(done) + 1} or capture a new session")
        remaining = [s for s in steps if s.index >= start]
    if stage is not None:
        check_plan_limits(remaining, stage, _device_name(stage, plan.stage))
    elif any(s.position for s in remaining):
        raise InputError("the plan moves stage axes but no stage was given; pass --stage or use a plan "
                         "without moves")
    tgt = resolve_target(target if target is not None else plan.target)
    summary = RunSummary(state=State.IDLE.value, session=str(session.path), steps_total=len(steps),
                         start_index=start, skipped=len([s for s in steps if s.index in done]))
    opened: list[Any] = []
    tracking = False
    try:
        if open_devices:
            camera.open()
            opened.append(camera)
            if stage is not None:
                stage.open()
                opened.append(stage)
                # opening read the controller's own limits (GRBL $130, Zaber limit.max): check again
                check_plan_limits(remaining, stage, _device_name(stage, plan.stage))
        names = camera_names(camera)
        _check_session_cameras(session, camera, names)
        reference = None
        if stage is not None:
            reference = _reference_at_start(session, stage, _device_name(stage, plan.stage), home, summary)
            tracking = reference is not None
        elif home:
            summary.notes.append("--home: no stage, nothing homed")
        cov = _make_coverage(coverage, plan, stage, session, tgt, detector, {s.index for s in remaining})
        executor = HardwareExecutor(steps, camera, stage, session, target=tgt,
                                    gates=GateConfig.from_dict(plan.gates), retries=plan.retries,
                                    summary=summary, detector=detector, recorder=recorder, progress=progress,
                                    coverage=cov, grab_timeout_s=grab_timeout_s,
                                    recapture=damaged, reference=reference)
        engine = RunEngine(plan_messages(remaining, start=start, controls=plan.camera_controls), executor,
                           stage=stage)
        engine.machine.listeners.append(lambda old, ev, new: _record_state(recorder, new.value))
        if on_engine is not None:
            on_engine(engine)
        try:
            state = engine.run()
        finally:
            summary.state = engine.state.value
        if state is State.ABORTED:
            summary.error = engine.abort_reason
        if cov is not None and cov.views:
            final = cov.report(suggest=True)
            summary.coverage = final.to_dict()
            session.write_result(COVERAGE_FILE, summary.coverage)
            _record_coverage(recorder, None, final)
    except BaseException as e:
        summary.error = str(e) or type(e).__name__
        if summary.state not in (State.FAILED.value, State.ABORTED.value):
            summary.state = State.FAILED.value
        if isinstance(e, Exception):
            e.run_summary = summary  # type: ignore[attr-defined]
        raise
    finally:
        summary.duration_s = time.monotonic() - t0
        if tracking:
            _store_final_reference(session, stage)
        for dev in reversed(opened):
            try:
                dev.close()
            except Exception:  # closing is best effort: what was captured is on disk already
                pass
    return summary


def _reference_at_start(session: Session, stage: Stage, device: str, home: bool,
                        summary: RunSummary) -> StageReference | None:
    """Compare the stage's reference with the one the session stored (a resume), home when asked,
    store the reference the run starts from; returns it (None: the stage cannot report one).
    StageReferenceError, before anything moves, when the origin changed and ``home`` is False."""
    from rigcal.app.capture.stage_reference import stored

    before, target = stored(session.meta)
    now = read_reference(stage)
    found: list[str] = []
    if before is not None and now is None:
        summary.notes.append(f"{device} cannot report its reference: the resume trusts that it was "
                             "neither power-cycled nor re-zeroed since the session was captured")
    elif before is not None and now is not None:
        found = changes(before, now, target)
        if found and not home:
            raise refusal(session.path, device, found)
    if home:
        stage.home()
        now = read_reference(stage)
        if before is not None:
            summary.notes.append(rehomed_note(device, now, found))
    if now is not None:
        session.update_meta(**{REFERENCE_KEY: now.to_dict(), TARGET_KEY: None})
    return now


def _store_final_reference(session: Session, stage: Stage | None) -> None:
    """Store where the run left the stage (after a stop too); when the stage cannot tell (a fault,
    a lost port), what was stored before the last move stays, with that move's target."""
    try:
        now = read_reference(stage)
        if now is not None:
            session.update_meta(**{REFERENCE_KEY: now.to_dict(), TARGET_KEY: None})
    except Exception as e:
        log.warning("could not read the stage's reference at the end of the run (%s: %s); session.yaml "
                    "keeps the one before the last move", type(e).__name__, e)


def _device_name(stage: Stage, spec: str | None) -> str:
    return spec or getattr(stage, "spec", None) or type(stage).__name__


def _check_session_cameras(session: Session, camera: Camera, names: dict[str, str]) -> None:
    info = camera.info()
    cams = {n: {"stream": s.name, "width": s.width, "height": s.height, "pixel_format": s.pixel_format}
            for s, n in zip(info.streams, names.values())}
    known = session.meta.get("cameras")
    if known is None:
        session.update_meta(cameras=cams, camera_device={"name": info.name, "bus": info.bus,
                                                          "serial": info.serial, "driver": info.driver})
    elif isinstance(known, dict) and list(known) != list(cams):
        raise InputError(f"session {session.path} has cameras {list(known)}, the camera gives {list(cams)}; "
                         "resume with the camera the session was captured with")


def _make_coverage(coverage: Any, plan: Plan, stage: Stage | None, session: Session, target: Any,
                   detector: Detector | None, redo: set[int]) -> Any:
    if coverage is False or coverage is None or target is None:
        return None
    if coverage is not True:
        return coverage
    from rigcal.app.capture.coverage import Coverage

    axes = dict(stage.axes) if stage is not None else {}
    cov = Coverage(axes=axes)
    # a resumed session: the poses already on disk count for coverage too, with the corners the
    # capture stored beside them (detected again only where none fit, and stored then)
    for rec in session.records():
        if rec.index in redo:
            continue
        dets, sizes = _earlier_detections(session, rec, target, detector)
        if dets:
            cov.add_view(rec.index, dets, sizes, rec.reported)
    return cov


def _earlier_detections(session: Session, rec: PoseRecord, target: Any,
                        detector: Detector | None) -> tuple[dict[str, Any], dict[str, tuple[int, int]]]:
    """An earlier pose's detections per camera and image sizes (height, width). With the
    product's detector (``detector`` None or ``run_detection``), the stored detections when they fit ``target``
    (sizes from session.yaml's cameras); else, or when none are stored, its frames are read and
    detected (and, with the product's detector, stored for the next resume)."""
    from rigcal.app.capture.detections import detector_info, load_detections, run_detection, store_detections
    from rigcal.calib.io.images import read_image_or_none

    cams = session.meta.get("cameras") if isinstance(session.meta.get("cameras"), dict) else {}
    product = detector is None or detector is run_detection
    info = detector_info(target) if product else None
    stored = load_detections(session, rec.index, info) if info is not None else None
    if stored is not None and set(rec.frames) <= set(stored) and all(
            isinstance(cams.get(c), dict) and {"width", "height"} <= set(cams[c]) for c in rec.frames):
        return ({c: stored[c] for c in rec.frames},
                {c: (int(cams[c]["height"]), int(cams[c]["width"])) for c in rec.frames})
    det = detector if detector is not None else run_detection
    dets, sizes = {}, {}
    for cam, path in rec.frames.items():
        img = read_image_or_none(path)
        if img is None:
            continue
        dets[cam] = det(target, img)
        sizes[cam] = img.shape[:2]
    if info is not None and dets and len(dets) == len(rec.frames):
        store_detections(session, rec.index, dets, info)
    return dets, sizes
