"""``rigcal orient CAL``: a calibrated rig reported in the user's world frame (Jain, Kasturi &
Schunck 1995, §10.5 task 7, absolute orientation).

``rigcal orient CAL (--world-points FILE [--view NAME] | --world-view NAME) [--out FILE]
[--tolerance M]`` stores ``extra.world`` (``T_world_rig``, each camera's ``T_world_cam``, the fit)
in CAL (or FILE) and prints each camera's position in the world; the exit status is the verdict's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

#: shown at the end of ``rigcal orient --help``
EXAMPLES = (
    "rigcal orient demo-session/results/calibration.yaml --world-view 3",
    "rigcal orient calibration.yaml --world-points surveyed.csv --view 0 --tolerance 0.0005",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("calibration", metavar="CAL", help="calibration.yaml of the rig")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--world-points", metavar="FILE",
                   help="CSV id,x,y,z: world coordinates (metres) of board corners (the target's ids) measured "
                   "with the board at the pose of --view")
    g.add_argument("--world-view", metavar="NAME", help="the board of this view is the world frame")
    p.add_argument("--view", metavar="NAME", help="the view the world points were measured at (default: the first)")
    p.add_argument("--out", "-o", metavar="FILE", help="calibration.yaml to write (default: CAL itself)")
    p.add_argument("--tolerance", type=float, default=1e-3, metavar="M",
                   help="largest RMS of the world points about the fit, metres (default 0.001)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from rigcal.app.cli import emit
    from rigcal.app.services.orient import OrientOptions, orient_calibration

    r = orient_calibration(OrientOptions(
        calibration=Path(args.calibration), world_points=Path(args.world_points) if args.world_points else None,
        world_view=args.world_view, view=args.view, out=Path(args.out) if args.out else None,
        tolerance_m=args.tolerance))
    w = r.world
    summary = {"ok": r.verdict.passed, "calibration": str(r.out),
               **{k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in w.items()
                  if k != "cameras"},
               "cameras": {c: np.asarray(T).tolist() for c, T in w["cameras"].items()}}
    lines = [f"world frame from {w['source']}"
             + (f": RMS {w['rms_m'] * 1e3:.3f} mm, scale {w['scale']:.5f}" if w["points"] else "")]
    for cam, T in w["cameras"].items():
        x, y, z = np.asarray(T)[:3, 3]
        lines.append(f"  {cam} in the world: ({x:+.4f}, {y:+.4f}, {z:+.4f}) m")
    lines.append(r.verdict.line())
    lines.append(f"wrote {r.out} (extra.world)" + ("" if r.verdict.passed else " (marked verdict: fail)"))
    emit(args, summary, "\n".join(lines))
    return 0 if r.verdict.passed else 1
