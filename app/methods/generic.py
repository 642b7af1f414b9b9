"""``rigcal calibrate --method generic-central | generic-noncentral | generic-auto`` (seed 002).

The detections of each camera are matched densely to a pixel lattice by local homographies
(``calib/generic/dense.py``), then calibrated by the complete generic procedure. A session of
several cameras is calibrated as one camera whose image holds every camera's side by side
(:class:`RigImage`; seed 002 §5, Table 5: a rig as one non-central camera);
``generic-auto`` chooses central or non-central by the model selection of §3.3. Every stage
(grid poses, rays, residuals) is also drawn in the rerun recording when the trace is one
(``app/output/recording.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration
from rigcal.calib.verdict import VerdictCheck

#: lattice spacing: this fraction of the image width, at least 4 px
LATTICE_FRACTION = 1.0 / 40.0


def matches_from_detections(inp: MethodInput, camera: str) -> Any:
    """The dense lattice matches of one camera's detections."""
    from rigcal.calib.generic.matches import GridMatches, Lattice

    size = inp.sizes[camera]
    lattice = Lattice.covering(size, _lattice_step(inp, size))
    return GridMatches(size, lattice, _camera_grids(inp, camera, lattice, 0.0))


def _lattice_step(inp: MethodInput, size: tuple[int, int]) -> float:
    return float(inp.options.lattice_step or max(4.0, round(size[0] * LATTICE_FRACTION)))


def _camera_grids(inp: MethodInput, camera: str, lattice: Any, u_offset: float) -> list[Any]:
    """The dense matches of every view of ``camera``, its pixels moved ``u_offset`` px along u."""
    from rigcal.calib.generic.dense import dense_matches

    grids = []
    for view, det in sorted(inp.detections[camera].items()):
        if det is None or len(det.ids) < 4:
            continue
        q = np.asarray(det.q, float).reshape(-1, 2) + np.array([u_offset, 0.0])
        g = dense_matches(str(view), q, det.p_board, lattice)
        if g.pixel.size >= 10:
            grids.append(g)
    return grids


@dataclass(frozen=True)
class RigImage:
    """The cameras of a rig side by side in one virtual image (seed 002 §5, Table 5: a rig
    calibrated as one non-central camera): camera k's pixel (u, v) is the virtual image's pixel
    (u + ``offsets_px[k]``, v). ``size`` (width, height) of the virtual image; a gap of at least
    one lattice step separates the cameras, so that no lattice cell spans two of them."""

    cameras: tuple[str, ...]
    offsets_px: tuple[float, ...]
    sizes: tuple[tuple[int, int], ...]
    size: tuple[int, int]

    @classmethod
    def side_by_side(cls, cameras: list[str], sizes: dict[str, tuple[int, int]], step: float) -> RigImage:
        offsets, u = [], 0.0
        for c in cameras:
            offsets.append(u)
            # the next camera starts on a lattice node, a whole step or more after this one
            u = step * np.ceil((u + sizes[c][0]) / step + 1.0)
        width = int(round(offsets[-1])) + int(sizes[cameras[-1]][0])
        height = max(int(sizes[c][1]) for c in cameras)
        return cls(tuple(cameras), tuple(offsets), tuple(tuple(sizes[c]) for c in cameras), (width, height))

    def as_dict(self) -> dict[str, Any]:
        return {c: {"u_offset_px": float(o), "image_size": list(s)}
                for c, o, s in zip(self.cameras, self.offsets_px, self.sizes)}


def rig_matches(inp: MethodInput) -> tuple[Any, RigImage]:
    """The dense matches of every camera of ``inp`` on one lattice over the virtual rig image.

    A view's grid is one grid of the virtual camera: its matches in every camera that saw it
    (the rig and the grid are rigid at each view, which is what makes the rig one camera)."""
    from rigcal.calib.generic.matches import GridMatches, GridView, Lattice

    cams = sorted(c for c in inp.detections if inp.detections[c])
    first = inp.sizes[cams[0]]
    step = _lattice_step(inp, first)
    rig = RigImage.side_by_side(cams, inp.sizes, step)
    lattice = Lattice.covering(rig.size, step)
    per_view: dict[str, list[Any]] = {}
    for cam, off in zip(rig.cameras, rig.offsets_px):
        for g in _camera_grids(inp, cam, lattice, off):
            per_view.setdefault(g.name, []).append(g)
    grids = [GridView(v, np.concatenate([g.pixel for g in gs]), np.concatenate([g.points for g in gs]))
             for v, gs in sorted(per_view.items())]
    return GridMatches(rig.size, lattice, grids), rig


def _cameras(inp: MethodInput) -> list[str]:
    from rigcal.calib.errors import DetectionError

    cams = sorted(c for c in inp.detections if inp.detections[c])
    if not cams:
        raise DetectionError("no camera has detections; generic calibration needs images of the target")
    return cams


def _run(inp: MethodInput, kind: str) -> Calibration:
    from rigcal.calib.generic.calibrate import calibrate_auto, calibrate_central, calibrate_noncentral
    from rigcal.calib.generic.result import to_calibration

    cams = _cameras(inp)
    extra: dict[str, Any] = {}
    if len(cams) == 1:
        cam = cams[0]
        m = matches_from_detections(inp, cam)
    else:  # every camera of the rig as one camera (Table 5)
        cam = "rig"
        m, rig = rig_matches(inp)
        extra["rig_cameras"] = rig.as_dict()
    trace = inp.trace  # a recording draws the generic/ stages in 3-D (app/output/recording.py)
    if kind == "central":
        cal = calibrate_central(m, trace=trace)
    elif kind == "noncentral":
        cal = calibrate_noncentral(m, trace=trace)
    else:
        auto = calibrate_auto(m, trace=trace)
        cal = auto.chosen
        extra["selection"] = auto.choice.as_dict()
    out = to_calibration(cal, m, camera=cam, extra=extra)
    out.checks.append(posed_grids_check(cal, camera=cam))
    if kind == "auto":
        out.checks.append(model_selection_check(extra["selection"], camera=cam))
    out.solve = {"source": inp.source, "lattice": m.lattice.as_dict()}
    return out


POSED_ACTION = ("capture grid poses that overlap the posed ones over more of the image (each new grid must share "
                "calibrated pixels with those before it, seed 002 §2.2), or leave the named views out")


def posed_grids_check(cal: Any, camera: str | None = None) -> VerdictCheck:
    """Check ``generic_posed_grids``: every grid image given was posed and used (value: how many
    were left out, limit 0). A grid left unposed shares too few calibrated pixels with the others;
    its pixels have no rays, so the calibration covers less of the image than the images do."""
    left = list(cal.unposed)
    n = len(left) + cal.n_images
    detail = (f"{cal.n_images} of {n} grid images posed"
              + (f"; left out: {', '.join(left)}" if left else ""))
    return VerdictCheck("generic_posed_grids", float(len(left)), 0.0, "grids", not left, detail,
                        "" if not left else POSED_ACTION, camera=camera)


def generic_central(inp: MethodInput) -> Calibration:
    return _run(inp, "central")


def generic_noncentral(inp: MethodInput) -> Calibration:
    return _run(inp, "noncentral")


def generic_auto(inp: MethodInput) -> Calibration:
    return _run(inp, "auto")


SELECTION_ACTION = ("the model-selection criteria disagree (the camera is measurably non-central, yet its "
                    "non-central rays predict held-out points worse, or the reverse): capture more grid poses, so "
                    "that every pixel is seen by more grids, at several distances; or calibrate with --method "
                    "generic-central and --method generic-noncentral and validate both on a turntable sweep "
                    "(rigcal validate)")


def model_selection_check(selection: dict[str, Any], camera: str | None = None) -> VerdictCheck:
    """Check ``generic_model_selection``: does the evidence of §3.3 point to the model chosen?

    ``selection`` is :meth:`rigcal.calib.generic.selection.ModelChoice.as_dict` (``model``, ``F``,
    ``rank_gap``, ``cv_central_m``, ``cv_noncentral_m``). The criteria that vote are those of the
    decision rule (:data:`rigcal.calib.generic.selection.RULE`, :func:`~rigcal.calib.generic.selection.votes`):
    the nested F test and the cross-validated residuals; the rank gap is shown beside them. Value:
    how many votes point away from the choice, limit 0 — a camera measurably non-central (F) whose
    non-central rays predict worse is kept central and fails here, with the figures. A choice made
    without a non-central fit to compare (no pixel seen by three grids) is shown as advisory.
    """
    from rigcal.calib.generic.selection import F_THRESHOLD, votes

    model = str(selection.get("model", ""))
    F, gap = float(selection.get("F", math.nan)), float(selection.get("rank_gap", math.nan))
    cv_c = float(selection.get("cv_central_m", math.nan))
    cv_n = float(selection.get("cv_noncentral_m", math.nan))
    if "cv_noncentral_m" not in selection:
        return VerdictCheck("generic_model_selection", math.nan, 0.0, "criteria", False,
                            f"{model} kept without a non-central fit to compare (no pixel set supports one)",
                            camera=camera, advisory=True)
    v = votes(F, cv_c, cv_n)
    figures = []
    if math.isfinite(F):
        figures.append(f"F = {F:.3g} (non-central above {F_THRESHOLD:g})")
    if math.isfinite(cv_c) and math.isfinite(cv_n):
        figures.append(f"held-out error {1e3 * cv_c:.3g} mm central, {1e3 * cv_n:.3g} mm non-central")
    if math.isfinite(gap):
        figures.append(f"rank gap {gap:.3g} (shown, no vote)")
    chose_nc = model == "non-central"
    against = [k for k, says_nc in v.items() if says_nc != chose_nc]
    passed = bool(v) and not against
    said = f"; {', '.join(against)} point{'s' if len(against) == 1 else ''} the other way" if against else ""
    detail = f"{model} chosen: {', '.join(figures) or 'no criterion could be computed'}{said} (seed 002 §3.3)"
    return VerdictCheck("generic_model_selection", float(len(against)) if v else math.nan, 0.0, "criteria",
                        passed, detail, "" if passed else SELECTION_ACTION, camera=camera)
