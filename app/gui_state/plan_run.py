"""The plan as the application edits it, and a run of it as the application follows it.

:class:`PlanState` holds the plan's YAML text, validates it (``app/capture/plan.py``), loads and saves
it, and gives the dry run (moves, captures, estimated duration, soft-limit check).
:class:`RunState` runs it through ``app/capture/engine.py`` ``run_plan`` into a new or resumed session
and keeps what the plan panel shows as poses land: progress, ETA, the gate results of each
pose, the coverage report (heatmaps and what is missing), and the final summary.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rigcal.app.capture.engine import State, check_plan_limits, describe_limits, run_plan
from rigcal.app.capture.plan import Plan, PlanError, parse_plan_text
from rigcal.app.capture.session import Session
from rigcal.app.output.progress import EtaEstimator
from rigcal.calib.io.atomic import atomic_write_text

from .devices import DevicesState
from .errors import log
from .observable import Observable


@dataclass
class DryRun:
    """What a run would do: distinct moves, captures, estimated seconds, which limits were checked."""

    moves: list[dict[str, float]]
    captures: int
    estimated_s: float
    limits_checked: str
    #: axis -> the limits the connected stage enforces and where they come from (engine.describe_limits)
    limits: dict[str, str] = field(default_factory=dict)


class PlanState(Observable):
    """The plan being edited. Events: ``plan`` (text, plan or error), ``saved`` (path)."""

    def __init__(self) -> None:
        super().__init__()
        self.text = ""
        self.path: Path | None = None
        self.plan: Plan | None = None
        self.error: str = ""

    def set_text(self, text: str, source: str | None = None) -> Plan:
        """Validate ``text``; the plan is kept when valid, else PlanError is raised (and kept as ``error``)."""
        self.text = text
        try:
            self.plan = parse_plan_text(text, source or (str(self.path) if self.path else "<plan editor>"))
            self.error = ""
        except PlanError as e:
            self.plan, self.error = None, str(e)
            self.notify("plan", text=text, plan=None, error=self.error)
            raise
        self.notify("plan", text=text, plan=self.plan, error="")
        return self.plan

    def set_mapping(self, data: dict[str, Any]) -> Plan:
        return self.set_text(yaml.safe_dump(data, sort_keys=False))

    def load(self, path: str | Path) -> Plan:
        p = Path(path)
        if not p.is_file():
            raise PlanError(f"plan file {p} not found; choose an existing plan YAML or write one in the editor")
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise PlanError(f"plan file {p} cannot be read: {e}") from e
        self.path = p
        return self.set_text(text, str(p))

    def save(self, path: str | Path | None = None) -> Path:
        """Write the editor's text (validated first: an invalid plan is not saved)."""
        p = Path(path) if path is not None else self.path
        if p is None:
            raise PlanError("no file name for the plan; use Save As")
        self.set_text(self.text, str(p))
        atomic_write_text(p, self.text if self.text.endswith("\n") else self.text + "\n")
        self.path = p
        self.notify("saved", path=p)
        return p

    def require(self) -> Plan:
        if self.plan is None:
            raise PlanError(self.error or "no plan: load a plan file or write one in the editor")
        return self.plan

    def dry_run(self, devices: DevicesState | None = None) -> DryRun:
        """Moves, captures and estimated duration; every pose checked against the connected
        stage's soft limits (else the plan's own ``stage.axes``). Moves nothing."""
        plan = self.require()
        steps = plan.steps()
        checked = "plan stage.axes only (no stage connected)"
        stage = devices.stage if devices is not None else None
        start = None
        limits: dict[str, str] = {}
        if stage is not None and any(s.position for s in steps):
            # the connected stage is open: its axes hold the controller's limits too
            check_plan_limits(steps, stage, devices.stage_spec)
            checked = f"{devices.stage_spec} soft limits"
            limits = describe_limits(stage)
            start = dict(stage.position())
        return DryRun(plan.moves(), len(steps), plan.estimate_duration(start), checked, limits)


@dataclass
class PoseRow:
    """One captured pose as the table shows it."""

    index: int
    description: str
    ok: bool
    failed: list[str]
    corners: dict[str, int]
    position: dict[str, float]


@dataclass
class RunProgress:
    state: str = State.IDLE.value
    done: int = 0
    total: int = 0
    message: str = ""
    eta_s: float = float("nan")
    poses: list[PoseRow] = field(default_factory=list)
    coverage: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    session: str = ""


class _RunObserver:
    """The engine's recorder and progress hooks: forwards to the rerun recording and updates the state."""

    def __init__(self, run: RunState, recording: Any, steps: dict[int, Any]) -> None:
        self.run = run
        self.recording = recording
        self.steps = steps

    def capture_pose(self, index: int, fs: Any, dets: dict[str, Any], reported: dict[str, float],
                     gates: dict[str, Any]) -> None:
        if self.recording is not None:
            self.recording.capture_pose(index, fs, dets, reported, gates)
        step = self.steps.get(index)
        row = PoseRow(index, step.describe() if step is not None else str(index), bool(gates.get("ok")),
                      list(gates.get("failed", [])), {c: len(d) for c, d in dets.items()}, dict(reported))
        self.run.progress.poses.append(row)
        self.run.notify("pose", row=row)

    def coverage(self, index: int | None, report: Any) -> None:
        hook = getattr(self.recording, "coverage", None)
        if callable(hook):
            hook(index, report)
        self.run.progress.coverage = report.to_dict()
        self.run.notify("coverage", coverage=self.run.progress.coverage, final=index is None)

    def engine_state(self, state: str) -> None:
        hook = getattr(self.recording, "engine_state", None)
        if callable(hook):
            hook(state)
        self.run.progress.state = state
        self.run.notify("state", state=state)

    def progress(self, done: int, total: int, message: str = "") -> None:
        p = self.run.progress
        p.done, p.total, p.message = done, total, message
        p.eta_s = self.run.eta.update(done, total)
        self.run.notify("progress", done=done, total=total, message=message, eta_s=p.eta_s)


class RunState(Observable):
    """A run of the plan. Events: ``state``, ``progress``, ``pose``, ``coverage``, ``finished``.

    :meth:`run` blocks (the GUI calls it in a Job); :meth:`pause`, :meth:`resume`, :meth:`abort`
    and :meth:`emergency_stop` may be called from any thread while it runs.
    """

    def __init__(self, devices: DevicesState) -> None:
        super().__init__()
        self.devices = devices
        self.engine: Any = None
        self.progress = RunProgress()
        self.eta = EtaEstimator()
        # a STOP that comes while the run is starting (no engine yet) stops it as soon as it has one
        self.stop_latch = threading.Event()
        self.pause_latch = threading.Event()  # likewise a pause: taken at the run's first checkpoint

    def _on_engine(self, engine: Any) -> None:
        self.engine = engine
        self.devices.engine = engine
        if self.stop_latch.is_set():
            engine.emergency_stop()
        elif self.pause_latch.is_set():
            engine.pause()
        self.pause_latch.clear()

    def run(self, plan: Plan, session_dir: str | Path, *, resume: bool = False,
            simulated_truth: bool = True, home: bool = False) -> dict[str, Any]:
        """Run ``plan`` on the connected devices into ``session_dir`` (a new session, or with
        ``resume`` an existing one from its first missing pose); returns the RunSummary as a dict.
        ``home`` homes the stage first; on a resume it also accepts a stage whose reference changed
        since the session was captured (app/capture/stage_reference.py) and records the new one.

        For simulated devices (``sim:`` specs) the world's truth is written to ``truth.yaml``.
        """
        dev = self.devices
        camera = dev._require_camera()
        steps = plan.steps()
        if any(s.position for s in steps) and dev.stage is None:
            raise PlanError("the plan moves stage axes: connect a stage first (devices panel)")
        if resume:
            session = Session.open(session_dir)
            session.clean_temporaries()
        else:
            session = Session.create(session_dir, meta={
                "target": plan.target, "plan": plan.raw,
                "devices": {"camera": dev.camera_spec, "stage": dev.stage_spec or None}, "rig": {},
            })
        sim = dev.camera_spec.startswith("sim:")
        if sim and simulated_truth:
            self._write_truth(session)
        from rigcal.app.output.session_recording import open_session_recording

        recording = open_session_recording(session)  # a resume continues the session's one recording
        self.progress = RunProgress(state=State.RUNNING.value, total=len(steps), session=str(session.path))
        self.eta = EtaEstimator()
        observer = _RunObserver(self, recording, {s.index: s for s in steps})
        self.notify("state", state=State.RUNNING.value)
        dev.owner = "plan"
        dev.notify("busy", owner="plan")
        t0 = time.monotonic()
        try:
            summary = run_plan(plan, camera, dev.stage, session, target=plan.target, recorder=observer,
                               progress=observer, open_devices=False, on_engine=self._on_engine, home=home)
            out = summary.to_dict()
        except Exception as e:
            out = getattr(e, "run_summary", None)
            out = out.to_dict() if out is not None else {"state": State.FAILED.value, "error": str(e)}
            self.progress.summary = out
            self.progress.state = out["state"]
            self.notify("finished", summary=out, error=e)
            raise
        finally:
            recording.close()
            self.stop_latch.clear()
            self.pause_latch.clear()
            dev.owner = ""
            dev.engine = None
            self.engine = None
            dev.notify("busy", owner="")
            if sim and simulated_truth:  # again: the truth now holds every commanded position
                self._write_truth(session)
        log.info("run of %d steps: %s in %.1f s", len(steps), out["state"], time.monotonic() - t0)
        self.progress.summary = out
        self.progress.state = out["state"]
        self.notify("finished", summary=out, error=None)
        return out

    @staticmethod
    def _write_truth(session: Session) -> None:
        from rigcal.drivers.sim.devices import current_world

        atomic_write_text(session.truth_path, yaml.safe_dump(current_world().truth_dict(), sort_keys=False))

    # ---- controls from any thread ----------------------------------------------------
    def _require_engine(self, what: str) -> Any:
        if self.engine is None:
            raise PlanError(f"cannot {what}: no plan is running")
        return self.engine

    def _starting(self) -> bool:
        return self.engine is None and self.progress.state == State.RUNNING.value

    def pause(self) -> None:
        if self._starting():
            self.pause_latch.set()
            return
        self._require_engine("pause").pause()

    def resume(self) -> None:
        if self._starting() and self.pause_latch.is_set():
            self.pause_latch.clear()
            return
        self._require_engine("resume").resume()

    def abort(self) -> None:
        self._require_engine("abort").abort("aborted from the plan panel")

    def emergency_stop(self) -> None:
        """STOP for a run that is running or about to start (the stage is stopped either way)."""
        self.stop_latch.set()
        if self.engine is not None:
            self.engine.emergency_stop()
        else:
            self.devices.stop()


def eta_text(seconds: float) -> str:
    from rigcal.app.output.progress import format_duration

    return "--:--" if not math.isfinite(seconds) else format_duration(seconds)
