"""The devices panel: choose, connect and disconnect the camera and the stage; camera controls
with the automatic modes off; jog buttons and position readout within the soft limits; home; unlock a
GRBL alarm lock (after the operator checked the machine)."""

from __future__ import annotations

from typing import Any

from PySide6.QtCore import QTimer
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from rigcal.app.gui_state.devices import available_cameras, available_stages

#: default jog steps by axis unit
JOG_STEP = {"deg": 5.0, "mm": 1.0}


class DevicesPanel(QWidget):
    def __init__(self, window: Any) -> None:
        super().__init__()
        self.window_ = window
        self.devices = window.state.devices
        lay = QVBoxLayout(self)

        cam_box = QGroupBox("Camera")
        cl = QFormLayout(cam_box)
        self.camera_combo = QComboBox()
        self.camera_combo.setEditable(True)
        row = QHBoxLayout()
        self.camera_connect = QPushButton("Connect")
        self.camera_connect.setToolTip("open the camera named in the list (e.g. sim:stereo or a device path)")
        self.camera_disconnect = QPushButton("Disconnect")
        self.camera_disconnect.setToolTip("close the camera")
        self.refresh = QPushButton("Refresh list")
        self.refresh.setToolTip("list the cameras and serial stages found on this computer again")
        for b in (self.camera_connect, self.camera_disconnect, self.refresh):
            row.addWidget(b)
        cl.addRow("Device", self.camera_combo)
        cl.addRow(row)
        self.camera_info = QLabel("not connected")
        self.camera_info.setWordWrap(True)
        cl.addRow("Status", self.camera_info)
        self.controls: dict[str, QDoubleSpinBox] = {}
        for name, unit, lo, hi, dec in (("exposure", "ms", 0.01, 500.0, 2), ("gain", "", 1.0, 16.0, 2),
                                        ("focus", "", 0.0, 1023.0, 0)):
            sb = QDoubleSpinBox()
            sb.setRange(lo, hi)
            sb.setDecimals(dec)
            sb.setSuffix(f" {unit}" if unit else "")
            self.controls[name] = sb
            cl.addRow(name.capitalize(), sb)
        self.apply_controls = QPushButton("Apply controls (automatic modes stay off)")
        self.apply_controls.setToolTip("send exposure, gain and focus to the camera; automatic "
                                       "exposure and gain stay off for calibration")
        cl.addRow(self.apply_controls)
        lay.addWidget(cam_box)

        st_box = QGroupBox("Stage")
        sl = QVBoxLayout(st_box)
        f = QFormLayout()
        self.stage_combo = QComboBox()
        self.stage_combo.setEditable(True)
        f.addRow("Device", self.stage_combo)
        sl.addLayout(f)
        row = QHBoxLayout()
        self.stage_connect = QPushButton("Connect")
        self.stage_connect.setToolTip("open the stage named in the list (e.g. sim:turntable or a serial port)")
        self.stage_disconnect = QPushButton("Disconnect")
        self.stage_disconnect.setToolTip("stop and close the stage")
        self.home = QPushButton("Home")
        self.home.setToolTip("run the stage's homing cycle: find its reference switches")
        # GRBL's $X: only after the operator checked the machine (the alarm message says why)
        self.unlock = QPushButton("Unlock")
        self.unlock.setToolTip("Leave the controller's alarm lock without homing (GRBL $X); "
                               "check the machine first: after a hard limit or a reset its position is lost")
        for b in (self.stage_connect, self.stage_disconnect, self.home, self.unlock):
            row.addWidget(b)
        sl.addLayout(row)
        self.stage_info = QLabel("not connected")
        sl.addWidget(self.stage_info)
        self.axes_grid = QGridLayout()
        sl.addLayout(self.axes_grid)
        self.axis_rows: dict[str, dict[str, Any]] = {}
        lay.addWidget(st_box)
        lay.addStretch(1)

        self.fill_lists()
        self.refresh.clicked.connect(self.fill_lists)
        self.camera_connect.clicked.connect(self.connect_camera)
        self.camera_disconnect.clicked.connect(self.disconnect_camera)
        self.stage_connect.clicked.connect(self.connect_stage)
        self.stage_disconnect.clicked.connect(self.disconnect_stage)
        self.home.clicked.connect(self.home_stage)
        self.unlock.clicked.connect(self.unlock_stage)
        self.apply_controls.clicked.connect(self.apply)
        window.dispatcher.bridge(self.devices, self.on_event)
        self.timer = QTimer(self)
        self.timer.setInterval(200)  # position readout, also during moves the panel did not start
        self.timer.timeout.connect(self.update_position)
        self.timer.start()
        self.update_enabled()

    # ---- lists and buttons ----------------------------------------------------------------
    def fill_lists(self) -> None:
        s = self.window_.state.settings
        for combo, choices, current in ((self.camera_combo, available_cameras(), s.camera_spec),
                                        (self.stage_combo, available_stages(), s.stage_spec)):
            combo.clear()
            for c in choices:
                combo.addItem(c.spec, c.spec)
                combo.setItemData(combo.count() - 1, c.label, 3)  # tooltip role
            if current:
                combo.setCurrentText(current)

    def update_enabled(self) -> None:
        d = self.devices
        free = not d.owner
        self.camera_connect.setEnabled(free)
        self.camera_disconnect.setEnabled(free and d.camera is not None)
        self.apply_controls.setEnabled(free and d.camera is not None)
        supported = d.supported_controls() if d.camera is not None else []
        for name, sb in self.controls.items():
            sb.setEnabled(free and name in supported)
        self.stage_connect.setEnabled(free)
        self.stage_disconnect.setEnabled(free and d.stage is not None)
        self.home.setEnabled(free and d.stage is not None)
        self.unlock.setEnabled(free and d.can_unlock)
        self.update_position()

    # ---- actions --------------------------------------------------------------------------
    def connect_camera(self) -> None:
        spec = self.camera_combo.currentText().strip()
        self.camera_info.setText(f"connecting {spec}…")
        self.window_.jobs.start("camera", lambda job: self.devices.connect_camera(spec),
                                context=f"connecting the camera {spec}",
                                on_fail=lambda e: self.camera_info.setText("not connected"))

    def disconnect_camera(self) -> None:
        self.window_.live_panel.stop_live()
        self.window_.jobs.start("camera", lambda job: self.devices.disconnect_camera(),
                                context="disconnecting the camera")

    def connect_stage(self) -> None:
        spec = self.stage_combo.currentText().strip()
        self.stage_info.setText(f"connecting {spec}…")
        self.window_.jobs.start("stage", lambda job: self.devices.connect_stage(spec),
                                context=f"connecting the stage {spec}",
                                on_fail=lambda e: self.stage_info.setText("not connected"))

    def disconnect_stage(self) -> None:
        self.window_.jobs.start("stage", lambda job: self.devices.disconnect_stage(),
                                context="disconnecting the stage")

    def home_stage(self) -> None:
        self.window_.jobs.start("move", lambda job: self.devices.home(), context="homing the stage")

    def unlock_stage(self) -> None:
        self.window_.jobs.start("move", lambda job: self.devices.unlock(), context="unlocking the stage")

    def apply(self) -> None:
        values = {n: sb.value() for n, sb in self.controls.items()
                  if sb.isEnabled()}
        if "exposure" in values:
            values["exposure"] = values["exposure"] / 1000.0  # the spin box shows ms
        self.window_.jobs.start("controls", lambda job: self.devices.set_controls(**values),
                                context="setting the camera controls")

    def jog(self, axis: str, sign: float) -> None:
        step = self.axis_rows[axis]["step"].value()
        self.window_.jobs.start("move", lambda job: self.devices.jog(axis, sign * step),
                                context=f"jogging axis {axis}")

    # ---- views ----------------------------------------------------------------------------
    def on_event(self, event: str, data: dict[str, Any]) -> None:
        if event == "camera":
            info = data.get("info")
            if info is not None:
                streams = ", ".join(f"{s.name} {s.width}x{s.height} {s.pixel_format}" for s in info.streams)
                self.camera_info.setText(f"connected: {info.name} ({info.driver}, serial {info.serial}); {streams}")
            else:
                self.camera_info.setText("not connected")
        elif event == "controls":
            v = data["values"]
            for name, sb in self.controls.items():
                if name in v and isinstance(v[name], int | float) and not isinstance(v[name], bool):
                    sb.setValue(float(v[name]) * (1000.0 if name == "exposure" else 1.0))
        elif event == "stage":
            self.build_axes(data.get("axes") or {})
            self.stage_info.setText(f"connected: {data['spec']}" if data["connected"] else "not connected")
        self.update_enabled()

    def build_axes(self, axes: dict[str, Any]) -> None:
        while self.axes_grid.count():
            w = self.axes_grid.takeAt(0).widget()
            if w is not None:
                w.deleteLater()
        self.axis_rows = {}
        for r, (name, ax) in enumerate(axes.items()):
            pos = QLabel("–")
            pos.setMinimumWidth(90)
            step = QDoubleSpinBox()
            step.setRange(0.001, max(ax.max - ax.min, 0.001))
            step.setDecimals(3)
            step.setValue(self.window_.state.settings.jog_step.get(name, JOG_STEP.get(ax.unit, 1.0)))
            step.setSuffix(f" {ax.unit}")
            minus, plus = QPushButton(f"{name} −"), QPushButton(f"{name} +")
            minus.setToolTip(f"move {name} down by the step")
            plus.setToolTip(f"move {name} up by the step")
            minus.clicked.connect(lambda _=False, a=name: self.jog(a, -1.0))
            plus.clicked.connect(lambda _=False, a=name: self.jog(a, +1.0))
            limits = QLabel(f"limits [{ax.min:g}, {ax.max:g}] {ax.unit}")
            for c, w in enumerate((QLabel(f"{name}:"), pos, minus, step, plus, limits)):
                self.axes_grid.addWidget(w, r, c)
            self.axis_rows[name] = {"pos": pos, "step": step, "minus": minus, "plus": plus, "axis": ax}

    def update_position(self) -> None:
        d = self.devices
        if d.stage is None or not self.axis_rows:
            return
        ro = d.readout()
        free = not d.owner and not ro.moving
        for name, row in self.axis_rows.items():
            if name in ro.position:
                row["pos"].setText(f"{ro.position[name]:.3f} {row['axis'].unit}" + ("  (moving)" if ro.moving else ""))
            step = row["step"].value()
            # a jog that would cross a soft limit is not offered at all
            row["minus"].setEnabled(free and d.can_jog(name, -step))
            row["plus"].setEnabled(free and d.can_jog(name, +step))
        self.home.setEnabled(free)
        self.unlock.setEnabled(free and d.can_unlock)
