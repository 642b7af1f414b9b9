"""``rigcal calibrate --method generic-central | generic-noncentral | generic-auto`` (seed 002).

The detections of the first camera are matched densely to a pixel lattice by local
homographies (``calib/generic/dense.py``), then calibrated by the complete generic procedure;
``generic-auto`` chooses central or non-central by the model selection of §3.3. Every stage
(grid poses, rays, residuals) is also drawn in the rerun recording when the trace is one
(``app/output/recording.py``).
"""

from __future__ import annotations

from typing import Any

from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration

#: lattice spacing: this fraction of the image width, at least 4 px
LATTICE_FRACTION = 1.0 / 40.0


def matches_from_detections(inp: MethodInput, camera: str) -> Any:
    """The dense lattice matches of one camera's detections."""
    from rigcal.calib.generic.dense import dense_matches
    from rigcal.calib.generic.matches import GridMatches, Lattice

    size = inp.sizes[camera]
    step = float(inp.options.lattice_step or max(4.0, round(size[0] * LATTICE_FRACTION)))
    lattice = Lattice.covering(size, step)
    grids = []
    for view, det in sorted(inp.detections[camera].items()):
        if det is None or len(det.ids) < 4:
            continue
        g = dense_matches(str(view), det.q, det.p_board, lattice)
        if g.pixel.size >= 10:
            grids.append(g)
    return GridMatches(size, lattice, grids)


def _first_camera(inp: MethodInput) -> str:
    from rigcal.calib.errors import DetectionError

    if not inp.detections:
        raise DetectionError("no camera has detections; generic calibration needs images of the target")
    return sorted(inp.detections)[0]


def _run(inp: MethodInput, kind: str) -> Calibration:
    from rigcal.calib.generic.calibrate import calibrate_auto, calibrate_central, calibrate_noncentral
    from rigcal.calib.generic.result import to_calibration

    cam = _first_camera(inp)
    m = matches_from_detections(inp, cam)
    trace = inp.trace  # a recording draws the generic/ stages in 3-D (app/output/recording.py)
    extra: dict[str, Any] = {}
    if kind == "central":
        cal = calibrate_central(m, trace=trace)
    elif kind == "noncentral":
        cal = calibrate_noncentral(m, trace=trace)
    else:
        auto = calibrate_auto(m, trace=trace)
        cal = auto.chosen
        extra["selection"] = auto.choice.as_dict()
    out = to_calibration(cal, m, camera=cam, extra=extra)
    out.solve = {"source": inp.source, "lattice": m.lattice.as_dict()}
    return out


def generic_central(inp: MethodInput) -> Calibration:
    return _run(inp, "central")


def generic_noncentral(inp: MethodInput) -> Calibration:
    return _run(inp, "noncentral")


def generic_auto(inp: MethodInput) -> Calibration:
    return _run(inp, "auto")
