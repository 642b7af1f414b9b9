"""The main window: an always-visible STOP, the session, and the five panels as tabs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from PySide6.QtCore import QSize, Qt
from PySide6.QtWidgets import (
    QFileDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QPushButton,
    QSizePolicy,
    QTabWidget,
    QToolBar,
)

from rigcal.app.gui_state.app_state import AppState
from rigcal.app.gui_state.errors import log, log_exception, user_message
from rigcal.app.gui_state.paths import display_path

from .calibrate_panel import CalibratePanel
from .devices_panel import DevicesPanel
from .dispatch import Dispatcher
from .jobs import JobRunner
from .live_panel import LivePanel
from .plan_panel import PlanPanel
from .validate_panel import ValidatePanel

STOP_STYLE = ("QPushButton { background: #c62828; color: white; font-weight: bold; font-size: 16px; "
              "padding: 6px 22px; border-radius: 4px; } QPushButton:pressed { background: #8e0000; }")


class SessionLabel(QLabel):
    """The toolbar's session: as much of its path as the toolbar has room for, elided in the
    middle (the session folder's own name stays at the end), the whole path in its tooltip."""

    def __init__(self) -> None:
        super().__init__("no session")
        self.full = "no session"
        self.setMinimumWidth(self.fontMetrics().horizontalAdvance("session " + "x" * 40))
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)
        self.setToolTip("no session open: Open session… or run a plan")

    def show_path(self, path: Path) -> None:
        self.full = f"session {display_path(path)}"
        self.setToolTip(f"session {path.resolve()}")
        self.updateGeometry()
        self._elide()

    def sizeHint(self) -> QSize:  # noqa: N802 (Qt's name)
        """Room for the whole text: elided only when the toolbar has less to give."""
        hint = super().sizeHint()
        return QSize(max(self.minimumWidth(), self.fontMetrics().horizontalAdvance(self.full) + 8), hint.height())

    def resizeEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        super().resizeEvent(event)
        self._elide()

    def _elide(self) -> None:
        self.setText(self.fontMetrics().elidedText(self.full, Qt.TextElideMode.ElideMiddle, max(self.width() - 4, 40)))


class MainWindow(QMainWindow):
    def __init__(self, state: AppState) -> None:
        super().__init__()
        self.state = state
        self.setWindowTitle("rigcal")
        self.dispatcher = Dispatcher(self)
        self.error_boxes: list[QMessageBox] = []
        self.jobs = JobRunner(self.dispatcher, self.show_error, self.refresh)
        self.panels: list[Any] = []

        bar = QToolBar("main")
        bar.setMovable(False)
        self.addToolBar(Qt.ToolBarArea.TopToolBarArea, bar)
        self.stop_button = QPushButton("STOP")
        self.stop_button.setStyleSheet(STOP_STYLE)
        self.stop_button.setToolTip("halt all motion at once (the running plan is aborted)")
        self.stop_button.clicked.connect(self.stop)
        bar.addWidget(self.stop_button)
        bar.addSeparator()
        bar.addAction("Open session…", self.choose_session)
        self.session_label = SessionLabel()
        bar.addWidget(self.session_label)

        self.tabs = QTabWidget()
        self.devices_panel = DevicesPanel(self)
        self.live_panel = LivePanel(self)
        self.plan_panel = PlanPanel(self)
        self.calibrate_panel = CalibratePanel(self)
        self.validate_panel = ValidatePanel(self)
        for w, name in ((self.devices_panel, "Devices"), (self.live_panel, "Live view"), (self.plan_panel, "Plan"),
                        (self.calibrate_panel, "Calibrate"), (self.validate_panel, "Validate && export")):
            self.tabs.addTab(w, name)
            self.panels.append(w)
        self.setCentralWidget(self.tabs)
        self.statusBar().showMessage("ready")
        self.dispatcher.bridge(state.devices, self._on_devices)
        self.dispatcher.bridge(state, self._on_app)
        if state.host is not None:
            self.dispatcher.bridge(state.host_events, self._on_host)
        geo = state.settings.window
        self.resize(int(geo.get("width", 1200)), int(geo.get("height", 800)))

    # ---- errors ---------------------------------------------------------------------------
    def show_error(self, exc: BaseException, context: str) -> QMessageBox:
        """A message that says what to do (never a traceback); the full record goes to the log."""
        log_exception(exc, context)
        box = QMessageBox(QMessageBox.Icon.Warning, "rigcal", user_message(exc, context),
                          QMessageBox.StandardButton.Ok, self)
        box.setWindowModality(Qt.WindowModality.WindowModal)
        box.open()  # not exec(): the event loop (and a running capture's progress) goes on
        self.error_boxes.append(box)
        self.statusBar().showMessage(f"{context}: failed")
        return box

    def refresh(self) -> None:
        """Enable what can be done now (a job started or ended)."""
        for p in getattr(self, "panels", []):
            p.update_enabled()

    # ---- actions --------------------------------------------------------------------------
    def stop(self) -> None:
        log.warning("STOP button pressed")
        self.state.devices.stop()
        self.statusBar().showMessage("STOP: motion halted")

    def choose_session(self) -> None:
        path = QFileDialog.getExistingDirectory(self, "Open session")
        if path:
            self.open_session(path)

    def open_session(self, path: str | Path) -> None:
        try:
            self.state.open_session(path)
        except Exception as e:
            self.show_error(e, f"opening the session {path}")

    def session_ready(self, path: Path) -> None:
        """A run finished into ``path``: it becomes the current session."""
        self.open_session(path)

    def calibration_ready(self, outcome: Any) -> None:
        self.validate_panel.update_enabled()
        self.statusBar().showMessage(f"calibration written to {display_path(outcome.path)}")

    # ---- state events (GUI thread) ----------------------------------------------------------
    def _on_devices(self, event: str, data: dict[str, Any]) -> None:
        if event in ("camera", "busy"):
            self.live_panel.update_enabled()
            self.plan_panel.update_enabled()
        if event == "stopped":
            self.statusBar().showMessage("STOP: motion halted")

    def _on_host(self, event: str, data: dict[str, Any]) -> None:
        if event == "control_failed":
            self.show_error(data["error"], f"the {data['name']} command")

    def _on_app(self, event: str, data: dict[str, Any]) -> None:
        if event == "session":
            self.session_label.show_path(Path(data["path"]))
            self.plan_panel.update_enabled()
            self.calibrate_panel.update_enabled()
            self.validate_panel.update_enabled()
            self.show_session(Path(data["path"]))

    def show_session(self, path: Path) -> None:
        """Show what a reopened session holds: its plan and coverage, its calibration (with the
        per-view table) and its validation verdict."""
        import yaml

        from rigcal.app.capture.session import Session
        from rigcal.app.gui_state import calibration, validation
        from rigcal.app.gui_state.plan_run import session_pose_rows

        try:
            session = Session.open(path)
            plan = session.meta.get("plan")
            if isinstance(plan, dict):
                self.plan_panel.set_text(yaml.safe_dump(plan, sort_keys=False))
            if not self.jobs.busy("run"):
                self.plan_panel.show_pose_rows(session_pose_rows(path))
            cov_file = session.results_dir / "coverage.yaml"
            if cov_file.is_file():
                cov = yaml.safe_load(cov_file.read_text(encoding="utf-8"))
                if isinstance(cov, dict):
                    self.plan_panel.show_coverage(cov)
            cal = calibration.load_outcome(path)
            self.state.calibration.outcome = cal
            if cal is not None:
                if self.calibrate_panel.method.findText(cal.calibration.method) >= 0:
                    self.calibrate_panel.method.setCurrentText(cal.calibration.method)  # the method it was made with
                self.calibrate_panel.show_outcome(cal)
            val = validation.load_outcome(path)
            self.state.validation.outcome = val
            if val is not None:
                self.validate_panel.show_outcome(val)
        except Exception as e:
            self.show_error(e, f"showing the results of the session {display_path(path)}")

    def closeEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        try:
            self.state.settings.window = {"width": self.width(), "height": self.height()}
            self.state.settings.jog_step.update(
                {a: float(r["step"].value()) for a, r in self.devices_panel.axis_rows.items()})
            self.state.save_settings()
        except Exception as e:  # closing must not be refused because the settings cannot be written
            log.error("settings not saved: %s", e)
        self.state.close()
        super().closeEvent(event)
