"""``rigcal calibrate --method generic-central | generic-noncentral | generic-auto`` (seed 002).

The detections of the first camera are matched densely to a pixel lattice by local
homographies (``calib/generic/dense.py``), then calibrated by the complete generic procedure;
``generic-auto`` chooses central or non-central by the model selection of §3.3. Every stage
(grid poses, rays, residuals) is also drawn in the rerun recording when the trace is one
(``app/output/recording.py``).
"""

from __future__ import annotations

import math
from typing import Any

from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration
from rigcal.calib.verdict import VerdictCheck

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
    if kind == "auto":
        out.checks.append(model_selection_check(extra["selection"], camera=cam))
    out.solve = {"source": inp.source, "lattice": m.lattice.as_dict()}
    return out


def generic_central(inp: MethodInput) -> Calibration:
    return _run(inp, "central")


def generic_noncentral(inp: MethodInput) -> Calibration:
    return _run(inp, "noncentral")


def generic_auto(inp: MethodInput) -> Calibration:
    return _run(inp, "auto")


SELECTION_ACTION = ("the model-selection criteria disagree: capture more grid poses that cover the image at several "
                    "distances, or calibrate with --method generic-central and --method generic-noncentral and "
                    "compare them on views neither was solved from")


def model_selection_check(selection: dict[str, Any], camera: str | None = None) -> VerdictCheck:
    """Check ``generic_model_selection``: does all the evidence of §3.3 point to the model chosen?

    ``selection`` is :meth:`rigcal.calib.generic.selection.ModelChoice.as_dict` (``model``, ``F``,
    ``rank_gap``, ``cv_central_m``, ``cv_noncentral_m``). Each criterion votes: the nested F test
    non-central when F > F_THRESHOLD, the tensor rank gap non-central when above
    RANK_GAP_THRESHOLD (when computed), the cross-validated residuals non-central when the
    non-central rays predict held-out grid points better. Value: how many criteria point away
    from the choice, limit 0. The choice rule itself is not changed here; a choice made without
    a non-central fit to compare (no pixel seen by three grids) is shown as advisory.
    """
    from rigcal.calib.generic.selection import F_THRESHOLD, RANK_GAP_THRESHOLD

    model = str(selection.get("model", ""))
    F, gap = float(selection.get("F", math.nan)), float(selection.get("rank_gap", math.nan))
    cv_c = float(selection.get("cv_central_m", math.nan))
    cv_n = float(selection.get("cv_noncentral_m", math.nan))
    if "cv_noncentral_m" not in selection:
        return VerdictCheck("generic_model_selection", math.nan, 0.0, "criteria", False,
                            f"{model} kept without a non-central fit to compare (no pixel set supports one)",
                            camera=camera, advisory=True)
    votes: dict[str, bool] = {}  # criterion -> says non-central
    figures = []
    if math.isfinite(F):
        votes["F test"] = F > F_THRESHOLD
        figures.append(f"F = {F:.3g} (non-central above {F_THRESHOLD:g})")
    if math.isfinite(gap):
        votes["rank gap"] = gap > RANK_GAP_THRESHOLD
        figures.append(f"rank gap {gap:.3g} (non-central above {RANK_GAP_THRESHOLD:g})")
    if math.isfinite(cv_c) and math.isfinite(cv_n):
        votes["cross-validation"] = cv_n < cv_c
        figures.append(f"held-out error {1e3 * cv_c:.3g} mm central, {1e3 * cv_n:.3g} mm non-central")
    chose_nc = model == "non-central"
    against = [k for k, v in votes.items() if v != chose_nc]
    passed = bool(votes) and not against
    said = f"; {', '.join(against)} point{'s' if len(against) == 1 else ''} the other way" if against else ""
    detail = f"{model} chosen: {', '.join(figures) or 'no criterion could be computed'}{said} (seed 002 §3.3)"
    return VerdictCheck("generic_model_selection", float(len(against)) if votes else math.nan, 0.0, "criteria",
                        passed, detail, "" if passed else SELECTION_ACTION, camera=camera)
