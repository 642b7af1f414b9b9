"""A small rendered turntable session shared by the report and validate tests.

``build_session`` runs what ``rigcal demo`` runs — the simulated stereo head and turntable
through the capture engine into a session, detection on the written frames, calibration —
but at 640×400 with one ray per pixel, so that a session takes seconds.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
from pathlib import Path
from typing import Any

import yaml

from rigcal.app.capture.detections import detect_views, find_images
from rigcal.app.capture.engine import run_plan
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.app.demos.turntable import demo_plan
from rigcal.app.methods.board import calibrate_detections, model_options
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.io.calibration_yaml import write_calibration
from rigcal.calib.rig_from_boards import CalibrationOptions
from rigcal.drivers.sim.devices import set_world
from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world
from rigcal.drivers.specs import open_camera, open_stage


def build_session(out: Path, *, step_error_deg: float = 0.0, poses: int = 8, seed: int = 0) -> dict[str, Any]:
    """Capture and calibrate a small simulated turntable session in ``out``; returns
    ``{"session", "calibration", "world", "detections"}``. The capture stores every pose's
    corners (``detections/``); the calibration reads them back."""
    world = turntable_stereo_world(seed=seed, image_size=(640, 400), step_error_deg=step_error_deg,
                                   render_options=RenderOptions(supersample=1))
    set_world(world)
    plan_dict = demo_plan(world, poses)
    session = Session.create(out, meta={"plan": plan_dict, "target": world.target_spec, "camera": "sim:stereo",
                                        "stage": "sim:turntable", "scenario": "report-test"})
    atomic_write_text(session.truth_path, yaml.safe_dump(world.truth_dict(), sort_keys=False))
    run = run_plan(load_plan(plan_dict), open_camera("sim:stereo"), open_stage("sim:turntable"), session,
                   target=world.target)
    assert run.ok, run.to_dict()
    detections, sizes = detect_views(world.target, find_images(str(out)))
    name, opts = model_options("pinhole")
    cal = calibrate_detections(detections, sizes, CalibrationOptions(model=name, model_options=opts),
                               world.target, source=f"session {out}")
    session.results_dir.mkdir(parents=True, exist_ok=True)
    write_calibration(cal, session.results_dir / "calibration.yaml")
    return {"session": out, "calibration": session.results_dir / "calibration.yaml", "world": world,
            "detections": detections}


@functools.cache
def shared_session(step_error_deg: float = 0.0, poses: int = 8) -> dict[str, Any]:
    """One session per kind for the whole test run (the report and validate tests share them);
    it lives in a fresh temporary folder, and tests only read it."""
    out = Path(tempfile.mkdtemp(prefix="rigcal-report-test-")) / "session"
    return build_session(out, step_error_deg=step_error_deg, poses=poses)


def command(module: Any, argv: list[str]) -> int:
    """Run a subcommand module as ``rigcal`` does (its own parser plus ``--json``)."""
    from rigcal.calib.errors import RigcalError

    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    module.add_arguments(p)
    args = p.parse_args(argv)
    try:
        return int(module.run(args) or 0)
    except RigcalError as e:
        print(f"error: {e}")
        return e.exit_status
