"""The verdict's predicted σ against the actual error, over many simulated sessions.

Synthetic chessboard views through a known camera (k1 k2, no k3, no tangential terms;
``rigcal.testing.board_views``), aimed over a share of the image (``spread``: 0.3 its middle
third, 1 all of it), 0.15 px of corner noise. Each session is calibrated (with the test's fixed
k1 k2 k3, or with ``--model auto``), its verdict's refits made (``calib/assess.py``
``uncertainty_reference``), and the worst σ over the image at the working distance
(``combined_sigma``: the calibrated and richer models averaged by their evidence) compared
with the worst actual error against the truth (after the same compensating rotation). Also the
rule this replaced, the larger of the calibrated model's own σ and the five-term refit's at each
pixel. One session's worst error is one draw of an error of few degrees of freedom, so even an
exact σ leaves some ratios outside [0.5, 2].
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rigcal.calib.assess import REFERENCE_KEY, combined_sigma, uncertainty_reference, whole_image_uncertainty
from rigcal.calib.compare import projection_difference
from rigcal.calib.model_selection import select_model
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.testing.board_views import SIZE, TRUTH, board_views

SEEDS = 40
DISTANCE_M = 0.55
STEP_PX = 24.0


def _ratios(path: str, spread: float, seed: int) -> tuple[float, float, str]:
    """(actual / predicted, actual / the former rule's, the model kept) of one session."""
    dets = board_views(TRUTH, n=16, spread=spread, noise_px=0.15, seed=1000 + seed)
    if path == "auto":
        cal = select_model(dets, {"cam0": SIZE}, CalibrationOptions())
    else:
        cal = calibrate_rig(dets, {"cam0": SIZE}, CalibrationOptions(model_options={"distortion": ["k1", "k2", "k3"]}))
    ref = uncertainty_reference(cal, dets)
    if ref is not None:
        cal.extra[REFERENCE_KEY] = ref
    maps = whole_image_uncertainty(cal, "cam0", distance_m=DISTANCE_M, grid_step_px=STEP_PX)
    actual = float(np.nanmax(projection_difference(TRUTH, cal.cameras["cam0"].model, distance_m=DISTANCE_M,
                                                   grid_step_px=STEP_PX).diff_px))
    former = np.fmax(maps[0].sigma_px, maps[-1].sigma_px)  # the own σ against the five terms' (or own alone)
    terms = " ".join(cal.cameras["cam0"].model.options()["distortion"])
    return actual / float(np.nanmax(combined_sigma(maps))), actual / float(np.nanmax(former)), terms


def _summary(r: np.ndarray) -> dict[str, Any]:
    return {"in_0.5_2": f"{np.mean((r >= 0.5) & (r <= 2.0)):.0%}", "below_0.5": f"{np.mean(r < 0.5):.0%}",
            "above_2": f"{np.mean(r > 2.0):.0%}", "median": round(float(np.median(r)), 2),
            "max": round(float(r.max()), 2)}


def run() -> list[dict[str, Any]]:
    rows = []
    for path, spreads in (("k1 k2 k3", (0.5, 0.75, 1.0)), ("auto", (0.3, 0.5, 0.75, 1.0))):
        every, every_former = [], []
        for spread in spreads:
            out = [_ratios(path, spread, s) for s in range(SEEDS // len(spreads))]
            new = np.array([o[0] for o in out])
            old = np.array([o[1] for o in out])
            every += list(new)
            every_former += list(old)
            kept = sorted({o[2] for o in out})
            rows.append({"model": path, "spread": spread, "sessions": len(out), "kept": "; ".join(kept),
                         **_summary(new), "former_rule_in_0.5_2": _summary(old)["in_0.5_2"],
                         "former_rule_median": _summary(old)["median"]})
        rows.append({"model": path, "spread": "all", "sessions": len(every), "kept": "",
                     **_summary(np.array(every)), "former_rule_in_0.5_2": _summary(np.array(every_former))["in_0.5_2"],
                     "former_rule_median": _summary(np.array(every_former))["median"]})
    return rows
