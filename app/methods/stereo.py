"""``rigcal calibrate --method stereo`` and ``--method handeye``: the runners of ``calib/stereo.py``
and ``calib/handeye.py`` for the method registry (``app/methods/registry.py``).

``stereo`` calibrates the first two cameras (a session, or ``--left``/``--right`` image folders),
writes the §10.5 figures into ``extra.stereo`` and logs the rectified pair and its disparity
image of the first shared view. ``handeye`` needs a session: the commanded stage positions of its
counted poses come in SI (``MethodInput.stage_si``, from the calibrate service); a rotary axis
swept with the other axes held (a turntable, on a tilt cradle or not) gives the turntable axis in
rig coordinates, linear axes give their directions. Its checks (``calib/handeye.py``):
``handeye_residual``, the F test of the commanded motions against the camera-only fit, and for a
turntable ``handeye_axis`` (advisory), its axis against the board poses' own.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration
from rigcal.calib.errors import InputError


def _options(inp: MethodInput) -> Any:
    from rigcal.app.methods.board import calibration_options

    return calibration_options(inp.options)


def stereo(inp: MethodInput) -> Calibration:
    """Joint stereo calibration with the quality figures and the three approaches of §10.5."""
    from rigcal.calib.stereo import calibrate_stereo

    if len(inp.detections) < 2:
        raise InputError(
            f"--method stereo needs two cameras; {inp.source} has {len(inp.detections)} "
            "(give a stereo session, or --left and --right globs)"
        )
    from rigcal.app.methods.board import chosen_options

    pair = {c: inp.detections[c] for c in list(inp.detections)[:2]}
    options, selection = chosen_options(pair, inp.sizes, _options(inp), trace=inp.trace)
    res = calibrate_stereo(inp.detections, inp.sizes, options, trace=inp.trace)
    cal = res.calibration
    if selection is not None:
        cal.extra["model_selection"] = selection
    check = _rectified_views(inp, res)
    if check:
        cal.extra["stereo"]["quality"].update(check)
    cal.solve.update(target=inp.target.to_dict(), input=inp.source)
    return cal


def _rectified_views(inp: MethodInput, res: Any) -> dict[str, float]:
    """Rectify the first shared view's images, match them along rows (SGBM), log both and the
    disparity image, and compare SGBM's disparity at the corners with the corners' own."""
    from rigcal.app.capture.detections import read_image
    from rigcal.calib.rectify import rectification_maps, rectify_image, rectify_points
    from rigcal.calib.stereo import conjugate_pairs, corner_disparity_check, disparity

    views = inp.images
    if views is None:
        return {}
    c0, c1 = res.cameras
    pairs = conjugate_pairs(inp.detections[c0], inp.detections[c1])
    pair = next((p for p in pairs if str(p.view) in views.files.get(c0, {}) and str(p.view) in views.files.get(c1, {})),
                None)
    if pair is None:
        return {}
    cal, r = res.calibration, res.rectification
    m0, m1 = cal.cameras[c0].model, cal.cameras[c1].model
    images = []
    for cam, m, R, P in ((c0, m0, r.R0, r.P0), (c1, m1, r.R1, r.P1)):
        im = read_image(views.files[cam][str(pair.view)])
        if im.ndim == 3:
            im = im[..., :3].mean(axis=2).astype(np.uint8)
        if im.dtype != np.uint8:
            im = (im / max(float(im.max()), 1.0) * 255.0).astype(np.uint8)
        rect = rectify_image(im, rectification_maps(m, R, P))
        inp.trace.stage("stereo/rectified", camera=cam, view=str(pair.view), image=rect)
        images.append(rect)
    u0 = rectify_points(m0, r.R0, r.P0, pair.q0)
    u1 = rectify_points(m1, r.R1, r.P1, pair.q1)
    dmax = float(np.max(u0[:, 0] - u1[:, 0]))
    disp = disparity(images[0], images[1], max_disparity=int(max(16.0, 1.25 * dmax + 16)))
    med, valid = corner_disparity_check(disp, u0, u1)
    shown = np.nan_to_num(disp, nan=0.0)
    inp.trace.stage("stereo/disparity", view=str(pair.view),
                    image=(255.0 * shown / max(float(shown.max()), 1.0)).astype(np.uint8), disparity=disp)
    out = {"sgbm_view": str(pair.view), "sgbm_corner_valid_fraction": valid}
    if np.isfinite(med):
        out["sgbm_corner_disparity_median_px"] = med
    return out


def handeye(inp: MethodInput) -> Calibration:
    """The stage in rig coordinates from a session's commanded positions and its board poses."""
    from rigcal.app.methods.board import solve_boards
    from rigcal.calib.handeye import (
        fit_linear_axes,
        fit_stage_axis,
        free_pose_rss,
        linear_stage_check,
        stage_axis_check,
        stage_constraint_check,
    )

    if inp.session is None:
        raise InputError(
            "--method handeye needs a session folder: its poses.jsonl holds the commanded stage positions"
        )
    commanded = inp.stage_si
    axes = sorted({k for c in commanded.values() for k in c})
    if not axes:
        raise InputError(f"session {inp.session}: no pose has a commanded stage position; capture with a stage")
    kinds = {ax: inp.axis_kinds.get(ax, "linear") for ax in axes}
    cal = solve_boards(inp.detections, inp.sizes, _options(inp), trace=inp.trace)
    cal.method = "handeye"
    views = {v.name: v.T_rig_board for v in cal.views if v.name in commanded}
    index = {name: i for i, name in enumerate(sorted(views, key=lambda n: (len(n), n)))}
    sweep = rotary_sweep(commanded, axes, kinds)
    if sweep is not None:
        ax, held = sweep
        swept = [v for v in views if ax in commanded[v]]
        # every view takes part: the swept ones tied to their angles, the others with a pose of their own
        everything = {v.name: v.T_rig_board for v in cal.views}
        index = {name: i for i, name in enumerate(sorted(everything, key=lambda n: (len(n), n)))}
        obs = _inlier_observations(inp, cal, index)
        models = {c: r.model for c, r in cal.cameras.items()}
        T_rig_cam = {c: r.T_rig_cam for c, r in cal.cameras.items()}
        T_rig_board = {index[v]: T for v, T in everything.items()}
        res = fit_stage_axis(models, T_rig_cam, obs, {index[v]: commanded[v][ax] for v in swept}, T_rig_board,
                             trace=inp.trace)
        # the same corners at the camera-only fit's own board poses: the yardstick of the stage model
        rss_free, n = free_pose_rss(models, T_rig_cam, T_rig_board, obs)
        cal.checks.append(stage_constraint_check(
            rss_free, res.rss_px2, n, res.parameter_count, 6 * res.constrained_views - 10))
        posed = sorted(swept, key=lambda n: (len(n), n))
        cal.checks.append(stage_axis_check(res, [views[v] for v in posed], np.array([commanded[v][ax] for v in posed])))
        cal.extra["stage"] = {
            "kind": "rotary", "axis": ax, "direction_rig": res.direction.tolist(), "point_rig_m": res.point.tolist(),
            "sigma_direction_rad": res.sigma_direction_rad, "sigma_point_m": res.sigma_point_m,
            "rms_px": res.rms_px, "poses": res.poses,
            "angle_residual_rms_rad": float(np.sqrt(np.mean(res.angle_residuals_rad**2))),
        }
        if held:
            cal.extra["stage"]["held_si"] = held
        return _with_source(cal, inp)
    if all(kinds[a] == "linear" for a in axes):
        names = sorted(views, key=lambda n: (len(n), n))
        S = np.array([[commanded[n].get(a, np.nan) for a in axes] for n in names])
        if not np.all(np.isfinite(S)):
            raise InputError("every pose must command every linear axis for the stage-axes fit")
        res = fit_linear_axes([views[n] for n in names], S, axes)
        obs = _inlier_observations(inp, cal, index)
        # the camera-only fit's unknowns: its free intrinsics, the rig transforms and a pose per view
        free = sum(len(r.sigma) for r in cal.cameras.values()) + 6 * (len(cal.cameras) - 1) + 6 * len(cal.views)
        cal.checks.append(linear_stage_check(
            {c: r.model for c, r in cal.cameras.items()}, {c: r.T_rig_cam for c, r in cal.cameras.items()},
            {index[n]: views[n] for n in names}, obs, {index[n]: S[i] for i, n in enumerate(names)}, free))
        cal.extra["stage"] = {
            "kind": "linear", "axes": axes, "directions_rig": res.directions.tolist(), "scales": res.scales.tolist(),
            "sigma_direction_rad": res.sigma_direction_rad.tolist(), "angles_deg": np.degrees(res.angles_rad).tolist(),
            "rms_m": res.rms_m,
        }
        return _with_source(cal, inp)
    raise InputError(
        f"session {inp.session}: axes {', '.join(f'{a} ({kinds[a]})' for a in axes)}; --method handeye solves one "
        "rotary axis swept with the other axes held (a turntable) or linear axes; for a robot or tracker, give its "
        "poses to calib.handeye.hand_eye"
    )


def rotary_sweep(commanded: dict[str, dict[str, float]], axes: list[str],
                  kinds: dict[str, str]) -> tuple[str, dict[str, float]] | None:
    """The rotary axis whose poses hold every other axis at one commanded position, and those
    positions (SI): a turntable sweep, possibly beside poses that move other axes (a tilt for the
    calibration views). None unless exactly one rotary axis is swept so."""
    found = []
    for ax in axes:
        if kinds[ax] != "rotary":
            continue
        poses = [c for c in commanded.values() if ax in c]
        held: dict[str, float] = {}
        for other in (a for a in axes if a != ax):
            values = {c.get(other) for c in poses}
            if len(values) != 1 or None in values:
                break
            held[other] = float(values.pop())
        else:
            found.append((ax, held))
    return found[0] if len(found) == 1 else None


def _inlier_observations(inp: MethodInput, cal: Calibration, index: dict[str, int]) -> list[Any]:
    """The corners of the posed views the camera-only fit kept (its outliers left out), as the
    stage fit's observations (view = ``index[name]``)."""
    from rigcal.calib.bundle import BoardObservation

    rejected: dict[tuple[str, str], set[int]] = {}
    for o in cal.outliers:
        rejected.setdefault((o.camera, o.view), set()).add(o.corner_id)
    out = []
    for c, dets in inp.detections.items():
        for v, d in dets.items():
            if v not in index or len(d) < 6:
                continue
            ids = np.asarray(d.ids)
            keep = ~np.isin(ids, sorted(rejected.get((c, v), ())))
            if keep.sum() >= 6:
                out.append(BoardObservation(c, index[v], ids[keep], np.asarray(d.q)[keep], np.asarray(d.p_board)[keep]))
    return out


def _with_source(cal: Calibration, inp: MethodInput) -> Calibration:
    cal.solve.update(target=inp.target.to_dict(), input=inp.source)
    return cal
