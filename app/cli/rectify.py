"""``rigcal rectify SESSION``: a stereo session's image pairs rectified (epipolar lines along rows)
and their disparity maps, for use downstream (Jain, Kasturi & Schunck 1995, §10.5 tasks 3–4).

``rigcal rectify SESSION [--calibration CAL] [--out DIR] [--pose N]... [--max-disparity PX]``
writes ``<cam>/<pose>.png`` of both cameras, ``disparity/<pose>.npy`` (float32 px, NaN: no match)
and ``.png``, and ``rectification.yaml`` (R0 R1 P0 P1 Q and the verdict) to DIR (default
``SESSION/results/rectified``); the exit status is the verdict's (the rows of conjugate corners).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rigcal.app.services.rectify import RectifyOptions

#: shown at the end of ``rigcal rectify --help``
EXAMPLES = (
    "rigcal rectify demo-session",
    "rigcal rectify demo-session --pose 0 --pose 3 --out rectified/",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", metavar="SESSION", help="a stereo session folder (with its calibration)")
    p.add_argument("--calibration", "-c", metavar="CAL",
                   help="calibration.yaml of the pair (default: SESSION/results/calibration.yaml)")
    p.add_argument("--out", "-o", metavar="DIR", help="folder to write (default: SESSION/results/rectified)")
    p.add_argument("--pose", type=int, action="append", metavar="N",
                   help="a pose to rectify (repeat; default: every pose with frames of both cameras)")
    p.add_argument("--max-disparity", type=int, metavar="PX",
                   help="disparity search range (default: 1.25 x the largest corner disparity + 16 px)")


def options_from_args(args: argparse.Namespace) -> RectifyOptions:
    from rigcal.app.services.rectify import RectifyOptions

    return RectifyOptions(session=args.session, calibration=Path(args.calibration) if args.calibration else None,
                          out=Path(args.out) if args.out else None,
                          poses=tuple(args.pose) if args.pose else None, max_disparity=args.max_disparity)


def run(args: argparse.Namespace) -> int:
    from rigcal.app.cli import emit
    from rigcal.app.services.rectify import rectify_session

    result = rectify_session(options_from_args(args))
    v = result.verdict
    summary = {"ok": v.passed, "out": str(result.out), "cameras": list(result.cameras), "poses": result.poses,
               "files": {k: [str(p) for p in ps] for k, ps in result.files.items()}, **result.figures,
               "verdict": v.to_dict()}
    c0, c1 = result.cameras
    lines = [f"rectified {len(result.poses)} pose(s) of {c0}, {c1}; disparity searched up to "
             f"{result.figures['max_disparity_px']} px"]
    if "epipolar_row_rms_px" in result.figures:
        f = result.figures
        lines.append(f"  conjugate corners' rows: RMS {f['epipolar_row_rms_px']:.3f} px, worst "
                     f"{f['epipolar_row_max_px']:.3f} px over {f['corners']} corners "
                     f"(detector noise {f['detector_noise_px']:.3f} px)")
    lines.append(v.line())
    lines.append(f"wrote {result.out}/ ({c0}/, {c1}/, disparity/, rectification.yaml)"
                 + ("" if v.passed else " (marked verdict: fail)"))
    emit(args, summary, "\n".join(lines))
    # the files are written either way; the exit status is the verdict's
    return 0 if v.passed else 1
