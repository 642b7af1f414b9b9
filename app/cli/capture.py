"""``rigcal capture``: run a plan on the devices into a session folder, or resume one.

``--dry-run`` lists the moves and the estimated duration and checks every pose against the
soft limits, moving nothing. Ctrl-C, SIGTERM and SIGHUP stop the stage at once and keep what
was captured; a second one exits immediately.
"""

from __future__ import annotations

import argparse
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plan", help="plan YAML file (DESIGN.md format); with --resume, the stored plan is used")
    parser.add_argument("--out", help="new session folder (default: session-YYYYmmdd-HHMMSS)")
    parser.add_argument("--camera", help="camera spec, e.g. sim:stereo or v4l2:/dev/video0 (default: the plan's)")
    parser.add_argument("--stage", help="stage spec, e.g. sim:turntable or grbl:/dev/ttyUSB0 (default: the plan's)")
    parser.add_argument("--dry-run", action="store_true", help="print the moves and estimated duration only")
    parser.add_argument("--resume", metavar="SESSION", help="continue SESSION at its first missing pose")
    parser.add_argument("--home", action="store_true",
                        help="home the stage before the first move; with --resume, re-reference a stage "
                             "that was power-cycled or re-zeroed since the session was captured")
    parser.add_argument("--unlock", action="store_true",
                        help="GRBL: leave an alarm lock ($X) without homing, after you checked the machine")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from rigcal.app.capture.plan import PlanError, load_plan
    from rigcal.app.capture.session import Session
    from rigcal.app.cli import emit

    session: Session | None = None
    if args.resume:
        session = Session.open(args.resume)
        stored = session.meta.get("plan")
        if not isinstance(stored, dict):
            raise PlanError(f"session {args.resume} has no plan in session.yaml; it cannot be resumed")
        plan = load_plan(stored)
        if args.plan and _step_keys(load_plan(args.plan)) != _step_keys(plan):
            raise PlanError(f"--plan {args.plan} differs from the plan stored in {args.resume}; "
                            "resume without --plan, or capture a new session")
        devices = session.meta.get("devices") or {}
    else:
        if not args.plan:
            raise PlanError("rigcal capture needs --plan PLAN (or --resume SESSION)")
        plan = load_plan(args.plan)
        devices = {}
    camera_spec = args.camera or devices.get("camera") or plan.camera
    stage_spec = args.stage or devices.get("stage") or plan.stage
    steps = plan.steps()

    if args.dry_run:
        return _dry_run(args, plan, steps, stage_spec, emit)

    if not camera_spec:
        raise PlanError("no camera: give --camera SPEC or camera: in the plan")
    moves = any(s.position for s in steps)
    if moves and not stage_spec:
        raise PlanError("the plan moves stage axes but names no stage: give --stage SPEC or stage.device")

    from rigcal.drivers.specs import open_camera

    camera = open_camera(camera_spec)
    notes: list[str] = []
    stage = _open_stage(stage_spec, plan, unlock=args.unlock, notes=notes) if (stage_spec and moves) else None
    if session is None:
        out = Path(args.out or time.strftime("session-%Y%m%d-%H%M%S"))
        session = Session.create(out, meta={
            "target": plan.target, "plan": plan.raw,
            "devices": {"camera": camera_spec, "stage": stage_spec}, "rig": {},
        })
    else:
        session.clean_temporaries()

    from rigcal.app.capture.engine import State, run_plan
    from rigcal.app.output.progress import ProgressBar

    recorder = _recorder(session)
    progress = None if args.no_progress else ProgressBar()
    engines: list[Any] = []
    restore = _install_stop_signals(engines, stage)
    try:
        summary = run_plan(plan, camera, stage, session, target=plan.target, recorder=recorder,
                           progress=progress, home=args.home, on_engine=engines.append)
        summary.notes[:0] = notes
    finally:
        restore()
        close = getattr(recorder, "close", None)
        if callable(close):
            close()

    d = summary.to_dict()
    cov = summary.coverage or {}
    lines = [f"session {session.path}: {summary.state}, {summary.captured} poses captured"
             + (f" ({summary.recaptured} again: frames missing, truncated or empty)" if summary.recaptured else "")
             + (f", {summary.skipped} already there" if summary.skipped else "")
             + f", {summary.retries} retries, {summary.duration_s:.1f} s"]
    lines += [f"  note: {n}" for n in summary.notes]
    lines += [f"  step {r['index']} rejected: {'; '.join(r['failed'])}" for r in summary.rejected]
    if cov:
        from rigcal.app.capture.coverage import coverage_text

        lines += ["  " + line for line in coverage_text(cov).splitlines()]
    if summary.error:
        lines.append(f"  stopped: {summary.error}; resume with rigcal capture --resume {session.path}")
    emit(args, {"ok": summary.ok, **d}, "\n".join(lines))
    return 0 if summary.state == State.DONE.value else 1


def _dry_run(args: argparse.Namespace, plan: Any, steps: list[Any], stage_spec: str | None, emit: Any) -> int:
    """List the moves, and check every pose against the soft limits the stage enforces.

    The stage is opened (a serial controller's settings, e.g. GRBL's ``$20`` and ``$130``, are read
    then; nothing moves) and closed again. When it cannot be opened, the poses are checked against
    the plan's and the spec's limits only, the output says so, and the exit status is 1: a dry run
    must not pass for a check of a controller it never reached."""
    from rigcal.app.capture.engine import check_plan_limits, describe_limits
    from rigcal.app.output.progress import format_duration
    from rigcal.calib.errors import RigcalError

    checked, reached, limits = "plan stage.axes (no stage moves)", True, {}
    if stage_spec and any(s.position for s in steps):
        stage = _open_stage(stage_spec, plan)
        try:
            stage.open()
        except (RigcalError, OSError) as e:
            reached = False
            check_plan_limits(steps, stage, stage_spec)  # the limits the driver knows unopened
            limits = describe_limits(stage)
            checked = f"plan and spec limits only ({stage_spec} not opened: {e})"
        else:
            try:
                check_plan_limits(steps, stage, stage_spec)
                limits = describe_limits(stage)
            finally:
                stage.close()
            checked = f"{stage_spec} soft limits"
    moves = plan.moves()
    est = plan.estimate_duration(None)  # the stage's start position is unknown until it is opened
    lines = [f"{len(moves)} moves, {len(steps)} captures, estimated {format_duration(est)} ({est:.1f} s); "
             f"all poses within the {checked}"]
    lines += [f"  limits {text}" for text in limits.values()]
    lines += ["  move " + ", ".join(f"{k}={v:g}" for k, v in m.items()) for m in moves]
    emit(args, {"ok": reached, "dry_run": True, "moves": moves, "captures": len(steps),
                "estimated_s": est, "limits_checked": checked, "stage_opened": reached, "limits": limits},
         "\n".join(lines))
    return 0 if reached else 1


#: stage kinds whose drivers take the plan's axes (names, limits, controller mapping) as ``axes=``
STAGE_KINDS_WITH_AXES = ("grbl", "zaber")


#: stage kinds whose controllers lock themselves in alarm and take ``allow_unlock`` (``--unlock``)
STAGE_KINDS_WITH_UNLOCK = ("grbl",)


def _open_stage(spec: str, plan: Any, *, unlock: bool = False, notes: list[str] | None = None) -> Any:
    """The stage for ``spec``; serial controllers get the plan's axes, simulated ones know their own.
    ``unlock`` lets a GRBL controller leave an alarm lock without homing; for other kinds it has no
    effect, which is said in ``notes``."""
    from rigcal.drivers.specs import open_stage, split_spec

    kind = split_spec(spec)[0]
    options: dict[str, Any] = {}
    if kind in STAGE_KINDS_WITH_AXES and plan.driver_axes:
        options["axes"] = plan.driver_axes
    if unlock and kind in STAGE_KINDS_WITH_UNLOCK:
        options["allow_unlock"] = True
    elif unlock and notes is not None:
        notes.append(f"--unlock has no effect on {spec}: only GRBL controllers lock themselves in alarm")
    return open_stage(spec, **options)


def _step_keys(plan: Any) -> list[tuple]:
    """What a step does (not where the plan file says it), to compare a plan with a stored one."""
    return [(tuple(sorted(s.position.items())), s.repeat, s.shot, s.exposure, s.settle_s) for s in plan.steps()]


def _recorder(session: Any) -> Any:
    """The rerun recording of the session: its one ``recording.rrd``, continued on a resume
    (app/output/session_recording.py)."""
    from rigcal.app.output.session_recording import open_session_recording

    return open_session_recording(session)


#: signals that stop the stage and end the run keeping what was captured: Ctrl-C, ``kill`` (and
#: systemd, a session logout), a closed terminal. Each must hold the stage: a process that just
#: dies leaves a GRBL or Zaber controller running the move it was given.
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


def _install_stop_signals(engines: list[Any], stage: Any = None):
    """First stop signal (any of STOP_SIGNALS): emergency stop of the running engine (stage
    stopped at once, the run aborted, every captured pose kept); a second: KeyboardInterrupt.
    One that comes before the engine runs (opening, homing) stops ``stage`` and raises
    KeyboardInterrupt. A signal the parent set to be ignored (``nohup`` and SIGHUP) stays
    ignored. Returns a function that restores the previous handlers."""
    import logging
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        if engines and not engines[-1].abort_requested:
            engines[-1].emergency_stop(f"stopped by {signal.Signals(signum).name}")
            return
        if not engines and stage is not None:  # homing or opening: no engine to stop it yet
            try:
                stage.stop()
            except Exception as e:
                logging.getLogger(__name__).error("the stage did not accept the stop command (%s: %s); it "
                                                  "may still be moving", type(e).__name__, e)
        raise KeyboardInterrupt

    for name in STOP_SIGNALS:
        sig = getattr(signal, name, None)
        if sig is None or signal.getsignal(sig) is signal.SIG_IGN:
            continue  # ignored by whoever started us (nohup): the capture is meant to outlive it
        previous[sig] = signal.getsignal(sig)
        signal.signal(sig, handler)

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore
