"""The ``turntable-stereo`` demo: capture → calibrate → validate → export on the simulated rig.

A simulated stereo head looks at a ChArUco board on a simulated turntable. The sweep is captured
into a session (frames, poses.jsonl, truth.yaml, recording.rrd), the rig is calibrated from the
frames alone, and the result is validated as ``rigcal validate`` validates it
(``app/services/validate.py``), with its comparison against ``truth.yaml``: intrinsics and
baseline against the truth, and the turntable axis recovered from the calibrated board poses
against the true axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rigcal.app.capture.detections import detect_views, find_images
from rigcal.app.demos.scenarios import DemoRequest
from rigcal.app.methods.board import calibrate_detections, model_options
from rigcal.app.output.recording import Recording
from rigcal.app.services.calibrate import summary
from rigcal.app.services.validate import ValidateOptions, validate_session
from rigcal.calib.calibrate import CalibrationOptions
from rigcal.calib.errors import InputError
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.io.calibration_yaml import write_calibration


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
    from rigcal.app.capture.engine import run_plan
    from rigcal.app.capture.plan import load_plan
    from rigcal.app.capture.session import Session
    from rigcal.app.output.progress import ProgressBar
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import turntable_stereo_world
    from rigcal.drivers.specs import open_camera, open_stage

    out = Path(req.out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not empty; choose another --out or remove it")
    world = turntable_stereo_world(model=req.model, seed=req.seed, step_error_deg=step_error_deg)
    set_world(world)
    plan_dict = demo_plan(world, req.poses)
    plan = load_plan(plan_dict)
    session = Session.create(out, meta={"plan": plan_dict, "target": world.target_spec, "scenario": scenario,
                                        "camera": "sim:stereo", "stage": "sim:turntable"})
    atomic_write_text(session.truth_path, yaml.safe_dump(world.truth_dict(), sort_keys=False))
    camera = open_camera("sim:stereo")
    stage = open_stage("sim:turntable")
    recording = Recording(session.recording_path)
    try:
        progress = ProgressBar() if req.progress else None
        run = run_plan(plan, camera, stage, session, target=world.target, recorder=recording, progress=progress)
        if not run.ok:
            raise InputError(f"the capture did not complete: {run.to_dict()}")
        # again after the capture: the truth now holds every true and commanded stage position
        atomic_write_text(session.truth_path, yaml.safe_dump(world.truth_dict(), sort_keys=False))
        views = find_images(str(out))
        detections, sizes = detect_views(world.target, views, trace=recording)
        name, opts = model_options(req.model)
        cal = calibrate_detections(detections, sizes, CalibrationOptions(model=name, model_options=opts),
                                   world.target, trace=recording, source=f"session {out}")
        recording.calibration(cal, world.target.corners()[1])
    finally:
        recording.close()
    results = session.results_dir
    results.mkdir(parents=True, exist_ok=True)
    write_calibration(cal, results / "calibration.yaml")
    # the validation every user runs (rigcal validate, the desktop program), with the truth.yaml
    # comparison that a simulated session adds
    validation = validate_session(ValidateOptions(out)).truth
    if validation is None:
        raise InputError(f"{session.truth_path} was not written; the demo cannot compare with the truth")
    atomic_write_text(results / "validation.yaml", yaml.safe_dump(validation, sort_keys=False))
    out_summary = summary(cal)
    out_summary.update(
        ok=validation["pass"], session=str(out), calibration=str(results / "calibration.yaml"),
        recording=str(session.recording_path), truth=str(session.truth_path), validation=validation,
    )
    return out_summary
