"""Fixtures of the desktop application tests: a small simulated world, private settings and
state folders, a captured session, and the main window."""

from __future__ import annotations

from pathlib import Path

import pytest

#: smaller frames than the default 1280x800 and one ray per pixel: a whole flow in seconds
IMAGE_SIZE = (960, 600)
CAMERA_SPEC = "sim:stereo?supersample=1"
POSES = 6


@pytest.fixture
def user_dirs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Path]:
    """XDG config, state and data folders of a user who never ran rigcal."""
    dirs = {"config": tmp_path / "config", "state": tmp_path / "state", "data": tmp_path / "data"}
    monkeypatch.setenv("XDG_CONFIG_HOME", str(dirs["config"]))
    monkeypatch.setenv("XDG_STATE_HOME", str(dirs["state"]))
    monkeypatch.setenv("XDG_DATA_HOME", str(dirs["data"]))
    return dirs


@pytest.fixture
def sim_world():
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import turntable_stereo_world

    world = turntable_stereo_world(seed=3, image_size=IMAGE_SIZE)
    set_world(world)
    yield world
    set_world(None)


@pytest.fixture
def gui_log(user_dirs: dict[str, Path]) -> Path:
    from rigcal.app.gui_state.errors import setup_logging
    from rigcal.app.gui_state.settings import log_path

    return setup_logging(log_path())


@pytest.fixture
def window(qtbot, user_dirs, gui_log, sim_world):
    from rigcal.app.gui.main import make_window
    from rigcal.app.gui_state.settings import settings_path

    w = make_window(settings_path(), reopen=False)
    qtbot.addWidget(w)
    w.show()
    yield w
    w.state.close()


def wait_jobs(qtbot, window, timeout_s: float = 120.0) -> None:
    """Let the event loop run until every job the window started has been handled."""
    qtbot.waitUntil(lambda: not window.jobs.active, timeout=int(timeout_s * 1000))


@pytest.fixture(scope="session")
def captured_session(tmp_path_factory) -> Path:
    """A simulated turntable sweep of POSES poses captured through the state objects (no Qt)."""
    from rigcal.app.demos.turntable import demo_plan
    from rigcal.app.gui_state.app_state import AppState
    from rigcal.app.gui_state.settings import Settings
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import turntable_stereo_world

    root = tmp_path_factory.mktemp("captured")
    world = turntable_stereo_world(seed=3, image_size=IMAGE_SIZE)
    set_world(world)
    state = AppState(Settings(), root / "settings.yaml")
    try:
        state.devices.connect_camera(CAMERA_SPEC)
        state.devices.connect_stage("sim:turntable")
        plan = state.plan.set_mapping(demo_plan(world, POSES))
        state.run.run(plan, root / "session", truth=world.truth_dict)
    finally:
        state.close()
        set_world(None)
    return root / "session"
