"""``rigcal calibrate --method generic-central | generic-noncentral | generic-auto`` (seed 002).

The detections of the first camera are matched densely to a pixel lattice by local
homographies (``calib/generic/dense.py``), then calibrated by the complete generic procedure;
``generic-auto`` chooses central or non-central by the model selection of §3.3. Every stage
(grid poses, rays, residuals) is also drawn in the rerun recording when the trace is one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration
from rigcal.calib.trace import Trace

#: lattice spacing: this fraction of the image width, at least 4 px
LATTICE_FRACTION = 1.0 / 40.0


class GenericStages:
    """A trace that forwards everything and draws the generic stages in a rerun recording."""

    def __init__(self, inner: Trace) -> None:
        self.inner = inner
        self.rec = getattr(inner, "rec", None)

    def stage(self, name: str, **data: Any) -> None:
        self.inner.stage(name, **data)
        if self.rec is None or not name.startswith("generic/"):
            return
        import rerun as rr

        if "grid_points" in data:
            self.rec.log(f"generic/{name.split('/')[-1]}/grid_points", rr.Points3D(np.asarray(data["grid_points"])))
        if "directions" in data:
            d = np.asarray(data["directions"])
            o = np.asarray(data["origins"]) if "origins" in data else np.broadcast_to(
                np.asarray(data.get("centre", np.zeros(3))), d.shape)
            step = max(1, d.shape[0] // 400)  # a readable bundle of rays
            self.rec.log(f"generic/{name.split('/')[-1]}/rays", rr.Arrows3D(origins=o[::step], vectors=0.3 * d[::step]))
        if "distances" in data:
            dist = np.asarray(data["distances"])
            self.rec.log(f"generic/{name.split('/')[-1]}/rms_m", rr.Scalars([float(np.sqrt(np.mean(dist**2)))]))
        if "T_ref_grid" in data:
            T = np.asarray(data["T_ref_grid"])
            self.rec.log(f"generic/poses/{data.get('grid', 'grid')}",
                         rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))

    def scalar(self, name: str, value: float, step: int) -> None:
        self.inner.scalar(name, value, step)

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.inner.progress(done, total, message)

    def cancelled(self) -> bool:
        return self.inner.cancelled()


def matches_from_detections(inp: MethodInput, camera: str) -> Any:
    """The dense lattice matches of one camera's detections."""
    from rigcal.calib.generic.dense import dense_matches
    from rigcal.calib.generic.matches import GridMatches, Lattice

    size = inp.sizes[camera]
    step = float(getattr(inp.args, "lattice_step", None) or max(4.0, round(size[0] * LATTICE_FRACTION)))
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
    trace = GenericStages(inp.trace)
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
