"""Devices as the application shows them: what can be connected, what is, and what it does.

:func:`available_cameras` / :func:`available_stages` list the simulated devices, the V4L2
capture nodes and, for each serial port, a GRBL and a Zaber spec. :class:`DevicesState` holds the
connected camera and stage (opened from spec strings by ``rigcal.drivers.specs``), sets camera
controls with the automatic modes off, jogs within the soft limits, homes, unlocks a controller's
alarm lock (GRBL) and stops.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigcal.calib.errors import InputError
from rigcal.drivers.errors import SoftLimitError
from rigcal.drivers.protocols import Axis, Camera, CameraInfo, Stage, check_soft_limits

from .errors import log
from .observable import Observable

#: the controls the devices panel offers; values in seconds (exposure) or device units
CONTROL_NAMES = ("exposure", "gain", "focus")
#: automatic modes switched off at connect (calibration needs a fixed exposure and focus)
AUTO_OFF = ("auto_exposure", "auto_gain", "auto_focus", "auto_white_balance")

SIM_CAMERAS = (("sim:stereo", "simulated stereo head (left, right)"),
               ("sim:mono", "simulated mono camera"))
SIM_STAGES = (("sim:turntable", "simulated turntable (A, deg)"),
              ("sim:linear", "simulated linear stage (X Y Z, mm)"))


@dataclass(frozen=True)
class DeviceChoice:
    """A device the user can connect: its spec string and a line describing it."""

    spec: str
    label: str
    kind: str  # camera | stage


def available_cameras(sysfs: Path = Path("/sys/class/video4linux")) -> list[DeviceChoice]:
    """Simulated cameras, then the V4L2 capture nodes of this machine (``rigcal devices``)."""
    out = [DeviceChoice(s, label, "camera") for s, label in SIM_CAMERAS]
    try:
        from rigcal.drivers.v4l2.enumerate import list_cameras

        for c in list_cameras(sysfs):
            if c.capture and not c.error:
                out.append(DeviceChoice(f"v4l2:{c.path}", f"{c.card or c.name} ({c.bus_info})", "camera"))
    except Exception as e:  # a broken node must not hide the others nor the simulated devices
        log.warning("camera enumeration failed: %s", e)
    return out


def available_stages() -> list[DeviceChoice]:
    """Simulated stages, then a GRBL and a Zaber spec for each serial port."""
    out = [DeviceChoice(s, label, "stage") for s, label in SIM_STAGES]
    try:
        from rigcal.drivers.ports import list_ports

        for p in list_ports():
            desc = p.description + (f", USB {p.usb_id}" if p.usb_id else "")
            out.append(DeviceChoice(f"grbl:{p.device}", f"GRBL on {p.device} ({desc})", "stage"))
            out.append(DeviceChoice(f"zaber:{p.device}", f"Zaber on {p.device} ({desc})", "stage"))
    except Exception as e:
        log.warning("serial port enumeration failed: %s", e)
    return out


@dataclass
class StageReadout:
    """Where the stage says it is, and the limits of each axis."""

    position: dict[str, float] = field(default_factory=dict)
    axes: dict[str, Axis] = field(default_factory=dict)
    moving: bool = False


class DevicesState(Observable):
    """The connected camera and stage. Events: ``camera`` (connected/disconnected), ``stage``,
    ``controls`` (values read back), ``position`` (after a move), ``busy`` (owner changed).

    Methods block (opening a device, moving a stage); the GUI calls them in a :class:`Job`.
    ``owner`` names who is using the devices (``"plan"`` during a run); manual motion and
    control changes are refused meanwhile.
    """

    def __init__(self) -> None:
        super().__init__()
        self.camera: Camera | None = None
        self.camera_spec: str = ""
        self.camera_info: CameraInfo | None = None
        self.controls: dict[str, Any] = {}
        self.stage: Stage | None = None
        self.stage_spec: str = ""
        self.owner: str = ""
        self._moving = threading.Event()
        self.engine: Any = None  # the RunEngine of a running plan (its emergency_stop comes first)

    # ---- camera ------------------------------------------------------------------------
    def connect_camera(self, spec: str) -> CameraInfo:
        """Open the camera of ``spec``, switch its automatic modes off; returns its info."""
        from rigcal.drivers.specs import open_camera

        if self.camera is not None:
            self.disconnect_camera()
        cam = open_camera(spec)
        cam.open()
        try:
            info = cam.info()
            self.controls = self._auto_off(cam)
        except BaseException:
            cam.close()
            raise
        self.camera, self.camera_spec, self.camera_info = cam, spec, info
        log.info("camera %s connected: %s", spec, info)
        self.notify("camera", connected=True, spec=spec, info=info)
        self.notify("controls", values=dict(self.controls))
        return info

    @staticmethod
    def _auto_off(cam: Camera) -> dict[str, Any]:
        values = dict(cam.set_controls() or {})  # what the device reports, changing nothing
        off = {k: False for k in AUTO_OFF if k in values}
        if off:
            values.update(cam.set_controls(**off) or {})
        return values

    def disconnect_camera(self) -> None:
        cam, self.camera = self.camera, None
        spec, self.camera_spec, self.camera_info = self.camera_spec, "", None
        self.controls = {}
        if cam is not None:
            try:
                cam.close()
            finally:
                log.info("camera %s disconnected", spec)
                self.notify("camera", connected=False, spec=spec, info=None)

    def supported_controls(self) -> list[str]:
        """The panel's controls this camera reports (all of them when it reports none)."""
        known = [c for c in CONTROL_NAMES if c in self.controls]
        return known or list(CONTROL_NAMES)

    def set_controls(self, **values: float) -> dict[str, Any]:
        """Set camera controls (automatic modes stay off); returns and notifies the read-back values."""
        cam = self._require_camera()
        self._require_free("change camera controls")
        back = cam.set_controls(**values) or {}
        self.controls.update(back)
        self.notify("controls", values=dict(self.controls))
        return dict(back)

    def _require_camera(self) -> Camera:
        if self.camera is None:
            raise InputError("no camera connected; choose one in the devices panel and press Connect")
        return self.camera

    # ---- stage -------------------------------------------------------------------------
    def connect_stage(self, spec: str) -> dict[str, Axis]:
        from rigcal.drivers.specs import open_stage

        if self.stage is not None:
            self.disconnect_stage()
        st = open_stage(spec)
        st.open()
        self.stage, self.stage_spec = st, spec
        log.info("stage %s connected: axes %s", spec, st.axes)
        self.notify("stage", connected=True, spec=spec, axes=st.axes, unlockable=self.can_unlock)
        self.notify("position", readout=self.readout())
        return st.axes

    def disconnect_stage(self) -> None:
        st, self.stage = self.stage, None
        spec, self.stage_spec = self.stage_spec, ""
        if st is not None:
            try:
                st.close()
            finally:
                log.info("stage %s disconnected", spec)
                self.notify("stage", connected=False, spec=spec, axes={})

    def _require_stage(self) -> Stage:
        if self.stage is None:
            raise InputError("no stage connected; choose one in the devices panel and press Connect")
        return self.stage

    def _require_free(self, what: str) -> None:
        if self.owner:
            raise InputError(f"cannot {what} while the {self.owner} is using the devices; "
                             "pause or abort it first")

    def readout(self) -> StageReadout:
        if self.stage is None:
            return StageReadout()
        return StageReadout(position=dict(self.stage.position()), axes=dict(self.stage.axes),
                            moving=self._moving.is_set())

    def jog_target(self, axis: str, delta: float) -> dict[str, float]:
        """The absolute target of a jog of ``delta`` (axis unit) from the reported position;
        SoftLimitError (nothing sent) when it lies beyond the soft limits."""
        st = self._require_stage()
        pos = st.position()
        if axis not in pos:
            raise SoftLimitError(self.stage_spec, f"no axis {axis!r}; axes are {', '.join(st.axes)}")
        target = {axis: float(pos[axis]) + float(delta)}
        check_soft_limits(self.stage_spec, st.axes, target)
        return target

    def can_jog(self, axis: str, delta: float) -> bool:
        """True when a jog stays inside the soft limits (the panel disables the other buttons)."""
        try:
            self.jog_target(axis, delta)
        except (SoftLimitError, InputError):
            return False
        return True

    def jog(self, axis: str, delta: float) -> dict[str, float]:
        """Move ``axis`` by ``delta`` (its unit); returns the new reported position."""
        self._require_free("jog the stage")
        return self.move_to(**self.jog_target(axis, delta))

    def move_to(self, **targets: float) -> dict[str, float]:
        st = self._require_stage()
        self._require_free("move the stage")
        check_soft_limits(self.stage_spec, st.axes, targets)
        self._moving.set()
        self.notify("position", readout=self.readout())
        try:
            st.move_to(**targets)
        finally:
            self._moving.clear()
            self.notify("position", readout=self.readout())
        return dict(st.position())

    def home(self) -> dict[str, float]:
        st = self._require_stage()
        self._require_free("home the stage")
        self._moving.set()
        try:
            st.home()
        finally:
            self._moving.clear()
            self.notify("position", readout=self.readout())
        return dict(st.position())

    @property
    def can_unlock(self) -> bool:
        """The connected stage has an alarm lock an operator may leave without homing (GRBL)."""
        return callable(getattr(self.stage, "unlock", None))

    def unlock(self) -> dict[str, float]:
        """Leave the controller's alarm lock without homing (GRBL ``$X``); the operator pressing
        the button is the consent the driver asks for (``allow_unlock``, as ``--unlock`` on the
        command line), given for this unlock only. Returns the position read back."""
        st = self._require_stage()
        self._require_free("unlock the stage")
        if not self.can_unlock:
            raise InputError(f"{self.stage_spec} has no alarm lock to leave; home it or reconnect it instead")
        allowed = getattr(st, "allow_unlock", None)
        if allowed is not None:
            st.allow_unlock = True  # type: ignore[attr-defined]
        try:
            st.unlock()  # type: ignore[attr-defined]
        finally:
            if allowed is not None:
                st.allow_unlock = allowed  # type: ignore[attr-defined]
        log.warning("stage %s unlocked without homing by the operator", self.stage_spec)
        self.notify("position", readout=self.readout())
        return dict(st.position())

    def stop(self) -> None:
        """STOP: the running plan's emergency stop (stage first), else the stage's stop().
        Never raises; callable from any thread."""
        engine, stage = self.engine, self.stage
        try:
            if engine is not None:
                engine.emergency_stop()
            elif stage is not None:
                stage.stop()
        except Exception as e:  # STOP must always return; the move it stopped reports the rest
            log.error("stop raised %s: %s", type(e).__name__, e)
        log.warning("STOP pressed (engine: %s)", engine is not None)
        self.notify("stopped")

    def close(self) -> None:
        if self.engine is not None:
            self.engine.emergency_stop()
        self.disconnect_camera()
        self.disconnect_stage()
