"""The turntable demos: capture → calibrate → validate → export on the simulated rig.

A simulated stereo head looks at a ChArUco board on a simulated turntable. ``turntable-stereo``
uses the two-axis rig (the turntable on a tilt cradle, axis B): the platter's sweep at B = 0,
then tilted poses that bring the board to the image edges and corners (:func:`tilt_plan`);
``turntable-only`` keeps the turntable alone and its sweep (:func:`demo_plan`), which leaves the
image's outer 20 % without corners. The poses are captured into a session (frames, poses.jsonl,
truth.yaml, recording.rrd, results/coverage.yaml), the rig is calibrated from the frames alone
(the calibrate service gives it its verdict), and the result is validated as ``rigcal validate``
validates it (``app/services/validate.py``) on the sweep's poses, with its comparison against
``truth.yaml``: intrinsics and baseline against the truth, and the turntable axis recovered from
the calibrated board poses against the true axis. Each camera's estimate is also projected
against its true model over the whole image (:func:`truth_errors`), beside the projection σ the
calibration predicts for itself at the image corners. The demo passes when the verdict and the
truth comparison both do. The calibration is then exported beside ``results/calibration.yaml``
in the formats of OpenCV, ROS and Kalibr (:data:`DEMO_EXPORTS`), as ``rigcal export`` writes them.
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
from rigcal.app.services.validate import ValidateOptions, validate_session, write_validation
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import InputError, RigcalError
from rigcal.calib.io.formats import default_output, write_any
from rigcal.calib.models.base import CameraModel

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
        # the rig's baseline as a specification states it (to the millimetre): rigcal calibrate
        # says when the result disagrees with it
        "nominal_baseline_m": nominal_baseline_m(world),
        "poses": steps,
    }


def nominal_baseline_m(world: Any) -> float | None:
    """The distance of the world's first two cameras rounded to the millimetre (None for one camera)."""
    cams = [T for _model, T in world.cameras.values()]
    if len(cams) < 2:
        return None
    return round(float(np.linalg.norm(np.asarray(cams[1])[:3, 3] - np.asarray(cams[0])[:3, 3])), 3)


def tilt_plan(world: Any, poses: int | None = None) -> dict[str, Any]:
    """The two-axis rig's plan: the platter's sweep at B = 0 (``poses`` evenly spaced if given),
    each sweep pose followed by the world's tilted poses at its angle (``world.tilt_poses_deg``;
    with ``poses`` given, at the sweep angle nearest theirs).

    A sweep pose commands A and B = 0; a tilted pose moves B alone. So the poses that command A
    are the sweep, a turntable's rotation about one axis, which is what ``rigcal validate``
    fits (it takes the poses that command its axis), and the tilted ones add the image edges and
    corners to the calibration without entering the axis fit."""
    if world.tilt is None:
        raise InputError("this simulated rig has no tilt cradle: use demo_plan for a turntable alone")
    plan = demo_plan(world, poses)
    angles = ([float(a) for a in world.sweep_angles_deg()] if poses is None
              else [float(step["A"]) for step in plan["poses"]])
    steps: list[dict[str, Any]] = []
    for i, a in enumerate(angles):
        steps.append({"A": round(a, 6), "B": 0.0})
        for ta, tb in world.tilt_poses_deg:
            if int(np.argmin([abs(ta - x) for x in angles])) == i:
                steps.append({"B": round(float(tb), 6)})
    axis = world.stage.axes["B"]
    plan["stage"]["axes"]["B"] = {"unit": "deg", "min": axis.min, "max": axis.max}
    plan["poses"] = steps
    return plan


def rig_plan(world: Any, poses: int | None = None) -> dict[str, Any]:
    """The plan that belongs to the simulated rig: :func:`tilt_plan` on the two-axis rig, else
    :func:`demo_plan`."""
    return tilt_plan(world, poses) if world.tilt is not None else demo_plan(world, poses)


def run_turntable_demo(
    req: DemoRequest, *, step_error_deg: float = 0.0, scenario: str = "turntable-stereo", tilt: bool = True
) -> dict[str, Any]:
    """Capture the plan of the rig into ``req.out`` (``tilt``: the two-axis rig and
    :func:`tilt_plan`, where the lenses have one — pinhole —, else the turntable alone and its
    sweep), calibrate it and validate it through the services the command line and the desktop
    program use (``run_capture``, ``calibrate_session``, ``validate_session``); every stage goes
    to the session's one ``recording.rrd``. Returns the calibration summary (with its
    ``verdict``) with the session's files, ``validation`` (the comparison with ``truth.yaml``),
    ``coverage`` (per camera the fraction of image cells with corners and what is missing, the
    suggested poses), ``truth_error`` (:func:`truth_errors`), ``predicted_corner_sigma_px`` and
    ``actual_corner_error_px`` per camera, and the exports (none when the verdict fails); ``ok``
    when the verdict and the truth comparison both pass."""
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import turntable_stereo_world

    out = Path(req.out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not empty; choose another --out or remove it")
    two_axis = tilt and req.model == "pinhole"
    world = turntable_stereo_world(model=req.model, seed=req.seed, step_error_deg=step_error_deg, tilt=two_axis)
    set_world(world)
    capture_session(out, rig_plan(world, req.poses), world.truth_dict, progress=req.progress)
    Session.open(out).update_meta(scenario=scenario)
    # the pinhole rig is calibrated as rigcal calibrate does by default: the model chosen from the data
    cal = calibrate_captured(out, BoardOptions() if req.model == "pinhole" else BoardOptions(model=req.model))
    checked = validate_session(ValidateOptions(out))
    validation = checked.truth
    if validation is None:
        raise InputError(f"{out / 'truth.yaml'} was not written; the demo cannot compare with the truth")
    results = out / "results"
    write_validation(checked, results / "validation.yaml")
    verdict_ok = cal.verdict is not None and cal.verdict.passed
    if verdict_ok:
        exports = export_calibration(cal, results / "calibration.yaml")
    else:
        # calibration.yaml carries the failed verdict; the other systems' files cannot say it, so a
        # calibration the verdict does not vouch for is not left where they would pick it up
        exports = {fmt: {"path": str(default_output(results / "calibration.yaml", fmt, len(cal.cameras))),
                         "error": "not written: the calibration is NOT TRUSTWORTHY (see its verdict above); "
                                  "capture what it asks for and calibrate again"} for fmt in DEMO_EXPORTS}
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    errors = truth_errors(cal, truth)
    out_summary = summary(cal)
    out_summary.update(
        ok=bool(verdict_ok and validation["pass"]), session=str(out), calibration=str(results / "calibration.yaml"),
        recording=str(out / "recording.rrd"), truth=str(out / "truth.yaml"), validation=validation,
        exports=exports, rig="turntable on a tilt cradle (A, B)" if two_axis else "turntable alone (A)",
        coverage=coverage_summary(results / "coverage.yaml"), truth_error=errors,
        predicted_corner_sigma_px={c: e["predicted_corner_sigma_px"] for c, e in errors.items()},
        actual_corner_error_px={c: e["corner_error_px"] for c, e in errors.items()},
    )
    if tilt and not two_axis:
        out_summary["note"] = f"the two-axis rig has pinhole lenses; the {req.model} demo runs the turntable alone"
    return out_summary


def coverage_summary(path: Path) -> dict[str, Any]:
    """What the capture's ``coverage.yaml`` says, in short: per camera the fraction of the 10 x 10
    image cells holding corners and what is missing; the suggested poses and what no stage
    position gives."""
    from rigcal.calib.io.yamlsafe import load_yaml, read_text

    if not path.is_file():
        raise InputError(f"{path} was not written; the capture's coverage is unknown")
    d = load_yaml(read_text(path), str(path)) or {}
    return {"under_covered": bool(d.get("under_covered")),
            "cameras": {c: {"cell_fraction": float(v["cell_fraction"]), "missing": list(v.get("missing") or [])}
                        for c, v in (d.get("cameras") or {}).items()},
            "suggestions": list(d.get("suggestions") or []), "unreachable": list(d.get("unreachable") or [])}


def truth_model(entry: dict[str, Any]) -> CameraModel:
    """A camera's true model from its ``truth.yaml`` entry (the ``calibration.yaml`` shape)."""
    from rigcal.calib.models.base import model_class

    values = {**entry.get("intrinsics", {}), **entry.get("distortion", {})}
    return model_class(entry["model"]).from_values(tuple(entry["image_size"]), values, **(entry.get("options") or {}))


def truth_errors(cal: Calibration, truth: dict[str, Any], grid_step_px: float = 16.0) -> dict[str, dict[str, Any]]:
    """Each camera's estimate against its true model: camera -> figures in pixels.

    ``max_px``: the largest projection difference over the whole image (a grid of ``grid_step_px``
    reaching every edge), after the rotation that best aligns the two cameras within mrcal's
    focus circle (radius min(W, H)/6 about the centre; ``rigcal.calib.compare``), which any use of
    a camera absorbs; ``focus_max_px`` the largest within that circle; ``corner_error_px`` the
    largest at the four image corners; ``predicted_corner_sigma_px`` the projection σ the
    calibration's verdict predicts at the same corners (``calib/assess.py`` ``combined_sigma``,
    mode camera, the same rotation removed: the radius holding 68.3 % of the projection averaged
    over the calibrated model and the richer models of its family refitted on the same corners,
    by their evidence, taken at the rays the calibrated model assigns to the pixels), the largest
    of the four, None when no σ is known at any of them; ``corner_sigma_by_model_px`` each
    model's own σ there (label -> px, None where unknown), ``corner_offset_by_model_px`` its
    largest distance there from the calibrated projection, ``weight_by_model`` its weight;
    ``corners_without_sigma`` how many of the four have none."""
    from rigcal.calib.assess import combined_sigma, corner_values, whole_image_uncertainty
    from rigcal.calib.compare import projection_difference

    out: dict[str, dict[str, Any]] = {}
    for name, cam in cal.cameras.items():
        if name not in truth.get("cameras", {}):
            continue
        diff = projection_difference(truth_model(truth["cameras"][name]), cam.model, distance_m=None,
                                     grid_step_px=grid_step_px)
        corners = corner_values(diff.diff_px)
        maps = whole_image_uncertainty(cal, name, mode="camera", distance_m=None, grid_step_px=grid_step_px)
        s = corner_values(combined_sigma(maps))
        finite = s[np.isfinite(s)]
        by_model, offsets, weights = {}, {}, {}
        for m in maps:
            c, o = corner_values(m.sigma_px), corner_values(m.offset_px)
            by_model[m.label] = float(np.nanmax(c)) if np.isfinite(c).any() else None
            offsets[m.label] = float(np.nanmax(o)) if np.isfinite(o).any() else None
            weights[m.label] = m.weight
        out[name] = {"max_px": float(np.nanmax(diff.diff_px)), "focus_max_px": diff.max_px,
                     "corner_error_px": float(np.nanmax(corners)),
                     "predicted_corner_sigma_px": float(finite.max()) if finite.size else None,
                     "corner_sigma_by_model_px": by_model, "corner_offset_by_model_px": offsets,
                     "weight_by_model": weights,
                     "corners_without_sigma": int(4 - finite.size)}
    return out


def demo_lines(result: dict[str, Any]) -> list[str]:
    """The turntable demo's own lines of the printout: the coverage per camera and what is missing,
    the largest error against the truth over the whole image, the predicted σ and the actual
    error at the image corners."""
    lines: list[str] = []
    cov = result.get("coverage") or {}
    cams = cov.get("cameras") or {}
    if cams:
        lines.append(f"rig: {result.get('rig', '')}; coverage: "
                     + ", ".join(f"{c} {100 * v['cell_fraction']:.0f} % of the image cells" for c, v in cams.items()))
        for c, v in cams.items():
            regions = [m for m in v["missing"] if m.startswith("no corners")]
            if regions:
                lines.append(f"  uncovered in {c}: " + "; ".join(m.removeprefix("no corners in ") for m in regions))
        for sg in cov.get("suggestions", [])[:4]:
            pos = ", ".join(f"{k}={round(float(x), 1) + 0.0:g}" for k, x in sg["position"].items())
            lines.append(f"  suggested pose {pos}: {sg.get('summary') or '; '.join(sg.get('covers', []))}")
        if cov.get("unreachable"):
            lines.append(f"  no stage position gives: {'; '.join(cov['unreachable'])}")
    errs = result.get("truth_error") or {}
    if errs:
        lines.append("largest error against the truth over the whole image: "
                     + ", ".join(f"{c} {e['max_px']:.2f} px" for c, e in errs.items()))
        lines.append("image corners, predicted σ against the actual error: " + ", ".join(
            f"{c} {_px(e['predicted_corner_sigma_px'])} against {e['corner_error_px']:.2f} px"
            + (f" ({e['corners_without_sigma']} of 4 corners without a σ: the calibrated model maps no ray there)"
               if e["corners_without_sigma"] else "") for c, e in errs.items()))
        if any(len(e.get("corner_sigma_by_model_px") or {}) > 1 for e in errs.values()):
            for c, e in errs.items():
                off, w = e.get("corner_offset_by_model_px") or {}, e.get("weight_by_model") or {}
                lines.append(f"  at {c}'s corners, each model (weight, σ, distance from the calibrated): " + "; ".join(
                    f"{label} {w.get(label, float('nan')):.3g}, {_px(v)}"
                    + (f", {_px(off[label])}" if off.get(label) else "")
                    for label, v in e["corner_sigma_by_model_px"].items()))
    if result.get("note"):
        lines.append(f"note: {result['note']}")
    return lines


def _px(v: float | None) -> str:
    return "none" if v is None else f"{v:.2f} px"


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
