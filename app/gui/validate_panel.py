"""The validate and export panel: turntable validation with pass/fail and the report; export of
the calibration in each format."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from PySide6.QtWidgets import (
    QCheckBox,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QPushButton,
    QTableWidget,
    QTextBrowser,
    QVBoxLayout,
    QWidget,
)

from rigcal.app.gui_state.paths import display_path
from rigcal.app.gui_state.validation import EXPORT_FORMATS, ValidationOutcome, write_session_report
from rigcal.app.output.report.verdicts import SessionVerdict, session_verdict

from .calibrate_panel import CHECK_COLUMNS, fill_checks, verdict_style


class ValidatePanel(QWidget):
    def __init__(self, window: Any) -> None:
        super().__init__()
        self.window_ = window
        self.val = window.state.validation
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        self.validate_button = QPushButton("Validate on the turntable sweep")
        self.validate_button.setToolTip("fit circles to the turntable sweep and check step, planarity and axis "
                                        "against the plan's tolerances; writes results/validation.yaml")
        row.addWidget(self.validate_button)
        self.report_button = QPushButton("Write report")
        self.report_button.setToolTip("write the session's report page, results/report.html "
                                      "(what `rigcal report SESSION` writes)")
        row.addWidget(self.report_button)
        self.verdict = QLabel("not validated")
        self.verdict.setWordWrap(True)
        row.addWidget(self.verdict, 1)
        lay.addLayout(row)
        self.report_status = QLabel("")
        self.report_status.setWordWrap(True)
        lay.addWidget(self.report_status)
        self.checks = QTableWidget(0, len(CHECK_COLUMNS))
        self.checks.setHorizontalHeaderLabels(list(CHECK_COLUMNS))
        self.checks.horizontalHeader().setStretchLastSection(True)
        self.checks.verticalHeader().setVisible(False)
        lay.addWidget(self.checks, 1)
        self.report = QTextBrowser()  # the report is Markdown: shown rendered, not as its source
        self.report.setOpenExternalLinks(True)
        lay.addWidget(self.report, 1)
        box = QGroupBox("Export")
        bl = QVBoxLayout(box)
        row = QHBoxLayout()
        saved = set(window.state.settings.export_formats)
        self.formats: dict[str, QCheckBox] = {}
        for f in EXPORT_FORMATS:
            cb = QCheckBox(f)
            cb.setToolTip(f"export the calibration as {f}")
            cb.setChecked(f in saved)
            self.formats[f] = cb
            row.addWidget(cb)
        self.approximate = QCheckBox("refit where a format cannot hold the model exactly")
        self.approximate.setChecked(True)
        self.approximate.setToolTip("a format that cannot hold the camera model gets the nearest model it holds, "
                                    "and the largest difference in pixels is listed")
        row.addWidget(self.approximate)
        self.export_button = QPushButton("Export")
        self.export_button.setToolTip("write the calibration in each ticked format; a format that fails "
                                      "does not stop the others")
        row.addWidget(self.export_button)
        bl.addLayout(row)
        self.export_status = QLabel("")
        self.export_status.setWordWrap(True)
        bl.addWidget(self.export_status)
        self.written = QListWidget()
        bl.addWidget(self.written)
        lay.addWidget(box, 1)
        self.validate_button.clicked.connect(self.validate)
        self.export_button.clicked.connect(self.export)
        self.report_button.clicked.connect(self.write_report)
        self.update_enabled()

    def calibration_path(self) -> Any:
        o = self.window_.state.calibration.outcome
        if o is not None:
            return o.path
        s = self.window_.state.session
        return None if s is None else s / "results" / "calibration.yaml"

    def update_enabled(self) -> None:
        p = self.calibration_path()
        ready = p is not None and p.is_file()
        self.validate_button.setEnabled(ready and not self.window_.jobs.busy("validate"))
        self.export_button.setEnabled(ready and not self.window_.jobs.busy("export"))
        self.report_button.setEnabled(ready and self.window_.state.session is not None
                                      and not self.window_.jobs.busy("report"))

    def validate(self) -> None:
        session, cal = self.window_.state.session, self.calibration_path()
        self.verdict.setText("validating…")
        self.window_.jobs.start("validate", lambda job: self.val.validate(session, cal),
                                context="the validation", on_done=self.show_outcome,
                                on_fail=lambda e: self.verdict.setText("not validated"))
        self.update_enabled()

    def show_outcome(self, o: ValidationOutcome) -> None:
        """The badge: PASS only when the calibration's verdict and the stage validation both pass
        (as the report's); the line says which failed and what to do; the stage's checks below."""
        v = self.session_verdict(o)
        stage_ok = all(c.passed for c in o.checks)  # o.passed holds the calibration's verdict too
        self.verdict.setText(f"{v.badge} — {v.line} — stage validation {'pass' if stage_ok else 'FAIL'}, "
                             f"report {display_path(o.report)}")
        self.verdict.setStyleSheet(verdict_style(v.passed))
        fill_checks(self.checks, v.validation or [])
        self.report.setMarkdown(o.report_text)
        self.update_enabled()

    def session_verdict(self, o: ValidationOutcome) -> SessionVerdict:
        """The calibration shown in the calibrate panel, joined with the validation ``o``."""
        cal = self.window_.state.calibration.outcome
        return session_verdict(None if cal is None else cal.calibration.verdict, o.checks)

    def write_report(self) -> None:
        session, cal = self.window_.state.session, self.calibration_path()
        if session is None:
            return
        self.report_status.setText("writing the report…")
        self.window_.jobs.start("report", lambda job: write_session_report(session, cal), context="the report",
                                on_done=self.show_report,
                                on_fail=lambda e: self.report_status.setText("report not written"))
        self.update_enabled()

    def show_report(self, path: Path) -> None:
        self.report_status.setText(f"report written to {display_path(path)} (open it in a web browser)")
        self.window_.statusBar().showMessage(f"report written to {display_path(path)}")
        self.update_enabled()

    def export(self) -> None:
        src = self.calibration_path()
        fmts = [f for f, cb in self.formats.items() if cb.isChecked()]
        self.window_.state.settings.export_formats = fmts
        approx = self.approximate.isChecked()
        self.window_.jobs.start("export", lambda job: self.val.export(src, fmts, None, approx),
                                context="the export", on_done=self.show_written)

    def show_written(self, files: list[str]) -> None:
        """Which files were written, which formats were refitted, and which failed (and why)."""
        self.written.clear()
        refits, failed = self.val.refits, getattr(self.val, "failed", {})
        self.written.addItems([display_path(f) for f in files]
                              + [f"{k}: refitted, largest difference {v:.4f} px" for k, v in refits.items()]
                              + [f"{fmt} FAILED: {why}" for fmt, why in failed.items()])
        text = f"wrote {len(files)} files" + (f" into {display_path(Path(files[0]).parent)}" if files else "")
        if failed:
            text += f"; failed: {', '.join(failed)} (see below)"
        self.export_status.setText(text)
        self.export_status.setStyleSheet("color: #b00020" if failed else "")
        self.window_.statusBar().showMessage(f"export: {text}")
        self.update_enabled()
