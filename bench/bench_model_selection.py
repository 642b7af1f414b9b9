"""``--model auto`` against one fixed-model solve on the same detections (20 and 100 views).

``fixed_s`` is :func:`rigcal.calib.rig_from_boards.calibrate_rig` with pinhole-opencv k1 k2 p1 p2
k3 (the former default); ``auto_s`` is :func:`rigcal.calib.model_selection.select_model` on the
same detections (that fit, the five smaller pinhole candidates refitted from it on the same
corners, the derived candidates, the chosen model over every corner); ``time_ratio`` auto over
fixed. Rows for one camera (the simulated rig's cam0, turntable sweep) and for the stereo pair.
Timed side by side in this process, alternately, the least of three runs of each kept, in CPU
time of the process (``time.process_time``: a machine shared with other work leaves it nearly
unchanged, where the wall time doubles).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rigcal.calib.model_selection import select_model
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.testing.synthetic_sweeps import synthetic_sweep


def side_by_side_cpu(fns: dict[str, Callable[[], Any]], repeat: int = 3) -> tuple[dict[str, float], dict[str, Any]]:
    """Each function in turn, ``repeat`` rounds: the least CPU time of each (s) and its last result."""
    best = {k: float("inf") for k in fns}
    out: dict[str, Any] = {}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.process_time()
            out[k] = fn()
            best[k] = min(best[k], time.process_time() - t0)
    return best, out

#: sweep steps (degrees) giving about 20 and 100 views of the simulated turntable sweep
STEPS = {20: 5.0, 100: 1.0}


def run() -> list[dict[str, Any]]:
    rows = []
    fixed = CalibrationOptions(model_options={"distortion": ["k1", "k2", "p1", "p2", "k3"]})
    for step in STEPS.values():
        _, dets, sizes, _ = synthetic_sweep(step_deg=step)
        for cams in (["cam0"], ["cam0", "cam1"]):
            d = {c: dets[c] for c in cams}
            views = sum(len(x.ids) >= 6 for x in d["cam0"].values())
            best, out = side_by_side_cpu({"fixed": lambda d=d, s=sizes: calibrate_rig(d, s, fixed),
                                          "auto": lambda d=d, s=sizes: select_model(d, s)})
            rows.append({"cameras": len(cams), "views": views, "chosen": out["auto"].extra["model_selection"]["chosen"],
                         "fixed_s": best["fixed"], "auto_s": best["auto"], "time_ratio": best["auto"] / best["fixed"]})
    return rows
