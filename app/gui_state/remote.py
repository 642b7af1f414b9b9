"""The window's side of the device host: a client and mirrors of the host's state objects.

:class:`HostClient` starts the host process (``host.py``), sends calls and controls, and reads
the host's messages in a thread. The mirrors (:class:`RemoteDevices`, :class:`RemoteLive`,
:class:`RemoteRun`, :class:`RemoteCalibration`, :class:`RemoteValidation`) have the methods and
attributes the panels use, keep the last state the host reported, and re-emit the host's
notifications to their own listeners. Calls block the calling thread (a Job), never the window.
"""

from __future__ import annotations

import itertools
import multiprocessing
import threading
import time
from pathlib import Path
from typing import Any

from rigcal.drivers.errors import SoftLimitError
from rigcal.drivers.protocols import check_soft_limits

from .devices import CONTROL_NAMES, StageReadout
from .errors import log, log_file
from .host import restore, unpack_error
from .observable import Observable
from .plan_run import RunProgress

#: modules the forkserver imports once, so that every host after the first starts in a fraction of a second
PRELOAD = ["rigcal.app.gui_state.host", "rigcal.app.gui_state.devices", "rigcal.app.gui_state.plan_run",
           "rigcal.app.gui_state.calibration", "rigcal.app.gui_state.validation", "rigcal.app.output.recording",
           "rigcal.calib.detect", "rigcal.calib.rig_from_boards", "rigcal.app.demos.sim_rig"]


class HostError(RuntimeError):
    """The device host process is not running (it did not start, or it died)."""


class _Pending:
    def __init__(self) -> None:
        self.done = threading.Event()
        self.value: Any = None
        self.error: BaseException | None = None


class HostClient:
    """Starts the host process and talks to it. ``rig``: a module-level function of ``world``
    (the simulated world's parameters) that the host calls to make its simulated rig (None:
    none)."""

    def __init__(self, world: dict[str, Any] | None = None, start_timeout_s: float = 60.0, *,
                 rig: Any = None) -> None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        self.conn, child = ctx.Pipe()
        lf = log_file()
        self.proc = ctx.Process(target=_host_entry, args=(child, {"log": str(lf) if lf else None, "world": world,
                                                            "rig": rig}),
                                name="rigcal-device-host", daemon=True)
        self.proc.start()
        child.close()
        self._ids = itertools.count(1)
        self._pending: dict[int, _Pending] = {}
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self.mirrors: dict[str, Any] = {}
        self.ready = threading.Event()
        self.closed = False
        self.reader = threading.Thread(target=self._read, name="rigcal-host-reader", daemon=True)
        self.reader.start()
        deadline = time.monotonic() + start_timeout_s
        while not self.ready.wait(0.05):
            if not self.proc.is_alive():
                raise HostError(f"the device host process ended at start (exit code {self.proc.exitcode}); "
                                "the log file and the terminal say why")
            if time.monotonic() > deadline:
                self.proc.terminate()
                raise HostError(f"the device host did not start within {start_timeout_s:g} s; see the log file")

    def _send(self, msg: Any) -> None:
        if self.closed or not self.proc.is_alive():
            raise HostError("the device host is not running; restart rigcal (the log file says why it stopped)")
        with self._send_lock:
            self.conn.send(msg)

    def _read(self) -> None:
        while True:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "ready":
                self.ready.set()
            elif kind in ("result", "error"):
                with self._lock:
                    p = self._pending.pop(msg[1], None)
                if p is not None:
                    if kind == "result":
                        p.value = msg[2]
                    else:
                        p.error = unpack_error(msg[2])
                    p.done.set()
            elif kind == "event":
                _, source, event, data = msg
                m = self.mirrors.get(source)
                if m is not None:
                    try:
                        m.apply(event, restore(data))
                    except Exception:
                        log.exception("mirror %s failed on %s", source, event)
        # the host is gone: every waiting call fails with a message that says so
        with self._lock:
            pending, self._pending = self._pending, {}
        for p in pending.values():
            p.error = HostError("the device host stopped while working; restart rigcal (see the log file)")
            p.done.set()

    def call(self, command: str, *args: Any, cancel: threading.Event | None = None, **kwargs: Any) -> Any:
        """Run ``command`` in the host and return its result (raises the host's error)."""
        call_id = next(self._ids)
        p = _Pending()
        with self._lock:
            self._pending[call_id] = p
        self._send(("call", call_id, command, args, kwargs))
        cancelled = False
        while not p.done.wait(0.05):
            if cancel is not None and cancel.is_set() and not cancelled:
                self.control("cancel", call_id)
                cancelled = True
        if p.error is not None:
            raise p.error
        return p.value

    def control(self, name: str, *args: Any) -> None:
        """Act at once in the host (also while a call runs)."""
        self._send(("control", name, args))

    def close(self, timeout_s: float = 10.0) -> None:
        if self.closed:
            return
        try:
            self._send(("quit",))
        except (HostError, OSError):
            pass
        self.closed = True
        self.proc.join(timeout_s)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        self.conn.close()


def _host_entry(conn: Any, config: dict[str, Any]) -> None:
    from .host import host_main

    host_main(conn, config)


class _Mirror(Observable):
    def __init__(self, client: HostClient, name: str) -> None:
        super().__init__()
        self.client = client
        client.mirrors[name] = self

    def apply(self, event: str, data: dict[str, Any]) -> None:
        self.notify(event, **data)


class HostEvents(_Mirror):
    """The host's own notices (``control_failed``: a STOP, pause or cancel it could not do)."""

    def __init__(self, client: HostClient) -> None:
        super().__init__(client, "host")


class RemoteDevices(_Mirror):
    """The host's DevicesState as the panels see it; ``camera`` is the CameraInfo when connected."""

    def __init__(self, client: HostClient) -> None:
        super().__init__(client, "devices")
        self.camera: Any = None
        self.camera_info: Any = None
        self.camera_spec = ""
        self.controls: dict[str, Any] = {}
        self.stage: Any = None
        self.stage_spec = ""
        self.can_unlock = False  # the host's stage has an alarm lock to leave (GRBL)
        self.owner = ""
        self._readout = StageReadout()

    def apply(self, event: str, data: dict[str, Any]) -> None:
        if event == "camera":
            self.camera = self.camera_info = data.get("info")
            self.camera_spec = data["spec"] if data["connected"] else ""
            if not data["connected"]:
                self.controls = {}
        elif event == "controls":
            self.controls = dict(data["values"])
        elif event == "stage":
            self.stage = dict(data.get("axes") or {}) if data["connected"] else None
            self.stage_spec = data["spec"] if data["connected"] else ""
            self.can_unlock = bool(data.get("unlockable")) and bool(data["connected"])
            if not data["connected"]:
                self._readout = StageReadout()
        elif event == "position":
            self._readout = data["readout"]
        elif event == "busy":
            self.owner = data["owner"]
        super().apply(event, data)

    def connect_camera(self, spec: str) -> Any:
        return self.client.call("connect_camera", spec)

    def disconnect_camera(self) -> None:
        self.client.call("disconnect_camera")

    def connect_stage(self, spec: str) -> Any:
        return self.client.call("connect_stage", spec)

    def disconnect_stage(self) -> None:
        self.client.call("disconnect_stage")

    def set_controls(self, **values: float) -> dict[str, Any]:
        return self.client.call("set_controls", **values)

    def jog(self, axis: str, delta: float) -> dict[str, float]:
        return self.client.call("jog", axis, delta)

    def move_to(self, **targets: float) -> dict[str, float]:
        return self.client.call("move_to", **targets)

    def home(self) -> dict[str, float]:
        return self.client.call("home")

    def unlock(self) -> dict[str, float]:
        return self.client.call("unlock")

    def stop(self) -> None:
        """STOP: sent at once; the host stops the stage before anything else. Never raises."""
        try:
            self.client.control("stop")
        except Exception as e:
            log.error("STOP could not be sent: %s", e)

    def readout(self) -> StageReadout:
        return self._readout

    def supported_controls(self) -> list[str]:
        known = [c for c in CONTROL_NAMES if c in self.controls]
        return known or list(CONTROL_NAMES)

    def can_jog(self, axis: str, delta: float) -> bool:
        ro = self._readout
        if self.stage is None or axis not in ro.position:
            return False
        try:
            check_soft_limits(self.stage_spec, self.stage, {axis: ro.position[axis] + float(delta)})
        except SoftLimitError:
            return False
        return True


class RemoteLive(_Mirror):
    def __init__(self, client: HostClient) -> None:
        super().__init__(client, "live")
        self.running = False
        self.latest: Any = None
        self.frames = 0

    def apply(self, event: str, data: dict[str, Any]) -> None:
        if event == "frame":
            self.latest = data["frame"]
            self.frames += 1
        elif event == "stopped":
            self.running = False
        super().apply(event, data)

    def start(self, camera: Any = None, target: Any = None) -> None:
        """Start grabbing in the host; ``target`` is a target spec (None: the simulated world's)."""
        self.running = True
        try:
            self.client.call("live_start", target)
        except BaseException:
            self.running = False
            raise

    def stop(self) -> None:
        if self.running:
            self.client.control("live_stop")
        self.running = False


class RemoteRun(_Mirror):
    def __init__(self, client: HostClient) -> None:
        super().__init__(client, "run")
        self.progress = RunProgress()

    @property
    def active(self) -> bool:
        return self.progress.state in ("running", "paused", "stopping")

    def apply(self, event: str, data: dict[str, Any]) -> None:
        p = self.progress
        if event == "state":
            if data["state"] == "running" and p.state not in ("running", "paused"):
                self.progress = p = RunProgress(state="running")
            p.state = data["state"]
        elif event == "progress":
            p.done, p.total, p.message, p.eta_s = data["done"], data["total"], data["message"], data["eta_s"]
        elif event == "pose":
            p.poses.append(data["row"])
        elif event == "coverage":
            p.coverage = data["coverage"]
        elif event == "finished":
            p.summary, p.state = data["summary"], data["summary"]["state"]
        super().apply(event, data)

    def run(self, plan: Any, session_dir: str | Path, *, resume: bool = False, home: bool = False) -> dict[str, Any]:
        return self.client.call("run", plan.raw, str(session_dir), resume=resume, home=home)

    def pause(self) -> None:
        self.client.control("pause")

    def resume(self) -> None:
        self.client.control("resume")

    def abort(self) -> None:
        self.client.control("abort")

    def emergency_stop(self) -> None:
        self.client.control("stop")


class RemoteCalibration(_Mirror):
    def __init__(self, client: HostClient) -> None:
        from .calibration import CalibrationState

        super().__init__(client, "calibration")
        self.methods = CalibrationState.methods
        self.models = CalibrationState.models
        self.method = "bundle"
        self.model = "auto"
        self.options: dict[str, Any] = {}
        self.detector = "auto"
        self.outcome: Any = None

    def apply(self, event: str, data: dict[str, Any]) -> None:
        if event == "finished":
            self.outcome = data["outcome"]
        super().apply(event, data)

    def run(self, session_dir: str | Path, cancel: threading.Event | None = None, *,
            method: str | None = None, model: str | None = None, options: dict[str, Any] | None = None,
            detector: str | None = None) -> Any:
        self.outcome = self.client.call("calibrate", str(session_dir), cancel=cancel,
                                        method=method or self.method, model=model or self.model,
                                        options=dict(self.options if options is None else options),
                                        detector=detector or self.detector)
        return self.outcome


class RemoteValidation(_Mirror):
    def __init__(self, client: HostClient) -> None:
        super().__init__(client, "validation")
        self.outcome: Any = None
        self.exported: list[str] = []
        self.refits: dict[str, float] = {}
        self.failed: dict[str, str] = {}

    def validate(self, session_dir: str | Path, calibration: str | Path | None = None,
                 tolerances: dict[str, Any] | None = None) -> Any:
        self.outcome = self.client.call("validate", str(session_dir), None if calibration is None else str(calibration),
                                        tolerances)
        return self.outcome

    def export(self, calibration: str | Path, formats: list[str], out_dir: str | Path | None = None,
               approximate: bool = False) -> list[str]:
        self.exported, self.refits, self.failed = self.client.call("export", str(calibration), list(formats),
                                                      None if out_dir is None else str(out_dir), approximate)
        return self.exported
