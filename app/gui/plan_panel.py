"""The plan panel: load, edit and save a plan; dry run with the estimated duration; run, pause,
resume and abort with progress, ETA and the gate results of each pose; coverage heatmaps and
the list of what is still missing, updated as poses land."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from PySide6.QtGui import QFontDatabase
from PySide6.QtWidgets import (
    QFileDialog,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QPlainTextEdit,
    QProgressBar,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from rigcal.app.capture.coverage import position_text
from rigcal.app.gui_state.paths import display_path
from rigcal.app.gui_state.plan_run import eta_text

HEATMAP_WIDTH = 200


class PlanPanel(QWidget):
    def __init__(self, window: Any) -> None:
        super().__init__()
        self.window_ = window
        self.state = window.state
        lay = QHBoxLayout(self)
        split = QSplitter()
        lay.addWidget(split)

        left = QWidget()
        ll = QVBoxLayout(left)
        row = QHBoxLayout()
        self.load_button = QPushButton("Load…")
        self.load_button.setToolTip("open a plan file (YAML) in the editor")
        self.save_button = QPushButton("Save")
        self.save_button.setToolTip("save the plan to its file")
        self.save_as_button = QPushButton("Save as…")
        self.save_as_button.setToolTip("save the plan to a new file")
        self.sim_button = QPushButton("Plan for the simulated rig")
        self.sim_button.setToolTip("write a turntable sweep over the simulated rig's visible range into the editor")
        for b in (self.load_button, self.save_button, self.save_as_button, self.sim_button):
            row.addWidget(b)
        ll.addLayout(row)
        self.editor = QPlainTextEdit()
        self.editor.setFont(QFontDatabase.systemFont(QFontDatabase.SystemFont.FixedFont))
        ll.addWidget(self.editor, 1)
        self.plan_status = QLabel("no plan")
        self.plan_status.setWordWrap(True)
        ll.addWidget(self.plan_status)
        row = QHBoxLayout()
        self.dry_button = QPushButton("Dry run")
        self.dry_button.setToolTip("check every pose against the stage's soft limits and "
                                   "estimate the run's duration; moves nothing")
        self.run_button = QPushButton("Run")
        self.run_button.setToolTip("capture the plan into a new session folder (you are asked where)")
        self.pause_button = QPushButton("Pause")
        self.pause_button.setToolTip("pause the run after the current pose")
        self.resume_button = QPushButton("Resume")
        self.resume_button.setToolTip("go on with the paused run")
        self.abort_button = QPushButton("Abort")
        self.abort_button.setToolTip("end the run; the session keeps what was captured and can be continued")
        self.continue_button = QPushButton("Continue session")
        self.continue_button.setToolTip("capture the open session's missing poses with the plan stored in it")
        self.continue_button.setToolTip("capture the poses the current session is still missing, with its own plan")
        # offered when a continue was refused because the stage lost its reference (power cycle, new zero)
        self.rehome_button = QPushButton("Re-home and continue")
        self.rehome_button.setToolTip("home the stage first, then continue the session "
                                      "(offered when the stage's reference changed)")
        self.rehome_button.setToolTip("home the stage, record its new reference and continue the session; "
                                      "the poses captured so far are kept")
        self.rehome_offered = False
        for b in (self.dry_button, self.run_button, self.pause_button, self.resume_button, self.abort_button,
                  self.continue_button, self.rehome_button):
            row.addWidget(b)
        ll.addLayout(row)
        self.dry_text = QLabel("")
        self.dry_text.setWordWrap(True)
        ll.addWidget(self.dry_text)
        split.addWidget(left)

        right = QWidget()
        rl = QVBoxLayout(right)
        self.progress = QProgressBar()
        self.run_status = QLabel("idle")
        self.run_status.setWordWrap(True)
        rl.addWidget(self.progress)
        rl.addWidget(self.run_status)
        self.poses = QTableWidget(0, 5)
        self.poses.setHorizontalHeaderLabels(["step", "pose", "gates", "corners", "stage"])
        self.poses.horizontalHeader().setStretchLastSection(True)
        self.poses.verticalHeader().setVisible(False)
        rl.addWidget(self.poses, 2)
        cov = QGroupBox("Coverage")
        cl = QVBoxLayout(cov)
        self.heat_row = QHBoxLayout()
        cl.addLayout(self.heat_row)
        self.heatmaps: dict[str, QLabel] = {}
        self.scales: dict[str, QLabel] = {}  # the colour scale of each heatmap, in corners per cell
        self.missing = QListWidget()
        cl.addWidget(QLabel("Still missing"))
        cl.addWidget(self.missing)
        rl.addWidget(cov, 2)
        split.addWidget(right)

        self.load_button.clicked.connect(lambda: self.load())
        self.save_button.clicked.connect(lambda: self.save())
        self.save_as_button.clicked.connect(self.save_as)
        self.sim_button.clicked.connect(lambda: self.sim_plan())
        self.editor.textChanged.connect(self.validate_text)
        self.dry_button.clicked.connect(self.dry_run)
        self.run_button.clicked.connect(lambda: self.run())
        self.pause_button.clicked.connect(lambda: self.control("pause"))
        self.resume_button.clicked.connect(lambda: self.control("resume"))
        self.abort_button.clicked.connect(lambda: self.control("abort"))
        self.continue_button.clicked.connect(lambda: self.continue_session())
        self.rehome_button.clicked.connect(lambda: self.continue_session(home=True))
        window.dispatcher.bridge(self.state.run, self.on_run_event)
        self.update_enabled()

    # ---- plan text ------------------------------------------------------------------------
    def set_text(self, text: str) -> None:
        self.editor.setPlainText(text)  # validate_text follows through textChanged

    def validate_text(self) -> None:
        self.dry_text.setText("")  # a dry run speaks of the plan it ran on, not of an edited one
        try:
            plan = self.state.plan.set_text(self.editor.toPlainText())
        except Exception:
            self.plan_status.setText(f"invalid: {self.state.plan.error}")
            self.plan_status.setStyleSheet("color: #b00020")
        else:
            n = len(plan.steps())
            self.plan_status.setText(f"valid: {n} captures, {len(plan.moves())} moves; camera {plan.camera}, "
                                     f"stage {plan.stage}")
            self.plan_status.setStyleSheet("")
        self.update_enabled()

    def load(self, path: str | None = None) -> None:
        if not path:
            path, _ = QFileDialog.getOpenFileName(self, "Load plan", "", "Plan (*.yaml *.yml)")
        if not path:
            return
        try:
            self.state.plan.load(path)
        except Exception as e:
            self.window_.show_error(e, f"loading the plan {path}")
            return
        self.set_text(self.state.plan.text)

    def save(self, path: str | None = None) -> None:
        if not path and self.state.plan.path is None:
            return self.save_as()
        try:
            p = self.state.plan.save(path or self.state.plan.path)
        except Exception as e:
            self.window_.show_error(e, "saving the plan")
            return
        self.plan_status.setText(f"saved to {display_path(p)}")

    def save_as(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Save plan", "plan.yaml", "Plan (*.yaml *.yml)")
        if path:
            self.save(path)

    def sim_plan(self, poses: int | None = None) -> None:
        """A turntable sweep over the simulated world's visible range (``poses`` evenly spaced)."""
        import yaml

        from rigcal.app.demos.sim_rig import simulated_rig

        self.set_text(yaml.safe_dump(simulated_rig().plan(poses or None), sort_keys=False))

    # ---- dry run and run --------------------------------------------------------------------
    def dry_run(self) -> None:
        self.dry_text.setText("dry run…")
        self.window_.jobs.start("dry-run", lambda job: self.state.dry_run(), context="the dry run",
                                on_done=self.show_dry_run, on_fail=lambda e: self.dry_text.setText(""))

    def show_dry_run(self, d: Any) -> None:
        from rigcal.app.output.progress import format_duration

        self.dry_text.setText(f"dry run: {len(d.moves)} moves, {d.captures} captures, estimated "
                              f"{format_duration(d.estimated_s)} ({d.estimated_s:.1f} s); every pose within "
                              f"the {d.limits_checked}"
                              + "".join(f"\nlimits {text}" for text in getattr(d, "limits", {}).values())
                              + (f"\nestimate: {'; '.join(d.estimate.basis)}" if getattr(d, "estimate", None) else ""))

    def run(self, session_dir: str | None = None) -> None:
        try:
            plan = self.state.plan.require()
        except Exception as e:
            self.window_.show_error(e, "starting the run")
            return
        if not session_dir:
            session_dir = self.ask_session_dir()
            if not session_dir:
                return
        out = Path(session_dir).resolve()
        self.window_.live_panel.stop_live()  # the run owns the camera
        self.poses.setRowCount(0)
        self.missing.clear()
        self.progress.setRange(0, len(plan.steps()))
        self.progress.setValue(0)
        self.run_status.setText(f"running into {display_path(out)}")
        self.window_.jobs.start("run", lambda job: self.state.run.run(plan, out), context="running the plan",
                                on_done=lambda summary: self.window_.session_ready(out))
        self.update_enabled()

    def ask_session_dir(self) -> str:
        """Ask where the run's new session folder goes (offered: a new folder under the user's
        data folder); empty when the person cancels."""
        proposed = self.window_.state.new_session_dir()
        proposed.parent.mkdir(parents=True, exist_ok=True)
        path, _ = QFileDialog.getSaveFileName(self, "New session folder", str(proposed), "Session folder (*)")
        return path

    def continue_session(self, home: bool = False) -> None:
        """Resume the current session at its first missing pose, with the plan stored in it;
        ``home`` re-references the stage first (offered after a refusal because the stage's
        reference changed: ``rigcal capture --resume SESSION --home``)."""
        from rigcal.app.capture.plan import PlanError, load_plan
        from rigcal.app.capture.session import Session

        path = self.window_.state.session
        try:
            if path is None:
                raise PlanError("no session is open; open the interrupted session first")
            stored = Session.open(path).meta.get("plan")
            if not isinstance(stored, dict):
                raise PlanError(f"session {path} has no plan in session.yaml; it cannot be continued")
            plan = load_plan(stored)
        except Exception as e:
            self.window_.show_error(e, "continuing the session")
            return
        self.window_.live_panel.stop_live()
        self.poses.setRowCount(0)
        self.progress.setRange(0, len(plan.steps()))
        self.run_status.setText(f"continuing {display_path(path)}")
        self.rehome_offered = False
        self.window_.jobs.start("run", lambda job: self.state.run.run(plan, path, resume=True, home=home),
                                context="continuing the session", on_done=lambda s: self.window_.session_ready(path),
                                on_fail=self._offer_rehome)
        self.update_enabled()

    def _offer_rehome(self, error: BaseException) -> None:
        from rigcal.app.capture.stage_reference import StageReferenceError

        self.rehome_offered = isinstance(error, StageReferenceError)

    def control(self, what: str) -> None:
        try:
            getattr(self.state.run, what)()
        except Exception as e:
            self.window_.show_error(e, f"{what} of the run")
        self.update_enabled()

    def update_enabled(self) -> None:
        running = self.window_.jobs.busy("run")
        state = self.state.run.progress.state
        ok = self.state.plan.plan is not None
        self.run_button.setEnabled(ok and not running)
        self.dry_button.setEnabled(ok)
        self.pause_button.setEnabled(running and state == "running")
        self.resume_button.setEnabled(running and state == "paused")
        self.abort_button.setEnabled(running)
        self.sim_button.setEnabled(not running)
        self.continue_button.setEnabled(not running and self.window_.state.session is not None)
        self.rehome_button.setEnabled(not running and self.rehome_offered and self.window_.state.session is not None)
        self.load_button.setEnabled(not running)

    # ---- run events (GUI thread) ------------------------------------------------------------
    def on_run_event(self, event: str, data: dict[str, Any]) -> None:
        p = self.state.run.progress
        if event == "progress":
            self.progress.setMaximum(max(data["total"], 1))
            self.progress.setValue(data["done"])
            self.run_status.setText(f"{p.state}: {data['done']}/{data['total']} · ETA {eta_text(data['eta_s'])} · "
                                    f"{data['message']}")
        elif event == "pose":
            self.add_pose_row(data["row"])
        elif event == "coverage":
            self.show_coverage(data["coverage"])
        elif event == "state":
            self.run_status.setText(f"{data['state']}: {p.done}/{p.total}")
        elif event == "finished":
            s = data["summary"]
            text = (f"{s['state']}: {s.get('captured', 0)} poses captured, {len(s.get('rejected', []))} rejected, "
                    f"{s.get('retries', 0)} retries, {s.get('duration_s', 0.0):.1f} s")
            if s.get("error"):
                text += f"; stopped: {s['error']}; the session keeps what was captured and can be resumed"
            self.run_status.setText(text)
        self.update_enabled()

    def add_pose_row(self, r: Any) -> None:
        """One captured pose (a PoseRow) at the end of the pose table."""
        i = self.poses.rowCount()
        self.poses.insertRow(i)
        cells = [str(r.index), r.description, "pass" if r.ok else "; ".join(r.failed),
                 ", ".join(f"{c} {n}" for c, n in r.corners.items()),
                 ", ".join(f"{k}={v:.3f}" for k, v in r.position.items())]
        for c, text in enumerate(cells):
            self.poses.setItem(i, c, QTableWidgetItem(text))
        self.poses.resizeColumnsToContents()
        self.poses.scrollToBottom()

    def show_pose_rows(self, rows: list[Any]) -> None:
        """The pose table of a reopened session."""
        self.poses.setRowCount(0)
        for r in rows:
            self.add_pose_row(r)

    def _aspect(self, cam: str) -> float | None:
        info = self.state.devices.camera_info
        if info is None:
            return None
        idx = int(cam.removeprefix("cam")) if cam.removeprefix("cam").isdigit() else 0
        if idx >= len(info.streams):
            return None
        s = info.streams[idx]
        return s.width / s.height

    def show_coverage(self, cov: dict[str, Any]) -> None:
        import numpy as np

        from .images import colour_scale_pixmap, heatmap_pixmap

        for cam, cc in cov.get("cameras", {}).items():
            if cam not in self.heatmaps:
                box = QVBoxLayout()
                label, title = QLabel(), QLabel(cam)
                bar, scale = QLabel(), QLabel("")
                scale.setWordWrap(True)
                bar.setPixmap(colour_scale_pixmap(HEATMAP_WIDTH))
                for w in (title, label, bar, scale):
                    box.addWidget(w)
                self.heat_row.addLayout(box)
                self.heatmaps[cam] = label
                self.scales[cam] = scale
            counts = np.asarray(cc["heatmap"])
            self.heatmaps[cam].setPixmap(heatmap_pixmap(counts, HEATMAP_WIDTH, self._aspect(cam)))
            top = int(counts.max()) if counts.size else 0
            self.scales[cam].setText(f"corners per cell: 0 (dark) … {top} (yellow)")
            self.scales[cam].setToolTip("square-root scale: a cell with a few corners still shows")
            self.heatmaps[cam].setToolTip(f"{cc['views']} views, {cc['corners']} corners, "
                                          f"{100 * cc['cell_fraction']:.0f} % of the cells")
        self.missing.clear()
        items = list(cov.get("missing", []))
        for sg in cov.get("suggestions", []):
            pos = position_text(sg["position"])  # as the command line prints it: A=-24.8
            items.append(f"suggested pose {pos}: {sg.get('summary') or '; '.join(sg.get('covers', []))}")
        self.missing.addItems(items or ["nothing missing"])
