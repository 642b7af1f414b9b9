"""The orient job behind ``rigcal orient``: a calibrated rig reported in the user's world frame
(Jain, Kasturi & Schunck 1995, §10.5 task 7, absolute orientation; ``calib/absolute_orientation.py``).

The world is given either by known world coordinates of board corners at one marked board pose
(``world_points``: a CSV ``id,x,y,z`` in metres, the target's corner ids, at the view ``view``), or
by the board of a marked view (``world_view``). The result goes into calibration.yaml as
``extra.world``: ``T_world_rig`` (4, 4), each camera's ``T_world_cam``, what gave the frame, the
fit's residual RMS (m) and scale, and its checks: ``world_fit`` (RMS within ``tolerance_m``) and
``world_scale`` (the similarity's scale within ``scale_tolerance`` of 1: the board's and the
world's lengths agree).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.verdict import Verdict, VerdictCheck

#: the world points' residual RMS a frame may have (m) when the user states none
DEFAULT_TOLERANCE_M = 1e-3
#: how far the world points' scale may be from the board's (relative), as the known-baseline check
SCALE_TOLERANCE = 0.02


@dataclass(frozen=True)
class OrientOptions:
    """``calibration``: the calibration.yaml to orient; exactly one of ``world_points`` (CSV
    ``id,x,y,z``, metres) and ``world_view`` (a view name); ``view`` the view the world points were
    measured at (None: the first view); ``out`` where to write (None: ``calibration`` itself);
    ``tolerance_m`` the world points' largest residual RMS (m)."""

    calibration: Path
    world_points: Path | None = None
    world_view: str | None = None
    view: str | None = None
    out: Path | None = None
    tolerance_m: float = DEFAULT_TOLERANCE_M


@dataclass
class OrientResult:
    out: Path
    world: dict[str, Any]
    verdict: Verdict = field(default_factory=Verdict)


def read_world_points(path: Path) -> dict[int, np.ndarray]:
    """``id,x,y,z`` per line (metres; a header line and ``#`` comments allowed) -> {id: (3,)}."""
    from rigcal.calib.io.yamlsafe import read_text

    out: dict[int, np.ndarray] = {}
    for n, line in enumerate(read_text(path).splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [s.strip() for s in text.split(",")]
        try:
            if len(parts) != 4:
                raise ValueError
            cid, xyz = int(parts[0]), np.array([float(v) for v in parts[1:]])
        except ValueError:
            if not out and n == 1:
                continue  # a header line
            raise FileFormatError(f"{path}:{n}: expected 'id,x,y,z' (a corner id and metres), got {line!r}") from None
        if not np.all(np.isfinite(xyz)):
            raise FileFormatError(f"{path}:{n}: the coordinates must be finite numbers")
        if cid in out:
            raise FileFormatError(f"{path}:{n}: corner {cid} is given twice")
        out[cid] = xyz
    if len(out) < 3:
        raise InputError(f"{path}: {len(out)} world point(s); the absolute orientation needs at least 3 corners "
                         "not on one line")
    return out


def orient_calibration(options: OrientOptions) -> OrientResult:
    """Compute the world frame, store it in ``extra.world`` and write the calibration; see the module."""
    from rigcal.calib.absolute_orientation import world_from_points, world_from_view
    from rigcal.calib.io.atomic import check_output_file
    from rigcal.calib.io.calibration_yaml import read_calibration, write_calibration
    from rigcal.calib.targets import Target

    if (options.world_points is None) == (options.world_view is None):
        raise InputError("give the world frame: --world-points FILE (id,x,y,z of board corners) or --world-view NAME")
    if not options.tolerance_m > 0:
        raise InputError(f"--tolerance must be a positive length in metres, got {options.tolerance_m}")
    cal = read_calibration(options.calibration)
    views = {v.name: v for v in cal.views}
    if not views:
        raise InputError(f"{options.calibration}: the calibration has no board views to orient by")
    name = options.world_view if options.world_view is not None else (options.view or cal.views[0].name)
    if name not in views:
        raise InputError(f"view {name!r} is not in {options.calibration}; its views are {', '.join(views)}")
    out = Path(options.out) if options.out else Path(options.calibration)
    check_output_file(out)
    T_rig_board = views[name].T_rig_board
    checks = []
    if options.world_view is not None:
        frame = world_from_view(T_rig_board, name)
        checks.append(VerdictCheck("world_fit", 0.0, options.tolerance_m, "m", True,
                                   f"the board of view {name} is the world frame (exact)"))
    else:
        if not isinstance(cal.solve.get("target"), dict):
            raise InputError(f"{options.calibration}: the calibration does not record its target, so the corner ids "
                             "are unknown; calibrate again, or give --world-view NAME")
        ids, p_board = Target.from_dict(cal.solve["target"], source="calibration.yaml solve.target").corners()
        frame = world_from_points(T_rig_board, ids, p_board, read_world_points(Path(options.world_points)), name)
        fit_ok = bool(frame.rms_m <= options.tolerance_m)
        worst = float(np.max(np.linalg.norm(frame.residuals_m, axis=1)))
        checks.append(VerdictCheck(
            "world_fit", frame.rms_m, options.tolerance_m, "m", fit_ok,
            f"{frame.points} world points sit {frame.rms_m * 1e3:.3g} mm RMS (worst {worst * 1e3:.3g} mm) from the "
            f"board corners of view {name} moved into the world",
            "" if fit_ok else "check the world points' ids and coordinates, and that they were measured with the "
            f"board where view {name} saw it"))
        dev = abs(frame.scale - 1.0)
        scale_ok = bool(dev <= SCALE_TOLERANCE)
        checks.append(VerdictCheck(
            "world_scale", 100.0 * dev, 100.0 * SCALE_TOLERANCE, "%", scale_ok,
            f"the world points are {frame.scale:.5f} times the board's size",
            "" if scale_ok else "the board's and the world's lengths disagree: check the target's square size and "
            "the world points' unit (metres)"))
    verdict = Verdict(checks)
    world = {
        "T_world_rig": frame.T_world_rig, "source": frame.source, "view": name, "points": frame.points,
        "rms_m": frame.rms_m, "scale": frame.scale,
        "cameras": {c: frame.T_world_cam(cr.T_rig_cam) for c, cr in cal.cameras.items()},
        "verdict": verdict.to_dict(),
    }
    cal.extra["world"] = world
    write_calibration(cal, out)
    return OrientResult(out, world, verdict)
