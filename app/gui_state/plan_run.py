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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rigcal.app.capture.engine import State
from rigcal.app.capture.plan import Plan, PlanError, parse_plan_text
from rigcal.app.output.progress import EtaEstimator
from rigcal.app.services.capture import (
    CaptureObserver,
    CaptureOptions,
    DryRunResult,
    OpenDevices,
    dry_run_capture,
    run_capture,
)
from rigcal.calib.io.atomic import atomic_write_text

from .devices import DevicesState
from .errors import log
from .observable import Observable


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

    def dry_run(self, devices: DevicesState | None = None) -> DryRunResult:
        """Moves, captures and estimated duration; every pose checked against the connected
        stage's soft limits (else the plan's own ``stage.axes``). Moves nothing."""
        stage = devices.stage if devices is not None else None
        return dry_run_capture(CaptureOptions(plan=self.require()), stage=stage,
                               stage_spec=devices.stage_spec if devices is not None else None, open_stage=False)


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


class _RunObserver(CaptureObserver):
    """The capture as the plan panel follows it: updates the run's state and tells its listeners."""

    def __init__(self, run: RunState) -> None:
        self.run = run
        self.steps: dict[int, Any] = {}

    def session_ready(self, session: Any, total: int) -> None:
        self.run.progress = RunProgress(state=State.RUNNING.value, total=total, session=str(session.path))
        self.run.eta = EtaEstimator()
        self.run.notify("state", state=State.RUNNING.value)

    def engine_started(self, engine: Any) -> None:
        self.run._on_engine(engine)

    def capture_pose(self, index: int, fs: Any, dets: dict[str, Any], reported: dict[str, float],
                     gates: dict[str, Any]) -> None:
        step = self.steps.get(index)
        row = PoseRow(index, step.describe() if step is not None else str(index), bool(gates.get("ok")),
                      list(gates.get("failed", [])), {c: len(d) for c, d in dets.items()}, dict(reported))
        self.run.progress.poses.append(row)
        self.run.notify("pose", row=row)

    def coverage(self, index: int | None, report: Any) -> None:
        self.run.progress.coverage = report.to_dict()
        self.run.notify("coverage", coverage=self.run.progress.coverage, final=index is None)

    def engine_state(self, state: str) -> None:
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
            truth: Callable[[], dict[str, Any]] | None = None, home: bool = False) -> dict[str, Any]:
        """Run ``plan`` on the connected devices into ``session_dir`` (a new session, or with
        ``resume`` an existing one from its first missing pose, whose stored plan must do what
        ``plan`` does) through the capture service; returns the RunSummary as a dict. ``home``
        homes the stage first; on a resume it also accepts a stage whose reference changed since
        the session was captured (app/capture/stage_reference.py) and records the new one.
        ``truth``: the simulated world's truth, written to ``truth.yaml`` (simulated devices).
        """
        dev = self.devices
        devices = OpenDevices(dev._require_camera(), dev.stage, dev.camera_spec, dev.stage_spec or None)
        options = CaptureOptions(plan=plan, resume=session_dir if resume else None,
                                 out=None if resume else session_dir, home=home, truth=truth)
        observer = _RunObserver(self)
        observer.steps = {s.index: s for s in plan.steps()}
        dev.owner = "plan"
        dev.notify("busy", owner="plan")
        t0 = time.monotonic()
        try:
            out = run_capture(options, observer, devices=devices).to_dict()
        except Exception as e:
            out = getattr(e, "run_summary", None)
            out = out.to_dict() if out is not None else {"state": State.FAILED.value, "error": str(e)}
            self.progress.summary = out
            self.progress.state = out["state"]
            self.notify("finished", summary=out, error=e)
            raise
        finally:
            self.stop_latch.clear()
            self.pause_latch.clear()
            dev.owner = ""
            dev.engine = None
            self.engine = None
            dev.notify("busy", owner="")
        log.info("run of %d steps: %s in %.1f s", len(observer.steps), out["state"], time.monotonic() - t0)
        self.progress.summary = out
        self.progress.state = out["state"]
        self.notify("finished", summary=out, error=None)
        return out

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


@dataclass
class RunEstimate:
    """How long a run of the plan takes, and from what: ``moves_s`` the stage's own motion
    times, ``settle_s`` the plan's settle times, ``poses_s`` capture and detection per pose
    (measured on the open session when it has poses, else the plan's ``grab_s`` per shot)."""

    seconds: float
    moves_s: float
    settle_s: float
    poses_s: float
    basis: list[str]


def _move_s(stage: Any, plan: Any, start: dict[str, float], target: dict[str, float]) -> float | None:
    """Seconds of one move from ``start`` to ``target``: the stage's own motion profile
    (``move_duration``, the axes moving together), else the plan's axis ``speed``; None: unknown."""
    if stage is not None and hasattr(stage, "move_duration"):
        here = stage.position()
        scale = float(getattr(stage, "time_scale", 1.0))
        # a move's time depends on its distance: measured as the same distance from where the stage is
        return scale * max((float(stage.move_duration(**{a: here[a] + (v - start.get(a, v))}))
                            for a, v in target.items() if a in here), default=0.0)
    if all(plan.speeds.get(a, 0.0) > 0 for a in target):
        return max((abs(v - start.get(a, v)) / plan.speeds[a] for a, v in target.items()), default=0.0)
    return None


def measured_pose_s(session_dir: str | Path | None) -> tuple[float, int] | None:
    """Median seconds between consecutive poses of a captured session (grab, gates, detection and
    the move between them), and how many intervals it is from; None without two poses."""
    if session_dir is None:
        return None
    from rigcal.app.capture.session import Session

    try:
        times = sorted(r.time for r in Session.open(session_dir).records())
    except Exception:
        return None
    gaps = [b - a for a, b in zip(times, times[1:], strict=False) if b > a]
    if not gaps:
        return None
    gaps.sort()
    return gaps[len(gaps) // 2], len(gaps)


def estimate_run(plan: Any, stage: Any = None, session_dir: str | Path | None = None) -> RunEstimate:
    """The run's duration from the stage's real speeds, the settle times and the capture and
    detection time per pose measured on ``session_dir`` (see :class:`RunEstimate`)."""
    steps = plan.steps()
    pos = dict(stage.position()) if stage is not None else {}
    moves = settle = 0.0
    unknown = 0
    step_moves: list[float] = []
    for st in steps:
        t = 0.0
        if st.position and st.position != {k: pos.get(k) for k in st.position}:
            m = _move_s(stage, plan, pos, st.position)
            unknown += m is None
            moves += m or 0.0
            settle += st.settle_s
            t = (m or 0.0) + st.settle_s
            pos.update(st.position)
        step_moves.append(t)
    basis = []
    if stage is not None and hasattr(stage, "move_duration"):
        basis.append(f"moves {moves:.1f} s from the stage's own speeds and accelerations")
    elif unknown:
        basis.append(f"moves: {unknown} of unknown time (no stage speeds; give each axis a speed in the plan)")
    else:
        basis.append(f"moves {moves:.1f} s from the plan's axis speeds")
    basis.append(f"settle {settle:.1f} s ({plan.settle_s:g} s after each move)")
    measured = measured_pose_s(session_dir)
    if measured is not None:
        gap, n = measured
        mean_move = sum(step_moves) / max(len(step_moves), 1)
        per_pose = max(gap - mean_move, 0.0)
        basis.append(f"capture and detection {per_pose:.2f} s per pose, measured over {n} poses of the open session")
    else:
        shots = [getattr(st, "shots", 1) or 1 for st in steps]
        per_pose = plan.grab_s * (sum(shots) / max(len(shots), 1))
        basis.append(f"capture {per_pose:.2f} s per pose from the plan's grab_s (no poses measured yet)")
    poses = per_pose * len(steps)
    return RunEstimate(moves + settle + poses, moves, settle, poses, basis)


def session_pose_rows(session_dir: str | Path) -> list[PoseRow]:
    """The pose table of a captured session, as the run showed it: step, pose, gates, corners
    (from the stored detections) and the stage's reported position."""
    from rigcal.app.capture.detections import load_detections
    from rigcal.app.capture.plan import load_plan
    from rigcal.app.capture.session import Session

    session = Session.open(session_dir)
    try:
        steps = {i: st for i, st in enumerate(load_plan(session.meta["plan"]).steps())}
    except Exception:
        steps = {}
    rows = []
    for r in session.records():
        step = steps.get(r.index)
        failed = [name for name, g in r.gates.items() if isinstance(g, dict) and g.get("ok") is False]
        dets = load_detections(session, r.index) or {}
        rows.append(PoseRow(r.index, step.describe() if step is not None else str(r.index), r.ok, failed,
                            {c: len(d) for c, d in dets.items()}, dict(r.reported)))
    return rows
