"""``rigcal export``: write a calibration in the files other systems read, or convert between them.

``rigcal export CAL --format FORMAT [--camera NAME]... [--out FILE] [--approximate]
[--from FORMAT]``. CAL is detected from its content when ``--from`` is not given; a ROS stereo
pair or OpenCV's intrinsics + extrinsics are given as two files. ``--help`` lists every format
with what it can hold (:data:`HOLDS`).
"""

from __future__ import annotations

import argparse
import textwrap

#: what ``--approximate`` allows without a value (px); equal to ``calib.io.convert.APPROXIMATE_TOLERANCE_PX``,
#: repeated here so that ``--help`` imports no numpy
APPROXIMATE_TOLERANCE_PX = 0.1

#: What each format holds: cameras, camera models (in rigcal's names), and what it keeps of the rig.
HOLDS: dict[str, str] = {
    "rigcal": "every camera and model, the rig, residuals, views (calibration.yaml; exact)",
    "json": "the same content as rigcal, as JSON",
    "opencv": "any number of cameras (OpenCV FileStorage: YAML, or XML when FILE ends in .xml): pinhole "
    "k1..k6 s1..s4 (distCoeffs of 4, 5, 8, 12) or kannala-brandt (cv2.fisheye); a pair gets stereo_calib's "
    "M1 D1 M2 D2 R T E F and the rectification, three or more camera_matrix_i, distortion_coefficients_i, "
    "R_i, T_i (camera 0 into camera i)",
    "ros": "1 or 2 cameras (camera_info YAML, a pair in a folder): pinhole plumb_bob (k1 k2 p1 p2 k3), "
    "rational_polynomial (+ k4 k5 k6), equidistant (kannala-brandt)",
    "kalibr": "any number of cameras (camchain): pinhole radtan (k1 k2 p1 p2) or equidistant (kannala-brandt), "
    "omni radtan (omnidir without skew), ds none (double-sphere), eucm none (eucm); rig poses as T_cn_cnm1",
    "colmap": "any number of cameras (cameras.txt, or binary when FILE ends in .bin): PINHOLE, OPENCV "
    "(k1 k2 p1 p2), FULL_OPENCV (k1..k6), OPENCV_FISHEYE (kannala-brandt, rays in front of the camera "
    "only); intrinsics only, "
    "principal point +0.5 px (COLMAP's pixel origin is the top-left corner)",
    "mrcal": "any number of cameras (one .cameramodel each; several in a folder): LENSMODEL_PINHOLE, "
    "LENSMODEL_OPENCV4/5/8/12 (pinhole k1..k6 s1..s4); rig poses as rt_cam_ref; no fisheye "
    "(CAHVOR, splined and other mrcal models are refused on reading)",
    "orbslam3": "1 or 2 cameras of one type and size (ORB-SLAM3 1.0 settings YAML): PinHole (k1 k2 p1 p2 [k3]) "
    "or KannalaBrandt8 (kannala-brandt); a pair as Stereo.T_c1_c2; ORB-SLAM3's other required keys get its "
    "EuRoC example's values",
    "vins": "1 or 2 cameras of one size (a folder: camodocal <camera>.yaml each and vins_config.yaml with "
    "body_T_cam0/1): PINHOLE (k1 k2 p1 p2), KANNALA_BRANDT (kannala-brandt), MEI (omnidir without skew); "
    "read: the config, or camera files",
    "opencv-omnidir": "1 camera (cv2.omnidir's K, D, xi in FileStorage YAML, or XML when FILE ends in .xml, keys "
    "of OpenCV's omni_calibration sample: camera_matrix, distortion_coefficients, xi): omnidir (skew included); "
    "a pinhole with k1 k2 p1 p2 only as xi = 0",
    "basalt": "any number of cameras (Basalt's calibration JSON, T_imu_cam per camera): ds (double-sphere), "
    "eucm, kb4 (kannala-brandt), pinhole without distortion; IMU keys kept from a file read, else Basalt's defaults",
}
FORMATS_OUT = ("opencv", "ros", "kalibr", "colmap", "mrcal", "orbslam3", "vins", "opencv-omnidir", "basalt", "json",
               "rigcal")
FORMATS_IN = ("rigcal", "json", "opencv", "ros", "kalibr", "colmap", "mrcal", "orbslam3", "vins", "opencv-omnidir",
              "basalt")


def formats_help() -> str:
    """The help text listing every format with what it can hold, one paragraph each."""
    lines = textwrap.wrap("formats, and what each can hold (a camera model a format cannot hold is refused, or "
                          "refitted with --approximate and the largest difference reported in px):", width=96)
    for name in dict.fromkeys(FORMATS_OUT + FORMATS_IN):
        direction = "write, read" if name in FORMATS_OUT and name in FORMATS_IN else (
            "write" if name in FORMATS_OUT else "read")
        lines.append(textwrap.fill(f"{name} ({direction}): {HOLDS[name]}", width=96,
                                   initial_indent="  ", subsequent_indent="      ",
                                   break_on_hyphens=False, break_long_words=False))
    return "\n".join(lines)


#: shown at the end of ``rigcal export --help``, after what each format holds
EXAMPLES = (
    "rigcal export demo-session/results/calibration.yaml --format opencv",
    "rigcal export demo-session/results/calibration.yaml --format ros --out ros/",
    "rigcal export left.yaml right.yaml --format rigcal --out calibration.yaml",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = formats_help()
    p.add_argument("cal", nargs="+", metavar="CAL",
                   help="calibration file(s): calibration.yaml, or a file of another format (two files for a "
                   "ROS stereo pair, or OpenCV intrinsics.yml + extrinsics.yml)")
    p.add_argument("--format", "-f", required=True, choices=FORMATS_OUT, help="format to write")
    p.add_argument("--from", dest="source_format", choices=FORMATS_IN,
                   help="format of CAL (default: detected from its content)")
    p.add_argument("--camera", "-c", action="append", metavar="NAME",
                   help="camera to export (repeat for a pair; default: every camera)")
    p.add_argument("--out", "-o", metavar="FILE",
                   help="file to write (ROS or mrcal, several cameras, and VINS-Fusion: a folder); "
                   "default: beside CAL, named <stem>.<format> with the format's suffix")
    p.add_argument("--approximate", nargs="?", type=float, const=APPROXIMATE_TOLERANCE_PX, default=None,
                   metavar="PX",
                   help="refit a model the target format holds when it cannot hold the camera exactly, and "
                   "report the largest projection difference over the image; the export's verdict fails (exit "
                   f"1, files written) when it exceeds PX (default {APPROXIMATE_TOLERANCE_PX} px, the detector's "
                   "noise)")
    p.add_argument("--image-size", nargs=2, type=int, metavar=("W", "H"),
                   help="image size for OpenCV files that carry none")


def run(args: argparse.Namespace) -> int:
    from rigcal.app.cli import emit
    from rigcal.calib.io.atomic import check_output_file, check_output_folder
    from rigcal.calib.io.formats import default_output, read_any, select_cameras, write_any, writes_folder

    approximate = args.approximate is not None
    if approximate and not args.approximate > 0:
        from rigcal.calib.errors import InputError

        raise InputError(f"--approximate PX: the tolerance must be a positive number of pixels, got {args.approximate}")
    cal, source_format = read_any(args.cal, args.source_format, approximate,
                                  tuple(args.image_size) if args.image_size else None)
    names = select_cameras(cal, args.camera, args.format)
    out = args.out or str(default_output(args.cal[0], args.format, len(names)))
    # a path that cannot take the export is refused before anything is converted or written
    if writes_folder(args.format, len(names)):
        check_output_folder(out)
    else:
        check_output_file(out)
    report = write_any(cal, args.format, out, args.camera, approximate)
    refits = cal.extra.get("refit") if isinstance(cal.extra.get("refit"), dict) else {}
    verdict = export_verdict(report, names, refits, args.approximate)
    summary = {"ok": verdict.passed, "input": list(args.cal), "from": source_format, **report.summary(),
               "verdict": verdict.to_dict()}
    if refits:
        summary["read_refits"] = refits
    lines = [f"read {', '.join(args.cal)} ({source_format}, cameras {', '.join(cal.cameras)})"]
    for h in report.held:
        how = "exact (lossless, 0 px)" if h.refit is None else (
            f"refitted (lossy): largest difference {h.refit.max_px:.4f} px, RMS {h.refit.rms_px:.4f} px "
            f"over {h.refit.pixels} pixels")
        lines.append(f"  {h.camera}: {h.kind.name}, {how}")
    for name, r in refits.items():
        lines.append(f"  {name}: refitted on reading: largest difference {r['max_px']:.4f} px")
    lines.append(f"conversion: {verdict.line()}")
    if cal.verdict is not None:
        summary["calibration_verdict"] = cal.verdict.status
        if not cal.verdict.passed:
            lines.append(f"note: the calibration itself is marked {cal.verdict.line()}")
    lines.append(f"wrote {', '.join(report.written)}" + ("" if verdict.passed else " (marked verdict: fail)"))
    emit(args, summary, "\n".join(lines))
    # the files are written either way; the exit status is the verdict's
    return 0 if verdict.passed else 1


def export_verdict(report, names: list[str], refits: dict, tolerance_px: float | None):  # noqa: ANN201
    """The export's verdict: a ``conversion_loss`` check per camera written (and per camera refitted
    on reading) against ``tolerance_px`` (``--approximate PX``; None: a lossless export, limit
    ``STORED_LOSS_LIMIT_PX``). rigcal's own formats hold every camera as it is (0 px)."""
    from rigcal.calib.io.convert import STORED_LOSS_LIMIT_PX, conversion_loss_check
    from rigcal.calib.verdict import Verdict

    limit = STORED_LOSS_LIMIT_PX if tolerance_px is None else float(tolerance_px)
    checks = report.loss_checks(limit)
    if not report.held:  # rigcal, json: the model itself
        checks = [conversion_loss_check(n, 0.0, limit, report.format, lossy=False) for n in names]
    for name, r in refits.items():
        checks.append(conversion_loss_check(name, float(r["max_px"]), limit, f"the model read from {name}"))
    return Verdict(checks)
