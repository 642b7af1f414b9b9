"""The calibrate panel: method and model, a run in a worker with progress and cancel; the
parameter table (value ± σ), RMS per camera and per view, the residual plot of a view, and the
button that opens the rerun viewer on the session's recording."""

from __future__ import annotations

import math
from typing import Any

from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QFormLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QProgressBar,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from rigcal.app.gui_state.calibration import (
    DETECTORS,
    CalibrationOutcome,
    open_rerun_viewer,
    option_fields,
)
from rigcal.app.gui_state.paths import display_path
from rigcal.app.methods.registry import METHODS
from rigcal.app.output.report.verdicts import SessionVerdict
from rigcal.calib.verdict import VerdictCheck

from .plots import ResidualPlot


def option_help() -> dict[str, str]:
    """The command line's help of the calibrate options (``--fix``, ``--outliers``…), for the tooltips."""
    import argparse

    from rigcal.app.methods.options import add_board_arguments

    p = argparse.ArgumentParser(add_help=False)
    add_board_arguments(p)
    helps = {a.option_strings[0]: a.help or "" for a in p._actions if a.option_strings}
    helps["--detector"] = ("the chessboard corner detector (rigcal calibrate --detector): "
                           "auto, sb, classic, opencv-sample")
    return helps


def _fmt(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.6g}"


#: the columns of a checks table (calibrate panel, validate panel)
CHECK_COLUMNS = ("check", "value", "limit", "unit", "result", "what was measured", "what to do")
PASS_COLOUR, FAIL_COLOUR = "#2e7d32", "#c62828"


def verdict_style(passed: bool) -> str:
    """A verdict's style: a green badge only for a pass."""
    return (f"color: white; background: {PASS_COLOUR if passed else FAIL_COLOUR}; font-weight: bold; "
            "padding: 3px 6px; border-radius: 3px")


def fill_checks(table: QTableWidget, lines: list[VerdictCheck]) -> None:
    """Fill ``table`` (CHECK_COLUMNS) with ``lines``: value, limit, unit, pass/FAIL on green or red,
    what was measured and what fixes it."""
    table.setRowCount(len(lines))
    for i, c in enumerate(lines):
        result = ("pass" if c.passed else "FAIL") + (" (advisory)" if c.advisory else "")
        for j, text in enumerate((c.label, _fmt_check(c.value), _fmt_check(c.limit), c.unit, result, c.detail,
                                  c.action)):
            item = QTableWidgetItem(text)
            if j == 4:
                item.setBackground(QColor(PASS_COLOUR if c.passed else FAIL_COLOUR))
                item.setForeground(QColor("white"))
            if j >= 5:
                item.setToolTip(text)
            table.setItem(i, j, item)
    header = table.horizontalHeader()
    header.setStretchLastSection(False)
    for j in range(5):  # whole names and figures; the two sentences share the rest, one line each
        header.setSectionResizeMode(j, QHeaderView.ResizeMode.ResizeToContents)
    for j in (5, 6):
        header.setSectionResizeMode(j, QHeaderView.ResizeMode.Stretch)
    table.setWordWrap(False)
    table.resizeRowsToContents()


def _fmt_check(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.4g}"


class CalibratePanel(QWidget):
    def __init__(self, window: Any) -> None:
        super().__init__()
        self.window_ = window
        self.cal = window.state.calibration
        lay = QVBoxLayout(self)
        form = QFormLayout()
        self.method = QComboBox()
        for name, spec in METHODS.items():
            self.method.addItem(name, name)
            self.method.setItemData(self.method.count() - 1, spec.help, 3)
        self.method.setCurrentText(self.cal.method)
        self.model = QComboBox()
        self.model.addItems(list(self.cal.models))
        self.model.setCurrentText(self.cal.model)
        form.addRow("Method", self.method)
        form.addRow("Model", self.model)
        # the command line's --fix, --fix-aspect-ratio, --outliers and --detector, as fields of the
        # method's options dataclass (app/methods/options.py)
        self.fix = QLineEdit()
        self.fix.setPlaceholderText("parameters held at their start value, e.g. k3,p1,p2")
        self.fix_aspect = QCheckBox("hold fx/fy = 1")
        self.outliers = QComboBox()
        self.outliers.addItems(["reject", "keep"])
        self.detector = QComboBox()
        self.detector.addItems(list(DETECTORS))
        helps = option_help()
        for w, flag in ((self.fix, "--fix"), (self.fix_aspect, "--fix-aspect-ratio"), (self.outliers, "--outliers"),
                        (self.detector, "--detector")):
            w.setToolTip(helps.get(flag, flag))
        form.addRow("Fix", self.fix)
        form.addRow("", self.fix_aspect)
        form.addRow("Outliers", self.outliers)
        form.addRow("Detector", self.detector)
        lay.addLayout(form)
        row = QHBoxLayout()
        self.run_button = QPushButton("Calibrate session")
        self.run_button.setToolTip("solve the open session with the method, model and options "
                                   "above; writes results/calibration.yaml")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("stop the calibration that is running")
        self.rerun_button = QPushButton("Open in rerun viewer")
        self.rerun_button.setToolTip("open the session's recording (frames, detections, "
                                     "solver stages) in the rerun viewer")
        for b in (self.run_button, self.cancel_button, self.rerun_button):
            row.addWidget(b)
        lay.addLayout(row)
        self.progress = QProgressBar()
        self.status = QLabel("no calibration yet")
        self.status.setWordWrap(True)
        lay.addWidget(self.progress)
        lay.addWidget(self.status)
        self.verdict = QLabel("")
        self.verdict.setWordWrap(True)
        self.verdict.setToolTip("the calibration's verdict: TRUSTWORTHY when every check below passes; "
                                "else what failed and what to capture or change")
        lay.addWidget(self.verdict)
        self.verdict_checks = QTableWidget(0, len(CHECK_COLUMNS))
        self.verdict_checks.setHorizontalHeaderLabels(list(CHECK_COLUMNS))
        self.verdict_checks.verticalHeader().setVisible(False)
        self.verdict_checks.setMaximumHeight(190)
        self.verdict_checks.setVisible(False)
        lay.addWidget(self.verdict_checks)
        split = QSplitter()
        self.params = QTableWidget(0, 4)
        self.params.setHorizontalHeaderLabels(["camera", "parameter", "value", "σ"])
        self.params.verticalHeader().setVisible(False)
        split.addWidget(self.params)
        mid = QWidget()
        ml = QVBoxLayout(mid)
        self.rms = QLabel("")
        self.rms.setWordWrap(True)
        ml.addWidget(self.rms)
        self.views = QTableWidget(0, 1)
        self.views.setHorizontalHeaderLabels(["view"])  # never a bare "1" over an empty table
        self.views.verticalHeader().setVisible(False)
        ml.addWidget(self.views)
        split.addWidget(mid)
        right = QWidget()
        rl = QVBoxLayout(right)
        self.view_choice = QComboBox()
        rl.addWidget(self.view_choice)
        self.plot = ResidualPlot()
        rl.addWidget(self.plot, 1)
        split.addWidget(right)
        lay.addWidget(split, 1)
        self.job = None
        self.run_button.clicked.connect(self.run)
        self.cancel_button.clicked.connect(self.cancel)
        self.rerun_button.clicked.connect(lambda: self.open_rerun())  # not clicked(bool) as launch
        self.view_choice.currentTextChanged.connect(self.show_view)
        self.method.currentTextChanged.connect(lambda t: setattr(self.cal, "method", t))
        self.model.currentTextChanged.connect(lambda t: setattr(self.cal, "model", t))
        self.method.currentTextChanged.connect(lambda t: self.show_option_fields())
        self.fix.textChanged.connect(lambda t: self.take_options())
        self.fix_aspect.toggled.connect(lambda on: self.take_options())
        self.outliers.currentTextChanged.connect(lambda t: self.take_options())
        self.detector.currentTextChanged.connect(lambda t: setattr(self.cal, "detector", t))
        self.show_option_fields()
        self.cal.subscribe(self._on_cal)
        self.update_enabled()

    def take_options(self) -> dict[str, Any]:
        """The option fields the panel sets (those the method has are used; see ``method_options``)."""
        fix = tuple(p.strip() for p in self.fix.text().split(",") if p.strip())
        self.cal.options = {"fix": fix, "fix_aspect_ratio": self.fix_aspect.isChecked(),
                            "outliers": self.outliers.currentText()}
        return self.cal.options

    def show_option_fields(self) -> None:
        """Enable the options the chosen method takes."""
        names = option_fields(self.method.currentText())
        self.fix.setEnabled("fix" in names)
        self.fix_aspect.setEnabled("fix_aspect_ratio" in names)
        self.outliers.setEnabled("outliers" in names)
        self.take_options()

    def _on_cal(self, event: str, data: dict[str, Any]) -> None:  # worker thread
        if event == "progress":
            self.window_.dispatcher.latest("cal-progress", self.show_progress, data)

    def show_progress(self, d: dict[str, Any]) -> None:
        self.progress.setMaximum(max(int(d["total"]), 1))
        self.progress.setValue(int(d["done"]))
        self.status.setText(f"{d['message']} ({d['done']}/{d['total']})")

    def update_enabled(self) -> None:
        busy = self.window_.jobs.busy("calibrate")
        has_session = self.window_.state.session is not None
        self.run_button.setEnabled(has_session and not busy)
        self.cancel_button.setEnabled(busy)
        o = self.cal.outcome
        self.rerun_button.setEnabled(o is not None or has_session)

    def run(self) -> None:
        session = self.window_.state.session
        if session is None:
            return
        self.status.setText(f"calibrating {display_path(session)} with {self.cal.method} / {self.cal.model}…")
        self.progress.setValue(0)
        self.job = self.window_.jobs.start(
            "calibrate", lambda job: self.cal.run(session, job.cancel_event), context="the calibration",
            on_done=self.show_outcome, on_fail=lambda e: self.status.setText(f"calibration stopped: {e}"))
        self.update_enabled()

    def cancel(self) -> None:
        if self.job is not None:
            self.job.cancel()
            self.status.setText("cancelling…")

    def recording_path(self) -> Any:
        o = self.cal.outcome
        if o is not None:
            return o.recording
        from rigcal.app.capture.session import Session

        return Session.open(self.window_.state.session).recording_path

    def open_rerun(self, launch: Any = None) -> Any:
        try:
            kwargs = {"launch": launch} if launch is not None else {}
            return open_rerun_viewer(self.recording_path(), **kwargs)
        except Exception as e:
            self.window_.show_error(e, "opening the rerun viewer")
            return None

    def show_outcome(self, o: CalibrationOutcome) -> None:
        s = o.summary
        self.status.setText(f"{s['method']}: RMS {s['rms_px']:.4f} px over {s['points']} corners in {s['views']} "
                            f"views, {s['outliers']} outliers; wrote {display_path(o.path)}")
        self.progress.setValue(self.progress.maximum())
        self.show_verdict(o.verdict)
        self.params.setRowCount(len(o.params))
        for i, r in enumerate(o.params):
            for c, text in enumerate((r.camera, r.name, _fmt(r.value), _fmt(r.sigma))):
                self.params.setItem(i, c, QTableWidgetItem(text))
        self.params.resizeColumnsToContents()
        cams = list(o.calibration.cameras)
        lines = [f"{c}: RMS {o.calibration.cameras[c].rms_px:.4f} px" for c in cams]
        if o.calibration.baseline_m is not None:
            lines.append(f"baseline {o.calibration.baseline_m * 1000:.3f} mm")
        self.rms.setText(" · ".join(lines))
        self.views.setColumnCount(1 + len(cams))
        self.views.setHorizontalHeaderLabels(["view"] + [f"{c} RMS px" for c in cams])
        self.views.setRowCount(len(o.view_rms))
        for i, (name, rms) in enumerate(o.view_rms):
            self.views.setItem(i, 0, QTableWidgetItem(name))
            for j, c in enumerate(cams):
                self.views.setItem(i, 1 + j, QTableWidgetItem(_fmt(rms.get(c))))
        self.view_choice.blockSignals(True)
        self.view_choice.clear()
        self.view_choice.addItems([name for name, _ in o.view_rms])
        self.view_choice.blockSignals(False)
        if o.view_rms:
            self.show_view(o.view_rms[0][0])
        self.update_enabled()
        self.window_.calibration_ready(o)

    def show_verdict(self, v: SessionVerdict) -> None:
        """The verdict line (green only when it passes) and its checks, each row coloured by its result."""
        self.verdict.setText(v.line)
        self.verdict.setStyleSheet(verdict_style(v.passed))
        fill_checks(self.verdict_checks, v.calibration or [])
        self.verdict_checks.setVisible(v.calibration is not None)

    def show_view(self, view: str) -> None:
        o = self.cal.outcome
        if o is None or not view:
            return
        series = {cam: (vr.r, vr.outlier, vr.rms_px) for cam, d in o.residuals.items()
                  for v, vr in d.items() if v == view}
        self.plot.set_view(f"view {view}: detected − projected (px)", series)
