"""The rerun recording of a session: every stage of capture and calibration in one ``.rrd``.

:class:`Recording` implements the solver :class:`~rigcal.calib.trace.Trace` protocol and the
capture engine's recorder hooks. Entity layout (what ``rerun recording.rrd`` shows):

- ``capture/<cam>/image`` frames, ``capture/<cam>/image/corners`` detections, ``stage/<axis>``
  positions, on the ``capture`` timeline (one step per pose);
- ``rig/<cam>`` camera frusta (Transform3D + Pinhole) and ``rig/board/<view>`` board poses with
  their corners, in the rig frame (metres);
- ``residuals/<cam>/<view>`` reprojection residuals as arrows on the corners (pixels), and
  ``residuals/<cam>/rms`` per view;
- ``solver/<stage>/cost`` the cost per iteration on the ``solver_iteration`` timeline,
  ``solver/log`` the stages as text;
- ``report/<figure>`` the report's figures (``report/<figure>/caption`` their captions),
  ``report/turntable/step_error_deg`` on the ``step`` timeline,
  ``report/residuals/<cam>/view_rms_px`` on the ``view`` timeline, ``report/summary``
  (:func:`log_report`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from rigcal.calib.calibration import Calibration
from rigcal.calib.geometry import transform_points
from rigcal.calib.io.atomic import OutputError, check_output_file, output_error
from rigcal.calib.verdict import Verdict

APPLICATION_ID = "rigcal"
RESIDUAL_ARROW_SCALE = 20.0  # residual arrows drawn 20x longer than they are, to be seen


class RecordingError(OutputError):
    """The recording file cannot be created or written (exit 1; 2 for a path that is no file)."""


class Recording:
    """A rerun recording written to ``path`` (no viewer needed). Close it to flush."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._create_file()
        self.rec = rr.RecordingStream(APPLICATION_ID)
        try:
            self.rec.save(str(self.path))
        except RuntimeError as e:  # rerun's "Failed to create file: ..."
            raise RecordingError(f"{self.path}: rerun cannot write the recording ({e}) — "
                                 "write it to another folder or disk", 1) from None
        self._cancel = False
        self._log_step = 0

    def _create_file(self) -> None:
        """Make the folder and the file here, so that a path rerun cannot write is refused with
        the reason (a read-only or full disk, a file where a folder should be) before any work."""
        try:
            check_output_file(self.path, "recording")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "ab"):
                pass  # rerun truncates it when it starts writing
        except OSError as e:
            err = output_error(e, None if e.filename else self.path, "no recording was started")
            raise RecordingError(f"recording {err}", err.exit_status, err.errno) from None
        except OutputError as err:
            raise RecordingError(f"{err}; no recording was started", err.exit_status, err.errno) from None

    # --- Trace protocol -------------------------------------------------------------
    def stage(self, name: str, **data: Any) -> None:
        self._log_step += 1
        self.rec.set_time("solver_iteration", sequence=self._log_step)
        # small vectors (a plane at infinity, singular values) read best in the log line itself
        text = ", ".join(f"{k}={_short(v)}" for k, v in data.items()
                         if not isinstance(v, np.ndarray) or (v.ndim == 1 and v.size <= 8))
        self.rec.log("solver/log", rr.TextLog(f"{name}: {text}"))
        for key, value in data.items():
            if isinstance(value, np.ndarray) and value.ndim in (2, 3) and min(value.shape[:2]) >= 8 and (
                    value.ndim == 2 or value.shape[2] in (3, 4)):
                self.rec.log(f"solver/{name}/{key}", rr.Image(_displayable(value)))
        if name == "bundle/residuals" and "residuals" in data and "q" in data:
            cam, view = data.get("camera", "cam"), data.get("view", 0)
            q = np.asarray(data["q"], dtype=float)
            r = np.asarray(data["residuals"], dtype=float)
            self.rec.log(
                f"residuals/{cam}/view_{view}",
                rr.Arrows2D(origins=q, vectors=r * RESIDUAL_ARROW_SCALE),
            )
            self.rec.log(f"residuals/{cam}/rms", rr.Scalars([float(np.sqrt(np.mean(np.sum(r * r, 1))))]))
        if name.startswith("generic/"):
            self._generic_stage(name.split("/")[-1], data)

    def _generic_stage(self, leaf: str, data: dict[str, Any]) -> None:
        """The generic methods' stages in 3-D: grid points, a readable bundle of rays, the RMS of
        the ray distances, and the grid poses (``calib/generic``)."""
        if "grid_points" in data:
            self.rec.log(f"generic/{leaf}/grid_points", rr.Points3D(np.asarray(data["grid_points"])))
        if "directions" in data:
            d = np.asarray(data["directions"])
            o = np.asarray(data["origins"]) if "origins" in data else np.broadcast_to(
                np.asarray(data.get("centre", np.zeros(3))), d.shape)
            step = max(1, d.shape[0] // 400)  # a readable bundle of rays
            self.rec.log(f"generic/{leaf}/rays", rr.Arrows3D(origins=o[::step], vectors=0.3 * d[::step]))
        if "distances" in data:
            dist = np.asarray(data["distances"])
            self.rec.log(f"generic/{leaf}/rms_m", rr.Scalars([float(np.sqrt(np.mean(dist**2)))]))
        if "T_ref_grid" in data:
            T = np.asarray(data["T_ref_grid"])
            self.rec.log(f"generic/poses/{data.get('grid', 'grid')}",
                         rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))

    def scalar(self, name: str, value: float, step: int) -> None:
        self._log_step += 1
        self.rec.set_time("solver_iteration", sequence=self._log_step)
        self.rec.log(f"solver/{name}", rr.Scalars([float(value)]))

    def progress(self, done: int, total: int, message: str = "") -> None:
        pass  # progress belongs to the terminal and the GUI; the recording keeps the stages

    def cancelled(self) -> bool:
        return self._cancel

    # --- capture --------------------------------------------------------------------
    def capture_pose(
        self,
        pose_index: int,
        frameset: Any,
        detections: dict[str, Any],
        stage_position: dict[str, float] | None = None,
        gates: dict[str, Any] | None = None,
    ) -> None:
        """Log one pose's frames (FrameSet, streams in order = cam0, cam1, …), detections and stage."""
        self.rec.set_time("capture", sequence=int(pose_index))
        frames = list(frameset.frames.values()) if hasattr(frameset, "frames") else list(frameset)
        for i, frame in enumerate(frames):
            cam = f"cam{i}"
            image = frame.image if hasattr(frame, "image") else frame
            self.rec.log(f"capture/{cam}/image", rr.Image(np.asarray(image)))
            det = detections.get(cam)
            if det is not None and len(det):
                self.rec.log(
                    f"capture/{cam}/image/corners",
                    rr.Points2D(np.asarray(det.q), class_ids=np.asarray(det.ids) % 65536, radii=2.0),
                )
        for axis, value in (stage_position or {}).items():
            self.rec.log(f"stage/{axis}", rr.Scalars([float(value)]))
        if gates:
            self.rec.log("capture/gates", rr.TextLog(", ".join(f"{k}={_short(v)}" for k, v in gates.items())))

    def coverage(self, pose_index: int | None, report: Any) -> None:
        """Log the coverage after a pose (``None``: the final report): heatmap, ROS bars, what is missing."""
        if pose_index is not None:
            self.rec.set_time("capture", sequence=int(pose_index))
        for cam, cc in report.cameras.items():
            heat = np.asarray(cc.heatmap, dtype=float)
            peak = max(float(heat.max()), 1.0)
            self.rec.log(f"coverage/{cam}/heatmap", rr.Image((255.0 * heat / peak).astype(np.uint8)))
            for bar, value in cc.ros_progress.items():
                self.rec.log(f"coverage/{cam}/{bar}", rr.Scalars([float(value)]))
        self.rec.log("coverage/missing", rr.TextLog(report.text()))

    def engine_state(self, state: str) -> None:
        """Log a change of the capture engine's state (running, paused, aborted, ...)."""
        self.rec.log("capture/state", rr.TextLog(str(state)))

    # --- results --------------------------------------------------------------------
    def calibration(self, cal: Calibration, board_points: np.ndarray | None = None) -> None:
        """Log the calibrated rig: camera frusta and every board pose (with its corners)."""
        self.rec.set_time("capture", sequence=0)
        self.rec.log("rig", rr.ViewCoordinates.RDF, static=True)
        for name, cam in cal.cameras.items():
            T = cam.T_rig_cam
            self.rec.log(f"rig/{name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            try:
                K = cam.model.K()
            except Exception:  # models without a linear part are drawn without a frustum
                continue
            self.rec.log(f"rig/{name}", rr.Pinhole(image_from_camera=K, resolution=list(cam.model.image_size),
                                                   image_plane_distance=0.05))
        for view in cal.views:
            T = view.T_rig_board
            self.rec.log(f"rig/board/{view.name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            if board_points is not None:
                self.rec.log(f"rig/board/{view.name}/corners", rr.Points3D(np.asarray(board_points), radii=0.002))
        self.rec.log(
            "results/summary",
            rr.TextDocument(
                f"rms {cal.residuals.rms_px:.4f} px over {cal.residuals.points} corners in "
                f"{cal.residuals.views} views; {cal.residuals.outliers} outliers"
            ),
        )
        self.verdict(cal.verdict)

    def verdict(self, verdict: Verdict | None, entity: str = "results/verdict") -> None:
        """Log a calibration's verdict: its line as a text log entry at ``entity`` (a warning when
        it fails), its checks as a Markdown table at ``entity/checks`` and each check's value as a
        scalar at ``entity/<check>/<camera>`` (in the check's unit). A calibration without a verdict
        is logged as such, never as passing."""
        from rigcal.app.output.report.verdicts import NO_VERDICT

        if verdict is None:
            self.rec.log(entity, rr.TextLog(f"NOT TRUSTWORTHY: {NO_VERDICT}", level=rr.TextLogLevel.WARN))
            return
        level = rr.TextLogLevel.INFO if verdict.passed else rr.TextLogLevel.WARN
        self.rec.log(entity, rr.TextLog(verdict.line(), level=level))
        rows = ["| check | value | limit | unit | result | what was measured | what to do |",
                "|---|---|---|---|---|---|---|"]
        for c in verdict.checks:
            cells = (c.label, f"{c.value:.4g}", f"{c.limit:.4g}", c.unit,
                     ("pass" if c.passed else "FAIL") + (" (advisory)" if c.advisory else ""), c.detail,
                     "" if c.passed else c.action)
            rows.append("| " + " | ".join(str(x).replace("|", "\\|") for x in cells) + " |")
            if math.isfinite(c.value):
                # name/camera: rerun escapes the brackets of a label in an entity path
                self.rec.log(f"{entity}/{c.name}" + (f"/{c.camera}" if c.camera else ""), rr.Scalars([float(c.value)]))
        self.rec.log(f"{entity}/checks", rr.TextDocument(f"**{verdict.line()}**\n\n" + "\n".join(rows),
                                                          media_type=rr.MediaType.MARKDOWN))

    def truth_points(self, entity: str, T_rig_x: np.ndarray, points: np.ndarray) -> None:
        """Log points given in frame x at their place in the rig frame (for truth overlays)."""
        self.rec.log(entity, rr.Points3D(transform_points(T_rig_x, points), radii=0.002))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def log_report(path: Path | str, figures: Sequence[Any], inp: Any) -> None:
    """Write the report's figures (``app/output/report`` Figure: name, BGR ``image``) as images
    and its per-step and per-view figures as scalars into a new recording at ``path``; ``inp``
    is the report's ReportInputs; the badge and line head ``report/summary``, the calibration's
    verdict is at ``report/verdict`` (:meth:`Recording.verdict`)."""
    from rigcal.app.output.report.verdicts import report_verdict

    with Recording(path) as rec:
        r = rec.rec
        for f in figures:
            r.log(f"report/{f.name}", rr.Image(np.ascontiguousarray(f.image[..., ::-1])), static=True)  # BGR->RGB
            # what the image shows and its scale (the uncertainty map: the model whose σ it is)
            r.log(f"report/{f.name}/caption", rr.TextDocument(f.caption), static=True)
        v = inp.validation
        if v is not None and v.turntable is not None:
            for i, e in enumerate(np.degrees(v.turntable.step_error_rad)):  # degrees, as people read it
                r.set_time("step", sequence=i + 1)
                r.log("report/turntable/step_error_deg", rr.Scalars([float(e)]))
        for i, view in enumerate(inp.calibration.views):
            r.set_time("view", sequence=i)
            for c, x in view.rms_px.items():
                if math.isfinite(x):
                    r.log(f"report/residuals/{c}/view_rms_px", rr.Scalars([float(x)]))
        stage = "no stage validation" if v is None else ("PASS" if v.passed else "FAIL")
        badge = report_verdict(inp)
        r.log("report/summary", rr.TextDocument(f"{inp.title}: {badge.badge}: {badge.line}\n\n"
                                                f"RMS {inp.calibration.residuals.rms_px:.4f} px; "
                                                f"stage validation {stage}"), static=True)
        rec.verdict(inp.calibration.verdict, "report/verdict")


def recorded_entities(path: Path | str) -> set[str]:
    """Entity paths present in an .rrd file (read back with rerun's chunk reader)."""
    from rerun.chunk import RrdReader

    return {str(ch.entity_path) for ch in RrdReader(str(path)).stream()}


def _displayable(a: np.ndarray) -> np.ndarray:
    """An image array as uint8: uint8 as it is; anything else scaled over its finite range
    (a disparity map, a depth map), with invalid values black."""
    if a.dtype == np.uint8:
        return a
    a = np.asarray(a, dtype=float)
    ok = np.isfinite(a)
    if not ok.any():
        return np.zeros(a.shape, np.uint8)
    lo, hi = float(a[ok].min()), float(a[ok].max())
    out = np.zeros(a.shape)
    out[ok] = (a[ok] - lo) / max(hi - lo, 1e-12) * 255.0
    return out.astype(np.uint8)


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, np.ndarray):
        return "[" + " ".join(f"{x:.6g}" for x in v.astype(float)) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_short(x)}" for k, x in v.items()) + "}"
    return str(v)
