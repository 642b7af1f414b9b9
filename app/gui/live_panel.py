"""The live view: one pane per stream with the detected target, sharpness and exposure
indicators, and the stereo skew. Grabbing and detection run in the live view's thread; the
panel only draws the newest frame."""

from __future__ import annotations

from typing import Any

from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

from rigcal.app.gui_state.live import LiveFrame, StreamView

PANE_WIDTH = 440


def indicator_text(s: StreamView) -> str:
    sharp = f"{s.edge_sigma_px:.2f} px" if s.edge_sigma_px is not None else "–"
    return (f"{s.camera}: {len(s.q)} corners · edge blur σ {sharp} · white {s.white_level:.0f} · "
            f"contrast {s.contrast:.0f} · saturated {100 * s.saturated:.1f} %")


class LivePanel(QWidget):
    def __init__(self, window: Any) -> None:
        super().__init__()
        self.window_ = window
        self.live = window.state.live
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        self.start_button = QPushButton("Start live view")
        self.start_button.setToolTip("show the camera's frames with the corners found and the sharpness of each")
        self.stop_button = QPushButton("Stop live view")
        self.stop_button.setToolTip("stop showing frames (a run takes the camera over anyway)")
        row.addWidget(self.start_button)
        row.addWidget(self.stop_button)
        self.status = QLabel("live view off")
        row.addWidget(self.status, 1)
        lay.addLayout(row)
        self.grid = QGridLayout()
        lay.addLayout(self.grid)
        lay.addStretch(1)
        self.panes: dict[str, QLabel] = {}
        self.indicators: dict[str, QLabel] = {}
        self.frames_shown = 0
        self.start_button.clicked.connect(self.start_live)
        self.stop_button.clicked.connect(self.stop_live)
        self.live.subscribe(self._on_live)
        self.update_enabled()

    def update_enabled(self) -> None:
        d = self.window_.state.devices
        self.start_button.setEnabled(d.camera is not None and not d.owner and not self.live.running)
        self.stop_button.setEnabled(self.live.running)

    def target(self) -> Any:
        """The plan's target spec; None lets the host take the simulated world's board."""
        plan = self.window_.state.plan.plan
        return plan.target if plan is not None else None

    def start_live(self) -> None:
        d = self.window_.state.devices
        if d.camera is None:
            return
        target = self.target()
        self.status.setText("starting the live view…")
        self.window_.jobs.start("live", lambda job: self.live.start(d.camera, target),
                                context="starting the live view", on_done=lambda _: self._started(),
                                on_fail=lambda e: self.status.setText("live view off"))
        self.update_enabled()

    def _started(self) -> None:
        if self.live.running:
            self.status.setText("live view running")
        self.update_enabled()

    def stop_live(self) -> None:
        if self.live.running:
            self.live.stop()
        self.status.setText("live view off")
        self.update_enabled()

    def _on_live(self, event: str, data: dict[str, Any]) -> None:  # any thread
        if event == "frame":
            self.window_.dispatcher.latest("live-frame", self.show_frame, data["frame"])
        elif event == "stopped":
            self.window_.dispatcher.post(lambda: self._stopped(data.get("error")))

    def _stopped(self, error: BaseException | None) -> None:
        self.status.setText("live view off")
        self.update_enabled()
        if error is not None:
            self.window_.show_error(error, "the live view")

    def show_frame(self, frame: LiveFrame) -> None:
        for i, (cam, s) in enumerate(frame.streams.items()):
            if cam not in self.panes:
                pane, ind = QLabel(), QLabel()
                pane.setMinimumSize(PANE_WIDTH // 2, PANE_WIDTH // 4)
                self.grid.addWidget(QLabel(cam), 0, i)
                self.grid.addWidget(pane, 1, i)
                self.grid.addWidget(ind, 2, i)
                self.panes[cam], self.indicators[cam] = pane, ind
            from .images import frame_pixmap

            self.panes[cam].setPixmap(frame_pixmap(s.image, s.q, PANE_WIDTH))
            self.indicators[cam].setText(indicator_text(s))
        fps = f"{frame.fps:.1f} frames/s" if frame.fps == frame.fps else "–"
        self.status.setText(f"live view running · frame {frame.sequence} · {fps} · "
                            f"stereo skew {frame.skew_s * 1000:.3f} ms")
        self.frames_shown += 1
