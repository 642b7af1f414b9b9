"""The ``wide-fisheye`` demo: a 220° full-frame fisheye before a chessboard, frames rendered to an
image folder with one frame of another camera among them, calibrated as ``rigcal calibrate
FOLDER --model fisheye --fix k4`` would, and compared with the truth.

The lens is a three-term Kannala–Brandt (k4 = 0): a four-term one's k3 and k4 correlate beyond
0.99 on any such data and the verdict refuses the fit (drop k4), so the demo holds k4 at zero.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from rigcal.app.demos.scenarios import DemoRequest
from rigcal.calib.errors import InputError
from rigcal.calib.io.atomic import atomic_write_text

FOV_DEG = 220.0
VIEWS = 12
SIZE = (480, 480)
#: what the printout says of a result that carries no verdict (none is ever vouched for)
NO_VERDICT = "NOT TRUSTWORTHY: no verdict was made of this calibration"


def run_wide_demo(req: DemoRequest) -> dict[str, Any]:
    """Render, calibrate, compare; the result dict ``rigcal demo`` prints (``ok`` when the verdict
    passed, the foreign frame was left out and every parameter lies within 4 σ of the truth)."""
    from rigcal.app.methods.options import BoardOptions
    from rigcal.app.services.calibrate import CalibrateOptions, calibrate_session
    from rigcal.drivers.sim.wide_lens import WIDE_TARGET, write_wide_frames

    out = Path(req.out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not empty; choose another --out or remove it")
    frames = out / "frames"
    truth = write_wide_frames(frames, "kannala-brandt", req.poses or VIEWS, rim="diagonal", fov_deg=FOV_DEG,
                              shape={"k4": 0.0}, foreign_view=True, seed=req.seed, image_size=SIZE)
    lens = truth.models["cam0"]
    atomic_write_text(out / "truth.yaml", yaml.safe_dump({
        "cameras": {"cam0": {"model": lens.name, "image_size": list(lens.image_size), "params": lens.params_dict()}},
        "fov_deg": FOV_DEG, "foreign_frame": "view99.png", "seed": req.seed,
    }, sort_keys=False))
    results = out / "results"
    res = calibrate_session(CalibrateOptions(
        input=str(frames), target=WIDE_TARGET, method_options=BoardOptions(model="fisheye", fix=("k4",)),
        out=results / "calibration.yaml", recording=results / "calibration.rrd"))
    s = res.summary
    cam = s["cameras"]["cam0"]
    z = {n: (v - lens.param(n)) / cam["sigma"][n] for n, v in cam["params"].items() if n != "k4"}
    skipped = [v["view"] for v in s.get("skipped_views", [])]
    validation = {"max_abs_z": max(abs(v) for v in z.values()), "z": z, "foreign_frame_left_out": skipped == ["99"]}
    validation["pass"] = bool(validation["max_abs_z"] < 4.0 and validation["foreign_frame_left_out"])
    return {
        "ok": bool(s["ok"] and validation["pass"]), "session": str(out), "calibration": str(res.files["calibration"]),
        "recording": str(res.files.get("recording")), "truth": str(out / "truth.yaml"), "rms_px": s["rms_px"],
        "views": s["views"], "points": s["points"], "skipped_views": s.get("skipped_views", []),
        "verdict": s.get("verdict"), "validation": validation,
        "demo_lines": [f"calibration: {(s.get('verdict') or {}).get('line') or NO_VERDICT}"],
    }
