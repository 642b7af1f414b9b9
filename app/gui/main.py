"""Start the desktop application: logging, settings, the window, the last session."""

from __future__ import annotations

import gc
import sys
from pathlib import Path
from typing import Any

from rigcal.app.gui_state.app_state import AppState
from rigcal.app.gui_state.errors import log, log_exception, setup_logging
from rigcal.app.gui_state.settings import Settings, SettingsError, load_settings, log_path, settings_path

#: modules the window's process uses, imported before it shows: an import holds the interpreter
#: for its whole duration, which would freeze the window the first time a panel needs one
WARM_IMPORTS = ("rigcal.app.demos.turntable", "rigcal.app.capture.plan", "rigcal.app.output.progress",
                "rigcal.app.demos.sim_rig")


def warm_imports() -> None:
    import importlib

    for name in WARM_IMPORTS:
        importlib.import_module(name)


def make_window(settings_file: Path | None = None, *, session: str | None = None, reopen: bool = True) -> Any:
    """The main window with its state (a QApplication must exist). Settings that cannot be read
    are reported and replaced by the defaults."""
    from .window import MainWindow

    warm_imports()
    file = settings_file or settings_path()
    problem: Exception | None = None
    try:
        settings = load_settings(file)
    except SettingsError as e:
        settings, problem = Settings(), e
    from rigcal.app.demos.sim_rig import simulated_rig
    from rigcal.app.gui_state.remote import HostClient

    # the simulated devices of the host see the world this process' sim: specs open
    state = AppState(settings, file, host=HostClient(world=simulated_rig().params, rig=simulated_rig))
    window = MainWindow(state)
    if problem is not None:
        window.show_error(problem, "reading the settings")
    if session:
        window.open_session(session)
    elif reopen:
        try:
            state.reopen_last()
        except Exception as e:
            window.show_error(e, f"reopening the last session {settings.last_session}")
    if settings.plan_path and Path(settings.plan_path).is_file() and state.session is None:
        window.plan_panel.load(settings.plan_path)  # an open session shows the plan it holds instead
    # what exists now lives as long as the window: keep it out of the garbage collector's full
    # passes, which otherwise scan it all (about 100 000 objects, 40-55 ms measured) in the middle
    # of the event loop
    gc.freeze()
    return window


def run_gui(argv: list[str] | None = None, *, settings_file: Path | None = None, session: str | None = None,
            reopen: bool = True) -> int:
    """Open the window and run the event loop; returns the exit status."""
    from PySide6.QtWidgets import QApplication

    setup_logging(log_path())
    app = QApplication.instance() or QApplication(list(argv or sys.argv[:1]))
    window = make_window(settings_file, session=session, reopen=reopen)

    def excepthook(kind: type[BaseException], exc: BaseException, tb: Any) -> None:
        # an error in a slot: shown as a message and logged, the window stays up
        log_exception(exc.with_traceback(tb), "the application")
        window.show_error(exc, "the last action")

    previous = sys.excepthook
    sys.excepthook = excepthook
    restore = _close_on_signals(window)
    try:
        window.show()
        log.info("window shown")
        return int(app.exec())
    finally:
        restore()
        sys.excepthook = previous


def _close_on_signals(window: Any) -> Any:
    """SIGTERM and SIGINT close the window as its close button does (settings saved, the device
    host stopped with the stage). Python runs signal handlers between bytecodes only, so a timer
    gives it that chance while Qt waits for events."""
    import signal
    import threading

    from PySide6.QtCore import QTimer

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum: int, frame: Any) -> None:
        log.warning("signal %d: closing the window", signum)
        window.close()
        from PySide6.QtWidgets import QApplication

        QApplication.quit()

    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    tick = QTimer(window)
    tick.setInterval(200)
    tick.timeout.connect(lambda: None)
    tick.start()

    def restore() -> None:
        tick.stop()
        for s, h in old.items():
            signal.signal(s, h)

    return restore
