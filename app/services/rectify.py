"""The rectify job behind ``rigcal rectify``: a stereo session's image pairs resampled so that
epipolar lines are image rows (Jain, Kasturi & Schunck 1995, §10.5 task 3), matched along the
rows into disparity maps (task 4), with the check that conjugate corners share a row.

:func:`rectify_session` takes a :class:`RectifyOptions` and returns a :class:`RectifyResult`. The
rectification of the calibration's first two cameras is ``calib/rectify.py``'s (``rectify_any``:
OpenCV's for pinhole and Kannala–Brandt pairs, Bouguet's rotations through the model otherwise);
the disparity is semi-global block matching (``calib/stereo.py`` ``disparity``). Written to
``OUT`` (default ``SESSION/results/rectified``):

    <cam0>/<pose:06d>.png, <cam1>/<pose:06d>.png     rectified 8-bit images
    disparity/<pose:06d>.npy                          float32 disparity u_left − u_right (px), NaN: no match
    disparity/<pose:06d>.png                          the same scaled to 8 bits for viewing (0: no match)
    rectification.yaml                                R0 R1 P0 P1 Q, the cameras, the poses, the verdict

The check ``epipolar_rows``: the RMS over the session's stored corners (less those the calibration
rejected as outliers) of the row difference
v_left − v_right of conjugate corners after rectification, against ``ROW_NOISE_FACTOR`` × √2 σ
with σ the detector's noise per coordinate estimated from the same corners (``calib/noise.py``):
a pair rectified by a correct calibration leaves only the two detections' noise in that difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.app.capture.detections import load_detections, read_image, session_views
from rigcal.app.capture.session import Session
from rigcal.calib.errors import InputError
from rigcal.calib.verdict import Verdict, VerdictCheck

#: the RMS row difference of conjugate corners may reach this many times √2 σ_detector: the noise's
#: RMS over hundreds of corners lies within a few percent of √2 σ, the rest is what the
#: calibration's own uncertainty adds (a rotation error of 1e-4 rad moves rows by fx · 1e-4 ≈ 0.05 px)
ROW_NOISE_FACTOR = 2.0
#: disparity search range when the session stores no corners to measure it from (px)
DEFAULT_MAX_DISPARITY = 128


@dataclass(frozen=True)
class RectifyOptions:
    """``session``: a session folder; ``calibration``: its calibration.yaml (None:
    ``SESSION/results/calibration.yaml``); ``out`` the folder to write (None:
    ``SESSION/results/rectified``); ``poses`` the pose indices to rectify (None: every pose with
    frames of both cameras); ``max_disparity`` the disparity search range in px (None: 1.25 × the
    largest corner disparity + 16, or ``DEFAULT_MAX_DISPARITY`` without stored corners)."""

    session: str
    calibration: Path | None = None
    out: Path | None = None
    poses: tuple[int, ...] | None = None
    max_disparity: int | None = None


@dataclass
class RectifyResult:
    """What was written (``files``: kind -> paths), the figures and the verdict."""

    out: Path
    cameras: tuple[str, str]
    poses: list[int]
    files: dict[str, list[Path]] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    verdict: Verdict = field(default_factory=Verdict)


def _gray8(image: np.ndarray) -> np.ndarray:
    """An image as 8-bit grey (H, W), as the matcher takes it."""
    im = image[..., :3].mean(axis=2) if image.ndim == 3 else image
    if image.dtype == np.uint8:
        return np.asarray(np.rint(im), dtype=np.uint8)
    top = float(np.max(im)) if im.size else 0.0
    if top > 255.0:  # 16-bit or float frames: their full range onto 8 bits
        im = im * (255.0 / top)
    return np.asarray(np.clip(np.rint(im), 0, 255), dtype=np.uint8)


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError("the rectified image could not be encoded as PNG")
    return buf.tobytes()


def _npy(array: np.ndarray) -> bytes:
    import io

    b = io.BytesIO()
    np.save(b, array, allow_pickle=False)
    return b.getvalue()


def rectify_session(options: RectifyOptions) -> RectifyResult:
    """Rectify the session's pairs, compute their disparity, write them; see the module."""
    import yaml

    from rigcal.calib.geometry import invert_T
    from rigcal.calib.io.atomic import atomic_write_bytes, check_output_folder
    from rigcal.calib.io.calibration_yaml import read_calibration
    from rigcal.calib.noise import detector_noise
    from rigcal.calib.rectify import rectification_maps, rectify_any, rectify_image, rectify_points
    from rigcal.calib.stereo import conjugate_pairs, corner_disparity_check, disparity

    root = Path(options.session)
    if not (root / "session.yaml").is_file():
        raise InputError(f"{root}: not a session (no session.yaml); give the folder rigcal capture or demo wrote")
    session = Session.open(root)
    cal_path = Path(options.calibration) if options.calibration else session.results_dir / "calibration.yaml"
    if not cal_path.is_file():
        raise InputError(f"{cal_path}: no calibration; calibrate the session first (rigcal calibrate {root} "
                         "--method stereo)")
    cal = read_calibration(cal_path)
    if len(cal.cameras) < 2:
        raise InputError(f"{cal_path}: rectifying needs a stereo calibration; it has one camera "
                         f"({', '.join(cal.cameras)}): calibrate with --method stereo or bundle on a stereo session")
    c0, c1 = list(cal.cameras)[:2]
    m0, m1 = cal.cameras[c0].model, cal.cameras[c1].model
    T_c1_c0 = invert_T(cal.cameras[c1].T_rig_cam) @ cal.cameras[c0].T_rig_cam
    r = rectify_any(m0, m1, T_c1_c0)
    out = Path(options.out) if options.out else session.results_dir / "rectified"
    check_output_folder(out)

    files = session_views(session).files
    both = sorted(int(v) for v in set(files.get(c0, {})) & set(files.get(c1, {})))
    if options.poses is not None:
        missing = [p for p in options.poses if p not in both]
        if missing:
            raise InputError(f"--pose {missing[0]}: no frames of both {c0} and {c1} in {root}; "
                             f"poses with both: {', '.join(map(str, both)) or 'none'}")
        both = [p for p in both if p in options.poses]
    if not both:
        raise InputError(f"{root}: no pose has frames of both {c0} and {c1}")

    # the stored corners: the epipolar check and the disparity range
    dets = {c0: {}, c1: {}}
    for p in both:
        d = load_detections(session, p)
        if d and c0 in d and c1 in d:
            dets[c0][p], dets[c1][p] = d[c0], d[c1]
    # corners the calibration rejected as outliers (a detector's mistake) are left out of the check
    rejected = {(str(o.view), o.camera, int(o.corner_id)) for o in cal.outliers}
    rect_corners = {}
    for pr in conjugate_pairs(dets[c0], dets[c1]):
        keep = np.array([(str(pr.view), c0, int(i)) not in rejected and (str(pr.view), c1, int(i)) not in rejected
                         for i in pr.ids], dtype=bool)
        if np.any(keep):
            rect_corners[pr.view] = (rectify_points(m0, r.R0, r.P0, pr.q0[keep]),
                                     rectify_points(m1, r.R1, r.P1, pr.q1[keep]))
    if options.max_disparity is not None:
        if options.max_disparity <= 0:
            raise InputError(f"--max-disparity must be a positive number of pixels, got {options.max_disparity}")
        max_d = int(options.max_disparity)
    elif rect_corners:
        max_d = int(max(16.0, 1.25 * max(float(np.max(u0[:, 0] - u1[:, 0])) for u0, u1 in rect_corners.values())
                        + 16))
    else:
        max_d = DEFAULT_MAX_DISPARITY

    maps = (rectification_maps(m0, r.R0, r.P0), rectification_maps(m1, r.R1, r.P1))
    for sub in (c0, c1, "disparity"):
        try:
            (out / sub).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"--out {out}: cannot create {out / sub} ({e.strerror or e})") from None
    result = RectifyResult(out, (c0, c1), both, files={c0: [], c1: [], "disparity": [], "disparity_png": []})
    sgbm: dict[str, dict[str, float]] = {}
    for p in both:
        rect = []
        for cam, mp in zip((c0, c1), maps):
            im = rectify_image(_gray8(read_image(files[cam][str(p)])), mp)
            path = atomic_write_bytes(out / cam / f"{p:06d}.png", _png(im))
            result.files[cam].append(path)
            rect.append(im)
        disp = disparity(rect[0], rect[1], max_disparity=max_d).astype(np.float32)
        result.files["disparity"].append(atomic_write_bytes(out / "disparity" / f"{p:06d}.npy", _npy(disp)))
        shown = np.nan_to_num(disp, nan=0.0)
        view = (255.0 * shown / max(float(shown.max()), 1.0)).astype(np.uint8)
        result.files["disparity_png"].append(atomic_write_bytes(out / "disparity" / f"{p:06d}.png", _png(view)))
        if p in rect_corners:
            med, valid = corner_disparity_check(disp.astype(np.float64), *rect_corners[p])
            sgbm[str(p)] = {"corner_disparity_median_px": med, "corner_valid_fraction": valid}

    checks = []
    if rect_corners:
        rows = np.concatenate([u0[:, 1] - u1[:, 1] for u0, u1 in rect_corners.values()])
        rms = float(np.sqrt(np.mean(rows**2)))
        noise = float(np.sqrt(0.5 * (detector_noise(dets[c0]).sigma_px ** 2 + detector_noise(dets[c1]).sigma_px ** 2)))
        limit = ROW_NOISE_FACTOR * np.sqrt(2.0) * noise
        passed = bool(np.isfinite(limit) and rms <= limit)
        detail = (f"rows of {rows.size} conjugate corners differ by {rms:.3g} px RMS (mean "
                  f"{float(rows.mean()):+.3g} px, worst {float(np.max(np.abs(rows))):.3g} px) against √2 × "
                  f"{noise:.3g} px of detector noise")
        checks.append(VerdictCheck("epipolar_rows", rms, float(limit), "px", passed, detail,
                                   "" if passed else "calibrate the pair again (--method stereo): its relative "
                                   "orientation does not put conjugate points on one row"))
        result.figures.update(epipolar_row_rms_px=rms, epipolar_row_mean_px=float(rows.mean()),
                              epipolar_row_max_px=float(np.max(np.abs(rows))), detector_noise_px=noise,
                              corners=int(rows.size))
    else:
        checks.append(VerdictCheck(
            "epipolar_rows", float("nan"), float("nan"), "px", False,
            "the session stores no corners seen by both cameras, so the rows cannot be checked",
            "capture with the target in view of both cameras (rigcal capture stores its corners)"))
    result.verdict = Verdict(checks)
    result.figures.update(max_disparity_px=max_d, sgbm=sgbm, baseline_m=float(np.linalg.norm(T_c1_c0[:3, 3])))
    doc = {
        "calibration": str(cal_path), "cameras": [c0, c1], "image_size": list(m0.image_size),
        "R0": r.R0.tolist(), "R1": r.R1.tolist(), "P0": r.P0.tolist(), "P1": r.P1.tolist(), "Q": r.Q.tolist(),
        "poses": both, "max_disparity_px": max_d, "verdict": result.verdict.to_dict(),
        "figures": {k: v for k, v in result.figures.items() if k != "sgbm"},
    }
    result.files["rectification"] = [atomic_write_bytes(out / "rectification.yaml",
                                                        yaml.safe_dump(doc, sort_keys=False).encode())]
    return result
