"""The ``turntable-stereo`` demo: capture → calibrate → validate → export on the simulated rig.

A simulated stereo head looks at a ChArUco board on a simulated turntable. The sweep is captured
into a session (frames, poses.jsonl, truth.yaml, recording.rrd), the rig is calibrated from the
frames alone, and the result is validated as ``rigcal validate`` validates it
(``app/services/validate.py``), with its comparison against ``truth.yaml``: intrinsics and
baseline against the truth, and the turntable axis recovered from the calibrated board poses
against the true axis. The calibration is then exported beside ``results/calibration.yaml`` in
the formats of OpenCV, ROS and Kalibr (:data:`DEMO_EXPORTS`), as ``rigcal export`` writes them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rigcal.app.capture.session import Session
from rigcal.app.demos.scenarios import DemoRequest
from rigcal.app.methods.options import BoardOptions
from rigcal.app.services.calibrate import summary
from rigcal.app.services.validate import ValidateOptions, validate_session
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import InputError, RigcalError
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.io.formats import default_output, write_any

#: the formats the demo exports its calibration to, as ``rigcal export --format`` names them
DEMO_EXPORTS: tuple[str, ...] = ("opencv", "ros", "kalibr")


def demo_plan(world: Any, poses: int | None) -> dict[str, Any]:
    """The plan of the sweep over the world's visible range (``poses`` evenly spaced if given)."""
    start, stop, step = world.sweep_range_deg
    if poses is None:
        steps = [{"sweep": {"A": [start, stop, step]}}]
    else:
        if poses < 3:
            raise InputError(f"--poses {poses}: a calibration needs at least 3 poses")
        steps = [{"A": round(float(a), 6)} for a in np.linspace(start, stop, poses)]
    return {
        "schema_version": 1,
        "target": world.target_spec,
        "camera": "sim:stereo",
        "stage": {"device": "sim:turntable", "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}},
        "settle_s": 0.0,
        "shots": 1,
        # a simulated board on a stopped platter cannot blur: one grab per pose is enough
        "gates": {"motion_check": False},
        "poses": steps,
    }


def run_turntable_demo(
    req: DemoRequest, *, step_error_deg: float = 0.0, scenario: str = "turntable-stereo"
) -> dict[str, Any]:
    """Capture the sweep into ``req.out``, calibrate it and validate it through the services the
    command line and the desktop program use (``run_capture``, ``calibrate_session``,
    ``validate_session``); every stage goes to the session's one ``recording.rrd``. Returns the
    calibration summary with the session's files and ``validation``, the comparison with
    ``truth.yaml`` (its ``pass`` is the summary's ``ok``)."""
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import turntable_stereo_world

    out = Path(req.out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not empty; choose another --out or remove it")
    world = turntable_stereo_world(model=req.model, seed=req.seed, step_error_deg=step_error_deg)
    set_world(world)
    capture_session(out, demo_plan(world, req.poses), world.truth_dict, progress=req.progress)
    Session.open(out).update_meta(scenario=scenario)
    cal = calibrate_captured(out, BoardOptions(model=req.model))
    validation = validate_session(ValidateOptions(out)).truth
    if validation is None:
        raise InputError(f"{out / 'truth.yaml'} was not written; the demo cannot compare with the truth")
    results = out / "results"
    atomic_write_text(results / "validation.yaml", yaml.safe_dump(validation, sort_keys=False))
    exports = export_calibration(cal, results / "calibration.yaml")
    out_summary = summary(cal)
    out_summary.update(
        ok=validation["pass"], session=str(out), calibration=str(results / "calibration.yaml"),
        recording=str(out / "recording.rrd"), truth=str(out / "truth.yaml"), validation=validation,
        exports=exports,
    )
    return out_summary


#: largest projection difference over the image (px) an approximate export may have: below the
#: detector's noise on the demo's frames (RMS 0.06 px), so the file says what the calibration says
DEMO_EXPORT_LIMIT_PX = 0.1


def export_calibration(cal: Calibration, calibration_path: Path, formats: tuple[str, ...] = DEMO_EXPORTS,
                       limit_px: float = DEMO_EXPORT_LIMIT_PX) -> dict[str, dict[str, Any]]:
    """Export ``cal`` in each of ``formats`` beside ``calibration_path`` (where ``rigcal export``
    puts them by default): format -> ``{"path", "written", "max_px", "refitted_to"}``. A format that
    cannot hold a camera exactly gets the closest model it holds (``rigcal export --approximate``):
    ``refitted_to`` names it, ``max_px`` is the largest projection difference over the image (0 when
    exact). A refit worse than ``limit_px`` is not kept, and a format that cannot be written at all
    is not either: both get ``{"path", "error"}`` saying why, and the other formats are still written."""
    import os

    n = len(cal.cameras)
    done: dict[str, dict[str, Any]] = {}
    for fmt in formats:
        path = default_output(calibration_path, fmt, n)
        try:
            try:
                report = write_any(cal, fmt, path)
            except InputError:
                report = write_any(cal, fmt, path, approximate=True)
        except RigcalError as e:
            done[fmt] = {"path": str(path), "error": str(e)}
            continue
        refits = [h for h in report.held if h.refit is not None]
        max_px = float(max((h.refit.max_px for h in refits), default=0.0))
        kinds = sorted({h.kind.name for h in refits})
        if max_px > limit_px:
            # the demo's session is new, so these files replaced nothing: a file this far from the
            # calibration must not be left where a downstream system would pick it up
            for written in sorted(report.written, key=len, reverse=True):
                p = Path(written)
                if p.is_dir():
                    for child in p.iterdir():
                        child.unlink()
                    p.rmdir()
                elif p.exists():
                    os.unlink(p)
            done[fmt] = {"path": str(path), "max_px": max_px, "refitted_to": kinds,
                         "error": f"not written: its closest model ({'/'.join(kinds)}) differs from the calibration "
                                  f"by up to {max_px:.2f} px over the image (more than {limit_px:g} px); "
                                  f"calibrate with a model {fmt} holds exactly (e.g. --model pinhole4) for this file"}
            continue
        done[fmt] = {"path": str(path), "written": list(report.written), "max_px": max_px, "refitted_to": kinds}
    return done


def capture_session(out: Path, plan: dict[str, Any], truth: Callable[[], dict[str, Any]], *,
                    progress: bool = False) -> None:
    """Capture ``plan`` on the simulated devices into the new session ``out`` through the capture
    service, with ``truth.yaml`` from ``truth``; InputError when the run did not complete."""
    from rigcal.app.services.capture import CaptureObserver, CaptureOptions, run_capture

    class Progress(CaptureObserver):
        def __init__(self) -> None:
            from rigcal.app.output.progress import ProgressBar

            self.bar = ProgressBar()

        def progress(self, done: int, total: int, message: str = "") -> None:
            self.bar.progress(done, total, message)

    run = run_capture(CaptureOptions(plan=plan, out=out, camera="sim:stereo", stage="sim:turntable", truth=truth),
                      Progress() if progress else None)
    if not run.ok:
        raise InputError(f"the capture did not complete: {run.to_dict()}")


def calibrate_captured(session_dir: Path, options: BoardOptions) -> Calibration:
    """Calibrate a captured session with the ``bundle`` method through the calibrate service,
    continuing the session's ``recording.rrd`` with the solver's stages and the result."""
    from rigcal.app.output.session_recording import open_session_recording
    from rigcal.app.services.calibrate import CalibrateOptions, calibrate_session

    session = Session.open(session_dir)
    recording = open_session_recording(session)
    try:
        result = calibrate_session(CalibrateOptions(str(session_dir), "bundle", options, record=False), recording)
        target = result.inputs.target if result.inputs is not None else None
        recording.calibration(result.calibration, None if target is None else target.corners()[1])
    finally:
        recording.close()
    return result.calibration
