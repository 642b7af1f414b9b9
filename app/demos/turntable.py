"""The ``turntable-stereo`` demo: capture → calibrate → validate → export on the simulated rig.

A simulated stereo head looks at a ChArUco board on a simulated turntable. The sweep is captured
into a session (frames, poses.jsonl, truth.yaml, recording.rrd), the rig is calibrated from the
frames alone, and the result is validated: intrinsics and baseline against the truth, and the
turntable axis recovered from the calibrated board poses against the true axis.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rigcal.app.demos.scenarios import DemoRequest
from rigcal.app.output.recording import Recording
from rigcal.app.services.inputs import calibrate_detections, detect_views, find_images, model_options, summary
from rigcal.calib.calibrate import CalibrationOptions
from rigcal.calib.errors import InputError
from rigcal.calib.geometry import rotation_angle
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.io.calibration_yaml import write_calibration
from rigcal.calib.turntable import axis_angle_error_rad, axis_distance_m
from rigcal.calib.validate import validate_turntable_calibration

#: validation tolerances of the demo (the simulated truth is exact, so these are tight)
AXIS_TOLERANCE_DEG = 0.1
AXIS_POSITION_TOLERANCE_M = 0.0005
BASELINE_TOLERANCE = 0.001  # relative
STEP_ERROR_TOLERANCE_DEG = 0.02  # measured against injected over-travel per move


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
    records = {str(r.index): r for r in session.records()}
    validation = validate_against_truth(cal, world, records)
    atomic_write_text(results / "validation.yaml", yaml.safe_dump(validation, sort_keys=False))
    out_summary = summary(cal)
    out_summary.update(
        ok=validation["pass"], session=str(out), calibration=str(results / "calibration.yaml"),
        recording=str(session.recording_path), truth=str(session.truth_path), validation=validation,
    )
    return out_summary


def validate_against_truth(cal: Any, world: Any, records: dict[str, Any]) -> dict[str, Any]:
    """Estimate against the simulated truth: intrinsics (in σ), baseline, turntable axis and steps.

    The turntable part is the stage validation of ``calib/validate.py`` (circle fits, axis,
    each step's turn): the axis must be within AXIS_TOLERANCE_DEG of the true one and the
    measured over-travel per move within STEP_ERROR_TOLERANCE_DEG of the injected one.
    """
    out: dict[str, Any] = {"cameras": {}}
    for name, (true_model, T_true) in world.cameras.items():
        cam = cal.cameras[name]
        errs = {}
        for n in ("fx", "fy", "cx", "cy"):
            e = cam.model.param(n) - true_model.param(n)
            errs[n] = {"error": e, "sigma": cam.sigma.get(n), "z": e / cam.sigma[n] if cam.sigma.get(n) else None}
        out["cameras"][name] = {
            "intrinsics": errs,
            "rotation_error_deg": math.degrees(rotation_angle(cam.T_rig_cam[:3, :3].T @ T_true[:3, :3])),
        }
    true_baseline = float(np.linalg.norm(world.cameras["cam1"][1][:3, 3]))
    out["baseline"] = {"estimate_m": cal.baseline_m, "truth_m": true_baseline,
                       "relative_error": (cal.baseline_m - true_baseline) / true_baseline}
    # the stage's motion seen through the calibration: circle fits, axis, every step's turn
    commanded = {name: float(r.commanded["A"]) for name, r in records.items() if "A" in r.commanded}
    stage = validate_turntable_calibration(cal, commanded, world.target.corners()[1])
    tv = stage.turntable
    truth = world.truth_dict()["stage"]
    true_dir = np.asarray(truth["axis_rig"], dtype=float)
    true_point = np.asarray(truth["point_on_axis_rig"], dtype=float)
    true_step_error = float(truth["step_error_deg"])
    step_err = tv.step_error_deg
    out["turntable"] = {
        "axis_rig": tv.axis.direction.tolist(),
        "point_on_axis_rig": tv.axis.point.tolist(),
        "axis_error_deg": math.degrees(axis_angle_error_rad(tv.axis.direction, true_dir)),
        "circle_axis_error_deg": math.degrees(axis_angle_error_rad(tv.circle_axis_direction, true_dir)),
        "axis_position_error_m": axis_distance_m(true_point, true_dir, tv.axis.point),
        "step_error_deg": {"mean": float(np.mean(step_err)), "max_abs": float(np.max(np.abs(step_err))),
                           "per_step": step_err.tolist()},
        "overtravel_deg": {"measured": tv.overtravel_deg, "truth": true_step_error,
                           "error": tv.overtravel_deg - true_step_error},
        "circle_rms_m": tv.circle_rms_m,
        "circle_rms_percent": tv.circle_rms_percent,
        "planarity_rms_m": tv.planarity_rms_m,
    }
    # the stage validation a technician sees (it fails when the stage over-travels; that is
    # the stage's fault, and the demo's job is to measure it right)
    out["stage_validation"] = {"pass": stage.passed, "checks": [c.to_dict() for c in stage.checks],
                               "failed": [c.name for c in stage.failed]}
    out["pass"] = bool(
        out["turntable"]["axis_error_deg"] <= AXIS_TOLERANCE_DEG
        and out["turntable"]["axis_position_error_m"] <= AXIS_POSITION_TOLERANCE_M
        and abs(out["baseline"]["relative_error"]) <= BASELINE_TOLERANCE
        and abs(out["turntable"]["overtravel_deg"]["error"]) <= STEP_ERROR_TOLERANCE_DEG
    )
    out["tolerances"] = {"axis_deg": AXIS_TOLERANCE_DEG, "axis_position_m": AXIS_POSITION_TOLERANCE_M,
                         "baseline_relative": BASELINE_TOLERANCE, "overtravel_deg": STEP_ERROR_TOLERANCE_DEG}
    return out
