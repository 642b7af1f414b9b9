"""``rigcal capture``: run a plan on the devices into a session folder, or resume one.

``--dry-run`` lists the moves and the estimated duration and checks every pose against the
soft limits, moving nothing. Ctrl-C, SIGTERM and SIGHUP stop the stage at once and keep what
was captured; a second one exits immediately.
"""

from __future__ import annotations

import argparse
from typing import Any

#: shown at the end of ``rigcal capture --help``
EXAMPLES = (
    "rigcal capture --plan plan.yaml --dry-run",
    "rigcal capture --plan plan.yaml --out session-1",
    "rigcal capture --resume session-1 --home",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plan", help="plan YAML file: cameras, stage, target and poses (see \"Pointing it at real "
                        "hardware\" "
                        "in the README); with --resume, the stored plan is used")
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
    from rigcal.app.cli import emit
    from rigcal.app.services.capture import CaptureOptions, dry_run_capture, run_capture

    options = CaptureOptions(plan=args.plan, resume=args.resume, out=args.out, camera=args.camera,
                             stage=args.stage, home=args.home, unlock=args.unlock)
    if args.dry_run:
        d = dry_run_capture(options)
        lines = [f"{len(d.moves)} moves, {d.captures} captures, estimated {_duration(d.estimated_s)} "
                 f"({d.estimated_s:.1f} s); all poses within the {d.limits_checked}"]
        lines += [f"  limits {text}" for text in d.limits.values()]
        lines += ["  move " + ", ".join(f"{k}={v:g}" for k, v in m.items()) for m in d.moves]
        emit(args, d.to_dict(), "\n".join(lines))
        return 0 if d.ok else 1

    from rigcal.app.output.progress import wants_progress

    observer = _terminal_observer(progress=wants_progress(args))  # none under --json either
    restore = _install_stop_signals(observer)
    try:
        result = run_capture(options, observer)
    finally:
        restore()
    summary, cov = result.summary, result.summary.coverage or {}
    lines = [f"session {result.session}: {summary.state}, {summary.captured} poses captured"
             + (f" ({summary.recaptured} again: frames missing, truncated or empty)" if summary.recaptured else "")
             + (f", {summary.skipped} already there" if summary.skipped else "")
             + f", {summary.retries} retries, {summary.duration_s:.1f} s"]
    lines += [f"  note: {n}" for n in summary.notes]
    lines += [f"  step {r['index']} rejected: {'; '.join(r['failed'])}" for r in summary.rejected]
    if cov:
        from rigcal.app.capture.coverage import coverage_text

        lines += ["  " + line for line in coverage_text(cov).splitlines()]
    if summary.error:
        lines.append(f"  stopped: {summary.error}; resume with rigcal capture --resume {result.session}")
    emit(args, result.to_dict(), "\n".join(lines))
    return 0 if result.ok else 1


def _duration(seconds: float) -> str:
    from rigcal.app.output.progress import format_duration

    return format_duration(seconds)


def _terminal_observer(progress: bool) -> Any:
    """The capture as the terminal follows it: a progress bar on stderr (unless ``progress`` is
    False), and the stage and the engine that a stop signal must reach (``stage``, ``engine``;
    see :func:`_install_stop_signals`). Built here, not at import, so that ``--help`` stays light."""
    from rigcal.app.output.progress import ProgressBar
    from rigcal.app.services.capture import CaptureObserver

    class TerminalObserver(CaptureObserver):
        def __init__(self) -> None:
            self.bar = ProgressBar() if progress else None
            self.stage: Any = None
            self.engine: Any = None

        def devices_ready(self, camera: Any, stage: Any) -> None:
            self.stage = stage

        def engine_started(self, engine: Any) -> None:
            self.engine = engine

        def progress(self, done: int, total: int, message: str = "") -> None:
            if self.bar is not None:
                self.bar.progress(done, total, message)

    return TerminalObserver()


#: signals that stop the stage and end the run keeping what was captured: Ctrl-C, ``kill`` (and
#: systemd, a session logout), a closed terminal. Each must hold the stage: a process that just
#: dies leaves a GRBL or Zaber controller running the move it was given.
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")


def _install_stop_signals(target: Any):
    """First stop signal (any of STOP_SIGNALS): emergency stop of ``target.engine``, the running
    engine (stage stopped at once, the run aborted, every captured pose kept); a second:
    KeyboardInterrupt. One that comes before the engine runs (opening, homing) stops
    ``target.stage`` and raises KeyboardInterrupt. A signal the parent set to be ignored
    (``nohup`` and SIGHUP) stays ignored. Returns a function that restores the previous handlers."""
    import logging
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {}

    def handler(signum: int, frame: Any) -> None:
        engine, stage = target.engine, target.stage
        if engine is not None and not engine.abort_requested:
            engine.emergency_stop(f"stopped by {signal.Signals(signum).name}")
            return
        if engine is None and stage is not None:  # homing or opening: no engine to stop it yet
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
