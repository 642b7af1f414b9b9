"""The whole application's state: settings, devices, live view, plan, run, calibration,
validation, and the current session folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rigcal.app.capture.session import Session
from rigcal.app.gui_state.settings import Settings, data_dir, load_settings, save_settings, settings_path

from .calibration import CalibrationState
from .devices import DevicesState
from .errors import log
from .live import LiveView
from .observable import Observable
from .plan_run import PlanState, RunState
from .validation import ValidationState


class AppState(Observable):
    """Events: ``session`` (path or None). ``settings_file`` is where settings are saved.

    With ``host`` (a :class:`~rigcal.app.gui_state.remote.HostClient`) the devices, live view,
    run, calibration and validation are mirrors of the device host's (the window's way);
    without, they are the state objects themselves, in this process (tests, scripts).
    """

    def __init__(self, settings: Settings | None = None, settings_file: Path | None = None,
                 host: Any = None) -> None:
        super().__init__()
        self.settings_file = settings_file or settings_path()
        self.settings = settings if settings is not None else load_settings(self.settings_file)
        self.host = host
        self.plan = PlanState()
        if host is None:
            self.devices: Any = DevicesState()
            self.live: Any = LiveView()
            self.run: Any = RunState(self.devices)
            self.calibration: Any = CalibrationState()
            self.validation: Any = ValidationState()
        else:
            from .remote import HostEvents, RemoteCalibration, RemoteDevices, RemoteLive, RemoteRun, RemoteValidation

            self.host_events = HostEvents(host)
            self.devices = RemoteDevices(host)
            self.live = RemoteLive(host)
            self.run = RemoteRun(host)
            self.calibration = RemoteCalibration(host)
            self.validation = RemoteValidation(host)
        self.calibration.method = self.settings.method
        self.calibration.model = self.settings.model
        self.session: Path | None = None

    def dry_run(self) -> Any:
        """The plan's dry run against the connected stage's soft limits (in the host when there is
        one); its ``estimate`` (:class:`~rigcal.app.gui_state.plan_run.RunEstimate`) says what the
        estimated duration is made of."""
        if self.host is None:
            from .plan_run import estimate_run

            result = self.plan.dry_run(self.devices)
            # the estimate from the stage's own speeds, the settle times and the open session's poses
            result.estimate = estimate_run(self.plan.require(), self.devices.stage, self.session)
            result.estimated_s = result.estimate.seconds
            return result
        self.plan.require()
        return self.host.call("dry_run", self.plan.text, session=None if self.session is None else str(self.session))

    def open_session(self, path: str | Path) -> Session:
        s = Session.open(Path(path).resolve())  # the host process may work in another folder
        self.session = s.path
        self.settings.last_session = str(s.path)
        log.info("session %s opened", s.path)
        self.notify("session", path=s.path)
        return s

    def reopen_last(self) -> Session | None:
        """Open the session of the last run, when the settings say so and it still opens."""
        last = self.settings.last_session
        if not (self.settings.reopen_last_session and last):
            return None
        if not (Path(last) / "session.yaml").is_file():
            log.info("last session %s is gone; starting without one", last)
            return None
        return self.open_session(last)

    def new_session_dir(self) -> Path:
        """A new, not yet existing, folder for a capture: under the settings' session root, else
        under ``sessions/`` of the user's data folder (never silently in the working folder)."""
        root = Path(self.settings.session_root) if self.settings.session_root else data_dir() / "sessions"
        base = root / time.strftime("session-%Y%m%d-%H%M%S")
        path, n = base, 1
        while path.exists():
            path = base.with_name(f"{base.name}-{n}")
            n += 1
        return path

    def save_settings(self) -> Path:
        self.settings.method = self.calibration.method
        self.settings.model = self.calibration.model
        if self.devices.camera_spec:
            self.settings.camera_spec = self.devices.camera_spec
        if self.devices.stage_spec:
            self.settings.stage_spec = self.devices.stage_spec
        if self.plan.path is not None:
            self.settings.plan_path = str(self.plan.path)
        return save_settings(self.settings, self.settings_file)

    def close(self) -> None:
        if self.host is not None:
            self.host.close()  # the host stops the stage and closes the devices on its way out
            return
        self.live.stop()
        self.devices.close()
