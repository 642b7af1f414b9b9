"""The device host: a separate process that owns the devices and does the heavy work.

The window's process only draws. Rendering simulated frames, detecting targets, running a plan
and solving a calibration all hold the Python interpreter for long stretches; in a thread of the
window's process they would stall its event loop (measured: 180 ms with one numpy-busy thread
where a busy child process costs 40 ms on the same loaded machine). So the devices, the live
view, the plan run, the calibration, the validation and the export live in this process, which
runs the same state objects the tests drive in-process (devices.py, live.py, plan_run.py, …).

Messages over one ``multiprocessing`` pipe, both ways, plain picklable data:

- window → host: ``("call", id, command, args, kwargs)`` run one after the other in a worker
  thread; ``("control", name, args)`` run at once in the reading thread (STOP, pause, resume,
  abort, cancel, live-view stop), also while a call is running; ``("quit",)``.
- host → window: ``("ready",)``; ``("result", id, value)``; ``("error", id, packed_error)``;
  ``("event", source, name, data)`` for every notification of a state object, and the stage
  position every :data:`POSITION_PERIOD_S` while a stage is connected.
"""

from __future__ import annotations

import importlib
import os
import queue
import threading
import traceback
from pathlib import Path
from typing import Any

from .errors import log, setup_logging

POSITION_PERIOD_S = 0.15
#: live frames go to the window at most this often, at most this wide (it shows them smaller still)
LIVE_SEND_FPS = 15.0
LIVE_SEND_WIDTH = 640
#: the host yields the CPU to the window's process (nice values: higher = lower priority)
HOST_NICE = 5


# ---- errors across the process boundary ----------------------------------------------------
def pack_error(e: BaseException) -> tuple[str, str, str, str]:
    """(module, class name, message, traceback text): exceptions whose ``__init__`` takes other
    arguments than their message (DeviceError(device, message)) do not survive pickling."""
    tb = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    return type(e).__module__, type(e).__qualname__, str(e), tb


def unpack_error(packed: tuple[str, str, str, str]) -> BaseException:
    """The exception of the same class with the same message; ``remote_traceback`` holds the host's traceback."""
    module, name, message, tb = packed
    cls: Any = RuntimeError
    try:
        obj: Any = importlib.import_module(module)
        for part in name.split("."):
            obj = getattr(obj, part)
        if isinstance(obj, type) and issubclass(obj, BaseException):
            cls = obj
    except (ImportError, AttributeError):
        message = f"{module}.{name}: {message}"
    try:
        e = cls.__new__(cls)
        e.args = (message,)
    except TypeError:
        e = RuntimeError(f"{module}.{name}: {message}")
    e.remote_traceback = tb
    return e


def _sanitize(data: dict[str, Any]) -> dict[str, Any]:
    return {k: (("__error__", pack_error(v)) if isinstance(v, BaseException) else v) for k, v in data.items()}


def restore(data: dict[str, Any]) -> dict[str, Any]:
    return {k: (unpack_error(v[1]) if isinstance(v, tuple) and len(v) == 2 and v[0] == "__error__" else v)
            for k, v in data.items()}


def shrink_frame(frame: Any, width: int) -> Any:
    """A copy of a LiveFrame whose images are at most ``width`` pixels wide, corners scaled with
    them (pixel centres: u -> (u + 0.5) s - 0.5); the measures are those of the full frame."""
    import dataclasses

    import cv2
    import numpy as np

    streams = {}
    for cam, sv in frame.streams.items():
        h, w = sv.image.shape[:2]
        if w <= width:
            streams[cam] = sv
            continue
        s = width / w
        img = cv2.resize(sv.image, (width, max(int(round(h * s)), 1)), interpolation=cv2.INTER_AREA)
        q = (np.asarray(sv.q, dtype=float) + 0.5) * s - 0.5
        streams[cam] = dataclasses.replace(sv, image=img, q=q)
    return dataclasses.replace(frame, streams=streams)


# ---- the host ---------------------------------------------------------------------------------
class Host:
    """The state objects of the host process and the commands the window may send."""

    def __init__(self, send: Any, rig: Any = None) -> None:
        from .calibration import CalibrationState
        from .devices import DevicesState
        from .live import LiveView
        from .plan_run import RunState
        from .validation import ValidationState

        self.send = send
        self.rig = rig  # the simulated rig (app/demos/sim_rig.py) that sim: specs open, or None
        self.devices = DevicesState()
        self.live = LiveView()
        self.run = RunState(self.devices)
        self.calibration = CalibrationState()
        self.validation = ValidationState()
        self.cancels: dict[int, threading.Event] = {}
        self.runs_pending = 0  # run calls received and not yet finished (a STOP must reach them)
        self._live_sent = 0.0
        for name in ("devices", "run", "calibration", "validation"):
            getattr(self, name).subscribe(lambda e, d, name=name: self.send(("event", name, e, _sanitize(d))))
        self.live.subscribe(self._live_event)

    def _live_event(self, event: str, data: dict[str, Any]) -> None:
        if event == "frame":
            import time

            now = time.monotonic()
            if now - self._live_sent < 1.0 / LIVE_SEND_FPS:
                return  # the window draws the newest frame only; the rest would only fill the pipe
            self._live_sent = now
            data = {"frame": shrink_frame(data["frame"], LIVE_SEND_WIDTH)}
        self.send(("event", "live", event, _sanitize(data)))

    # ---- calls (worker thread) ------------------------------------------------------------
    def call(self, call_id: int, command: str, args: tuple, kwargs: dict[str, Any]) -> Any:
        d = self.devices
        if command in ("connect_camera", "disconnect_camera", "connect_stage", "disconnect_stage", "set_controls",
                       "jog", "move_to", "home", "unlock"):
            return getattr(d, command)(*args, **kwargs)
        if command == "live_start":
            (target_spec,) = args
            self.live.start(d._require_camera(), self._live_target(target_spec))
            return True
        if command == "dry_run":
            from .plan_run import PlanState, estimate_run

            ps = PlanState()
            ps.set_text(args[0])
            result = ps.dry_run(d)
            result.estimate = estimate_run(ps.require(), d.stage, kwargs.get("session"))
            result.estimated_s = result.estimate.seconds
            return result
        if command == "run":
            from rigcal.app.capture.plan import load_plan

            raw, session_dir = args
            simulated = self.rig is not None and self.devices.camera_spec.startswith("sim:")
            return self.run.run(load_plan(raw), session_dir, truth=self.rig.truth if simulated else None, **kwargs)
        if command == "calibrate":
            cancel = self.cancels.setdefault(call_id, threading.Event())
            try:
                return self.calibration.run(args[0], cancel, **kwargs)
            finally:
                self.cancels.pop(call_id, None)
        if command == "validate":
            return self.validation.validate(*args, **kwargs)
        if command == "export":
            written = self.validation.export(*args, **kwargs)
            return written, dict(self.validation.refits), dict(self.validation.failed)
        raise ValueError(f"unknown host command {command!r}")

    def _live_target(self, spec: Any) -> Any:
        if spec is not None:
            from rigcal.app.capture.engine import resolve_target

            return resolve_target(spec)
        if self.rig is not None and self.devices.camera_spec.startswith("sim:"):
            return self.rig.target
        return None

    # ---- controls (reading thread, at once) -------------------------------------------------
    def control(self, name: str, args: tuple) -> None:
        if name == "stop":
            if self.runs_pending:
                self.run.emergency_stop()  # also a run still starting, or queued behind another call
            else:
                self.devices.stop()
        elif name in ("pause", "resume", "abort"):
            getattr(self.run, name)()
        elif name == "cancel":
            ev = self.cancels.setdefault(int(args[0]), threading.Event())
            ev.set()
        elif name == "live_stop":
            self.live.stop()
        else:
            raise ValueError(f"unknown host control {name!r}")

    def position_loop(self, stop: threading.Event) -> None:
        last = None
        while not stop.wait(POSITION_PERIOD_S):
            if self.devices.stage is None:
                last = None
                continue
            try:
                ro = self.devices.readout()
            except Exception as e:  # a stage that went away: the next move reports it in full
                log.warning("position poll failed: %s", e)
                continue
            key = (tuple(sorted(ro.position.items())), ro.moving)
            if key != last:
                self.send(("event", "devices", "position", {"readout": ro}))
                last = key

    def close(self) -> None:
        self.live.stop()
        self.devices.close()


def host_main(conn: Any, config: dict[str, Any]) -> None:
    """The host process: ``config`` holds ``log`` (log file path), ``rig`` (a function of
    ``world`` that makes the simulated rig this process' ``sim:`` specs open, e.g.
    ``app/demos/sim_rig.py`` ``simulated_rig``; None: no simulated rig) and ``world`` (its
    parameters, or None for the default world)."""
    if config.get("log"):
        setup_logging(Path(config["log"]))
    try:
        os.nice(HOST_NICE)
    except (AttributeError, OSError):
        pass
    make_rig = config.get("rig")
    rig = make_rig(config.get("world")) if callable(make_rig) else None
    lock = threading.Lock()

    def send(msg: Any) -> None:
        with lock:
            try:
                conn.send(msg)
            except (BrokenPipeError, OSError):
                pass  # the window is gone; the reading loop ends on its own

    host = Host(send, rig)
    calls: queue.Queue = queue.Queue()
    stop = threading.Event()

    def worker() -> None:
        while True:
            item = calls.get()
            if item is None:
                return
            call_id, command, args, kwargs = item
            try:
                send(("result", call_id, host.call(call_id, command, args, kwargs)))
            except BaseException as e:  # every failure goes back to the window that asked
                log.error("host command %s failed", command, exc_info=(type(e), e, e.__traceback__))
                send(("error", call_id, pack_error(e)))
            finally:
                if command == "run":
                    host.runs_pending -= 1
                    if not host.runs_pending:
                        host.run.stop_latch.clear()  # a STOP belongs to the runs it was pressed during

    threads = [threading.Thread(target=worker, name="rigcal-host-worker", daemon=True),
               threading.Thread(target=host.position_loop, args=(stop,), name="rigcal-host-position", daemon=True)]
    for t in threads:
        t.start()
    send(("ready",))
    log.info("device host %d ready", os.getpid())
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            if msg[0] == "call":
                _, call_id, command, args, kwargs = msg
                if command == "calibrate":
                    host.cancels.setdefault(call_id, threading.Event())
                elif command == "run":
                    host.runs_pending += 1
                calls.put((call_id, command, args, kwargs))
            elif msg[0] == "control":
                try:
                    host.control(msg[1], tuple(msg[2]))
                except BaseException as e:
                    log.error("host control %s failed: %s", msg[1], e)
                    send(("event", "host", "control_failed", {"name": msg[1], "error": ("__error__", pack_error(e))}))
            elif msg[0] == "quit":
                break
    finally:
        stop.set()
        try:
            host.close()
        finally:
            calls.put(None)
            log.info("device host %d stopped", os.getpid())
