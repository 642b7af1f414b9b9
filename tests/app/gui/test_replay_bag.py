"""The desktop program takes a recorded ROS bag as its camera (``replay:BAG``): connected from its
spec, shown in the live view pair by pair, as a plugged-in stereo head would be."""

from __future__ import annotations

import time

import numpy as np

from rigcal.app.gui_state.devices import DevicesState
from rigcal.app.gui_state.live import LiveView
from rigcal.testing.bags import IMAGE, T0, raw, write_messages


def test_a_bag_connects_as_the_desktop_programs_camera_and_plays_in_the_live_view(tmp_path):
    ms = 1_000_000
    msgs = []
    for k in range(3):
        msgs.append(("/left", IMAGE, T0 + k * 100 * ms, raw(np.full((6, 8), k, np.uint8), "mono8")))
        msgs.append(("/right", IMAGE, T0 + k * 100 * ms + 3 * ms, raw(np.full((6, 8), 10 + k, np.uint8), "mono8")))
    path = write_messages(tmp_path / "rec", "mcap", msgs)
    devices = DevicesState()
    info = devices.connect_camera(f"replay:{path}?topics=/left,/right&loop=1")
    try:
        assert [(s.name, s.width, s.height) for s in info.streams] == [("cam0", 8, 6), ("cam1", 8, 6)]
        live = LiveView(max_fps=200.0)
        frames = []
        live.subscribe(lambda event, data: frames.append(data["frame"]) if event == "frame" else None)
        live.start(devices.camera)
        deadline = time.monotonic() + 10.0
        while len(frames) < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        live.stop()
        assert [int(f.streams["cam0"].image[0, 0]) for f in frames[:4]] == [0, 1, 2, 0]
        assert [int(f.streams["cam1"].image[0, 0]) for f in frames[:4]] == [10, 11, 12, 10]
        assert abs(frames[0].skew_s - 0.003) < 1e-9
    finally:
        devices.disconnect_camera()
