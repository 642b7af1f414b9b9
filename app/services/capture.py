"""Capture: run a plan on the devices into a new session, or resume one; and the dry run.

:func:`run_capture` is what ``rigcal capture``, the desktop program's plan panel and the demos
run: it takes the plan (a file, a mapping or a :class:`Plan`) or the session to resume, opens the
devices from their specs (or takes devices the caller holds open), creates the session, continues
its one rerun recording, and runs the engine (``app/capture/engine.py``), which checks the stage
reference (``home``) and the soft limits before anything moves. Process-wide matters stay with
the caller: the command line installs its stop signals and reaches the engine through
:meth:`CaptureObserver.engine_started`. :func:`dry_run_capture` lists the moves and checks every
pose against the stage's soft limits, moving nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigcal.app.capture.engine import (
    RunEngine,
    RunSummary,
    State,
    check_plan_limits,
    describe_limits,
    run_plan,
)
from rigcal.app.capture.plan import Plan, PlanError, load_plan
from rigcal.app.capture.session import Session
from rigcal.calib.errors import RigcalError
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.drivers.protocols import Camera, Stage

#: stage kinds whose drivers take the plan's axes (names, limits, controller mapping) as ``axes=``
STAGE_KINDS_WITH_AXES = ("grbl", "zaber")

#: stage kinds whose controllers lock themselves in alarm and take ``allow_unlock`` (``--unlock``)
STAGE_KINDS_WITH_UNLOCK = ("grbl",)


@dataclass(frozen=True)
class CaptureOptions:
    """What to capture. ``plan``: a plan file, mapping or Plan (with ``resume``: only compared
    with the stored one, which is what runs); ``resume``: a session folder to continue at its
    first missing pose; ``out``: the new session's folder (default ``session-YYYYmmdd-HHMMSS``);
    ``camera``/``stage``: device specs overriding the session's and the plan's; ``home``: home
    the stage first (on a resume: re-reference a stage whose origin changed); ``unlock``: let a
    GRBL controller leave an alarm lock; ``record``: write the session's ``recording.rrd``;
    ``truth``: gives the simulated world's truth (the ``calibration.yaml`` shape), written to
    ``truth.yaml`` before and after the run (None for real devices)."""

    plan: str | Path | dict[str, Any] | Plan | None = None
    resume: str | Path | None = None
    out: str | Path | None = None
    camera: str | None = None
    stage: str | None = None
    home: bool = False
    unlock: bool = False
    record: bool = True
    truth: Callable[[], dict[str, Any]] | None = None


@dataclass(frozen=True)
class OpenDevices:
    """Devices the caller holds open (the desktop program's device host): the service neither
    opens nor closes them; their specs are what the session records."""

    camera: Camera
    stage: Stage | None
    camera_spec: str
    stage_spec: str | None = None


class CaptureObserver:
    """What a caller follows of a capture; every hook is optional (override what you need).
    Hooks are called on the capturing thread."""

    def session_ready(self, session: Session, total: int) -> None:
        """The session exists (created or opened for a resume); ``total`` steps in the plan."""

    def devices_ready(self, camera: Camera, stage: Stage | None) -> None:
        """The devices are constructed (not necessarily open yet): a stop before the engine runs
        stops ``stage``."""

    def engine_started(self, engine: RunEngine) -> None:
        """The engine is about to run: pause, abort and emergency stop go through it."""

    def capture_pose(self, index: int, frameset: Any, detections: dict[str, Any],
                     reported: dict[str, float], gates: dict[str, Any]) -> None:
        """A pose's frames are on disk and its record appended."""

    def coverage(self, index: int | None, report: Any) -> None:
        """The coverage after pose ``index`` (None: the final report, with suggestions)."""

    def engine_state(self, state: str) -> None:
        """The engine changed state (running, paused, aborted, done, failed)."""

    def progress(self, done: int, total: int, message: str = "") -> None:
        """``done`` of ``total`` steps; ``message`` describes the last."""


@dataclass
class CaptureResult:
    """A finished (done or aborted) run: its summary and the session it wrote."""

    summary: RunSummary
    session: Path

    @property
    def ok(self) -> bool:
        return self.summary.state == State.DONE.value

    def to_dict(self) -> dict[str, Any]:
        return {**self.summary.to_dict(), "ok": self.ok}


@dataclass
class DryRunResult:
    """What a run would do: distinct moves, captures, estimated seconds, which limits were
    checked, whether the stage was reached, and axis -> the limits it enforces (with sources)."""

    moves: list[dict[str, float]]
    captures: int
    estimated_s: float
    limits_checked: str
    stage_opened: bool = True
    limits: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.stage_opened

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "dry_run": True, "moves": self.moves, "captures": self.captures,
                "estimated_s": self.estimated_s, "limits_checked": self.limits_checked,
                "stage_opened": self.stage_opened, "limits": self.limits}


def open_recorder(session: Session) -> Any:
    """The rerun recording of ``session``: its one ``recording.rrd``, continued on a resume."""
    from rigcal.app.output.session_recording import open_session_recording

    return open_session_recording(session)


def run_capture(options: CaptureOptions, observer: CaptureObserver | None = None, *,
                devices: OpenDevices | None = None) -> CaptureResult:
    """Run the plan (or resume the session) of ``options``; returns the run's result (state done
    or aborted). PlanError for a plan that cannot run (no camera, moves without a stage, a
    ``plan`` other than the stored one on a resume); errors of the run are raised with the
    summary as ``error.run_summary`` (app/capture/engine.py). ``devices``: devices held open by
    the caller, used instead of opening ``camera``/``stage`` specs."""
    obs = observer if observer is not None else CaptureObserver()
    plan, session, stored = _plan_and_session(options)
    camera_spec = (devices.camera_spec if devices is not None
                   else options.camera or stored.get("camera") or plan.camera)
    stage_spec = (devices.stage_spec if devices is not None
                  else options.stage or stored.get("stage") or plan.stage)
    steps = plan.steps()
    moves = any(s.position for s in steps)
    if not camera_spec:
        raise PlanError("no camera: give --camera SPEC or camera: in the plan")
    notes: list[str] = []
    if devices is not None:
        camera, stage = devices.camera, devices.stage
        if moves and stage is None:
            raise PlanError("the plan moves stage axes: connect a stage first (devices panel)")
    else:
        if moves and not stage_spec:
            raise PlanError("the plan moves stage axes but names no stage: give --stage SPEC or stage.device")
        from rigcal.drivers.specs import open_camera

        camera = open_camera(camera_spec)
        stage = open_stage_for_plan(stage_spec, plan, unlock=options.unlock, notes=notes) \
            if (stage_spec and moves) else None
    obs.devices_ready(camera, stage)
    created: list[Path] | None = None  # folders made for a new session (None: resuming one)
    if session is None:
        out = Path(options.out or time.strftime("session-%Y%m%d-%H%M%S"))
        created = [p for p in (out, *out.parents) if not p.exists()]
        session = Session.create(out, meta={
            "target": plan.target, "plan": plan.raw,
            "devices": {"camera": camera_spec, "stage": stage_spec or None}, "rig": {},
        })
    else:
        session.clean_temporaries()
    try:
        return _run_into(session, plan, camera, stage, options, obs, devices, notes, len(steps))
    except BaseException:
        if created is not None and not _holds_poses(session):
            _discard_session(session.path, created)  # a start that failed leaves nothing behind
        raise


def _run_into(session: Session, plan: Plan, camera: Camera, stage: Stage | None, options: CaptureOptions,
              obs: CaptureObserver, devices: OpenDevices | None, notes: list[str], total: int) -> CaptureResult:
    """Run ``plan`` into ``session`` (created or reopened) with its recording and truth."""
    _write_truth(session, options.truth)
    obs.session_ready(session, total)
    recording = open_recorder(session) if options.record else None
    hooks = _Hooks(recording, obs)
    try:
        summary = run_plan(plan, camera, stage, session, target=plan.target, recorder=hooks, progress=hooks,
                           home=options.home, open_devices=devices is None, on_engine=obs.engine_started)
        summary.notes[:0] = notes
    finally:
        if recording is not None:
            recording.close()
        _write_truth(session, options.truth)  # again: the truth now holds every commanded position
    return CaptureResult(summary, session.path)


def dry_run_capture(options: CaptureOptions, *, stage: Stage | None = None, stage_spec: str | None = None,
                    open_stage: bool = True) -> DryRunResult:
    """List the moves, and check every pose against the soft limits the stage enforces; nothing
    moves. ``stage``: a stage the caller holds open (its limits, and its position as the start of
    the estimate); else, with ``open_stage``, the stage of ``options``/the plan is opened (a
    serial controller's settings, e.g. GRBL's ``$20`` and ``$130``, are read then) and closed
    again. When it cannot be opened, the poses are checked against the plan's and the spec's
    limits only and the result says so (``stage_opened`` False): a dry run must not pass for a
    check of a controller it never reached. Without ``open_stage`` (the desktop program, whose
    stage is connected or not) only the plan's own ``stage.axes`` hold."""
    plan, _session, stored = _plan_and_session(options)
    steps = plan.steps()
    moves_stage = any(s.position for s in steps)
    checked, reached, limits, start = "plan stage.axes (no stage moves)", True, {}, None
    if stage is not None and moves_stage:
        name = stage_spec or "the connected stage"
        check_plan_limits(steps, stage, name)
        checked, limits, start = f"{name} soft limits", describe_limits(stage), dict(stage.position())
    elif moves_stage and not open_stage:
        checked = "plan stage.axes only (no stage connected)"
    elif moves_stage:
        spec = options.stage or stored.get("stage") or plan.stage
        if spec:
            opened = open_stage_for_plan(spec, plan)
            try:
                opened.open()
            except (RigcalError, OSError) as e:
                reached = False
                check_plan_limits(steps, opened, spec)  # the limits the driver knows unopened
                limits = describe_limits(opened)
                checked = f"plan and spec limits only ({spec} not opened: {e})"
            else:
                try:
                    check_plan_limits(steps, opened, spec)
                    limits = describe_limits(opened)
                finally:
                    opened.close()
                checked = f"{spec} soft limits"
        else:
            checked = "plan stage.axes only (no stage given)"
    # without an open stage its start position is unknown: the first move is counted as a settle
    return DryRunResult(plan.moves(), len(steps), plan.estimate_duration(start), checked, reached, limits)


def open_stage_for_plan(spec: str, plan: Plan, *, unlock: bool = False, notes: list[str] | None = None) -> Stage:
    """The stage for ``spec`` (constructed, not opened); serial controllers get the plan's axes,
    simulated ones know their own. ``unlock`` lets a GRBL controller leave an alarm lock without
    homing; for other kinds it has no effect, which is said in ``notes``."""
    from rigcal.drivers.specs import open_stage, split_spec

    kind = split_spec(spec)[0]
    kwargs: dict[str, Any] = {}
    if kind in STAGE_KINDS_WITH_AXES and plan.driver_axes:
        kwargs["axes"] = plan.driver_axes
    if unlock and kind in STAGE_KINDS_WITH_UNLOCK:
        kwargs["allow_unlock"] = True
    elif unlock and notes is not None:
        notes.append(f"--unlock has no effect on {spec}: only GRBL controllers lock themselves in alarm")
    return open_stage(spec, **kwargs)


def step_keys(plan: Plan) -> list[tuple]:
    """What a step does (not where the plan file says it), to compare a plan with a stored one."""
    return [(tuple(sorted(s.position.items())), s.repeat, s.shot, s.exposure, s.settle_s) for s in plan.steps()]


def _plan_and_session(options: CaptureOptions) -> tuple[Plan, Session | None, dict[str, Any]]:
    """The plan to run, the session to resume (None: a new one) and the device specs it stored."""
    given = options.plan if isinstance(options.plan, Plan) or options.plan is None else load_plan(options.plan)
    if options.resume is None:
        if given is None:
            raise PlanError("rigcal capture needs --plan PLAN (or --resume SESSION)")
        check_target(given)
        return given, None, {}
    session = Session.open(options.resume)
    raw = session.meta.get("plan")
    if not isinstance(raw, dict):
        raise PlanError(f"session {options.resume} has no plan in session.yaml; it cannot be resumed")
    plan = load_plan(raw)
    if given is not None and step_keys(given) != step_keys(plan):
        raise PlanError(f"the plan {given.source} differs from the plan stored in {options.resume}; "
                        "resume with the stored plan (no --plan), or capture a new session")
    stored_target = session.meta.get("target")
    if isinstance(stored_target, str | dict):
        plan.target = stored_target  # as resolved when the session was made (beside its plan file)
    check_target(plan)
    devices = session.meta.get("devices")
    return plan, session, devices if isinstance(devices, dict) else {}


def _holds_poses(session: Session) -> bool:
    """True when ``session`` has a pose record (or a log that cannot be read: keep it)."""
    try:
        return bool(session.records())
    except Exception:
        return True


def _discard_session(path: Path, created: list[Path]) -> None:
    """Remove a session made by this run that holds no pose: everything in its folder is this
    run's (a new session's folder was new or empty), then the folders made for it, innermost
    first, when empty."""
    import shutil

    for p in list(path.iterdir()) if path.is_dir() else []:
        try:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        except OSError:
            pass
    for folder in created:
        try:
            folder.rmdir()
        except OSError:
            break


def check_target(plan: Plan) -> None:
    """Refuse, before a session is made or a stage moves, a plan whose target cannot be read
    (a target file that does not exist, a short form with a typo)."""
    if plan.target is not None:
        from rigcal.app.capture.engine import resolve_target

        resolve_target(plan.target)


def _write_truth(session: Session, truth: Callable[[], dict[str, Any]] | None) -> None:
    if truth is not None:
        import yaml

        atomic_write_text(session.truth_path, yaml.safe_dump(truth(), sort_keys=False))


class _Hooks:
    """The engine's recorder and progress: the session's recording first, then the observer."""

    def __init__(self, recording: Any, observer: CaptureObserver) -> None:
        self.recording = recording
        self.observer = observer

    def capture_pose(self, index: int, frameset: Any, detections: dict[str, Any],
                     reported: dict[str, float], gates: dict[str, Any]) -> None:
        if self.recording is not None:
            self.recording.capture_pose(index, frameset, detections, reported, gates)
        self.observer.capture_pose(index, frameset, detections, reported, gates)

    def coverage(self, index: int | None, report: Any) -> None:
        if self.recording is not None:
            self.recording.coverage(index, report)
        self.observer.coverage(index, report)

    def engine_state(self, state: str) -> None:
        if self.recording is not None:
            self.recording.engine_state(state)
        self.observer.engine_state(state)

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.observer.progress(done, total, message)
