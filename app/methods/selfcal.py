"""``rigcal calibrate --method selfcal``: stereo self-calibration from rigid motions (seed 001).

The rig is calibrated from left-right matches at several positions, without the target's
geometry. Matches come from

- the target's corner ids used only as 2-D tracks (the paper's "calibrated data" case): a
  session whose ``session.yaml`` carries a ``scene`` of several faces (each its own target and id
  offset, as the ``selfcal-*`` demos write) is detected face by face; a single board is planar,
  which a projective reconstruction cannot use, and is refused;
- or natural features: ``--features orb|sift`` matched left↔right at every position and chained
  across positions into tracks, or ``--features klt`` (Shi–Tomasi corners followed by Lucas–Kanade
  left→right and from position to position, ``klt_tracks.py``).

Options (:class:`~rigcal.app.methods.options.SelfcalMethodOptions`): ``--camera-model p3|p4|p5``,
``--known-length ID_A,ID_B,METRES`` or ``--known-baseline METRES`` for the scale; the chain:
``--chain paper`` (the paper's method exactly: consecutive motions, eq. 20 as written, the linear K
of eq. 22, no bundle) or ``--chain full`` (the default), and each named stage on or off over it:
``--[no-]reweight``, ``--[no-]affine-bundle``, ``--[no-]projective-bundle``, ``--[no-]all-pairs``,
``--[no-]bundle`` (``--no-bundle``: no bundle of any kind). ``extra["chain"]`` records the chain and
the stages that ran; ``extra["linear"]`` is K before the rig's bundle (after the other stages).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from rigcal.app.methods.klt_tracks import klt_tracks
from rigcal.app.methods.registry import MethodInput
from rigcal.calib.calibration import Calibration, CameraResult, Residuals, ViewResult
from rigcal.calib.detect import as_gray
from rigcal.calib.errors import DegenerateInputError, InputError
from rigcal.calib.geometry import invert_T
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.selfcal import SelfCalibration, SelfCalOptions, StereoView, self_calibrate
from rigcal.calib.selfcal.bundle import INTRINSIC_NAMES
from rigcal.calib.selfcal.infinity import SAME_PENCIL_COS
from rigcal.calib.selfcal.motions import MIN_ROTATION_RAD
from rigcal.calib.selfcal.pipeline import ADDITIONS
from rigcal.calib.verdict import VerdictCheck

#: Fewest KLT tracks carried from one position to the next below which the motions are too large.
MIN_KLT_CARRIED = 50
#: rotation axes closer than this (degrees) count as one direction: the angle of the pencils'
#: comparison (``calib/selfcal/infinity.py`` SAME_PENCIL_COS = 0.98), below the spread of the
#: noisy axes of one motion family
SAME_AXIS_DEG = float(np.degrees(np.arccos(SAME_PENCIL_COS)))
#: motions turning less than this carry no axis (``calib/selfcal/motions.py``)
MIN_ROTATION_DEG = float(np.degrees(MIN_ROTATION_RAD))
MOTIONS_ACTION = "move the rig about a different axis (at least 20° away from the others) and calibrate again"


def motion_axes_check(T_left_world: np.ndarray, pairs: list[tuple[int, int]]) -> VerdictCheck:
    """Check ``selfcal_motions``: do the motions used turn about at least two axis directions?

    Seed 001: the plane at infinity follows from one general motion (Corollary 1.1) or from
    n ≥ 2 planar motions with distinct motion planes (Corollary 1.2, eq. 20); K then follows from
    the infinite homographies G∞ = K R K⁻¹ (eqs. 22, 25) by R Rᵀ = I, and rotations about one axis
    direction n leave ω = K⁻ᵀK⁻¹ free along (K⁻ᵀn)(K⁻ᵀn)ᵀ: only the camera model's zero skew or
    unit aspect then fixes K, which no data checks. Two directions are needed (Table II: six planar
    motions in six distinct planes). Value: the largest angle (degrees) between the rotation axes
    of the motions ``pairs`` (i, j) of positions ``T_left_world`` (P, 4, 4; world = the left
    camera at position 0), in the world frame; passes when at least :data:`SAME_AXIS_DEG`.
    """
    axes = []
    for i, j in pairs:
        D = invert_T(T_left_world[j]) @ T_left_world[i]  # the rig's motion i → j in the world frame
        rv = Rotation.from_matrix(D[:3, :3]).as_rotvec()
        if np.degrees(np.linalg.norm(rv)) > MIN_ROTATION_DEG:
            axes.append(rv / np.linalg.norm(rv))
    if len(axes) < 2:
        return VerdictCheck("selfcal_motions", float("nan"), SAME_AXIS_DEG, "deg", False,
                            f"{len(axes)} of the {len(pairs)} motions used rotates: no second axis direction",
                            MOTIONS_ACTION)
    A = np.array(axes)
    spread = float(np.degrees(np.arccos(np.clip(np.abs(A @ A.T).min(), 0.0, 1.0))))
    passed = spread >= SAME_AXIS_DEG
    detail = (f"the rotation axes of the {len(axes)} rotating motions span {spread:.1f}° "
              f"({'at least' if passed else 'less than'} {SAME_AXIS_DEG:.1f}°: "
              f"{'two axis directions' if passed else 'one axis direction'}, Horaud, Csurka & Demirdjian 2000 "
              "Corollary 1.2 and eq. 22)")
    return VerdictCheck("selfcal_motions", spread, SAME_AXIS_DEG, "deg", passed, detail,
                        "" if passed else MOTIONS_ACTION)


def _scene_faces(session: Path | None) -> list[dict[str, Any]] | None:
    if session is None:
        return None
    from rigcal.app.capture.session import Session

    scene = Session.open(session).meta.get("scene")
    if not isinstance(scene, dict) or not scene.get("faces"):
        return None
    return list(scene["faces"])


def _stereo_images(inp: MethodInput) -> tuple[Any, list[str]]:
    """The input's image files and its first two cameras; InputError unless it is a stereo session."""
    if inp.session is None or inp.images is None:
        raise InputError("--method selfcal needs a stereo session as INPUT (frames of two cameras)")
    cams = list(inp.images.files)
    if len(cams) < 2:
        raise InputError(f"self-calibration needs a stereo session (two cameras), found {cams}")
    return inp.images, cams


def corner_tracks(inp: MethodInput) -> tuple[list[str], list[StereoView]]:
    """Stereo views (track ids = face id offset + corner id) of every pose, in pose order."""
    from rigcal.app.capture.detections import read_image, run_detection
    from rigcal.calib.targets import Target

    faces = _scene_faces(inp.session)
    if faces is None:
        kind = inp.target.to_dict().get("type") if inp.target is not None else None
        raise DegenerateInputError(
            f"the input shows a single planar {kind or 'target'}, and self-calibration needs a non-planar "
            "scene (a projective reconstruction of a plane cannot be upgraded): capture a scene of several "
            "planes, such as three ChArUco faces at right angles (rigcal demo --scenario selfcal-general), "
            "or use --features orb|sift on a textured scene"
        )
    views, cams = _stereo_images(inp)
    targets = [(Target.from_dict(f["target"], source="session.yaml scene"), int(f.get("id_offset", 0))) for f in faces]
    names = sorted(set(views.files[cams[0]]) & set(views.files[cams[1]]), key=lambda s: (len(s), s))
    out = []
    for k, name in enumerate(names):
        per_cam = []
        for cam in cams[:2]:
            image = read_image(views.files[cam][name])
            ids, q = [], []
            for target, offset in targets:
                d = run_detection(target, image)
                if len(d):
                    ids.append(np.asarray(d.ids, np.int64) + offset)
                    q.append(np.asarray(d.q, float))
            per_cam.append((np.concatenate(ids) if ids else np.zeros(0, np.int64),
                            np.concatenate(q) if q else np.zeros((0, 2))))
            inp.trace.progress(2 * k + len(per_cam), 2 * len(names), f"detecting the scene in {cam} {name}")
        (il, ql), (ir, qr) = per_cam
        common, a, b = np.intersect1d(il, ir, return_indices=True)
        out.append(StereoView(common, ql[a], qr[b]))
    return names, out


def feature_tracks(inp: MethodInput, kind: str) -> tuple[list[str], list[StereoView]]:
    """Natural-feature stereo views: ``kind`` (orb | sift) keypoints matched left↔right at each
    pose (ratio test, mutual best), then chained between consecutive poses through the left images;
    or (klt) Lucas–Kanade tracks (:func:`klt_tracks.klt_tracks`)."""
    import cv2

    from rigcal.app.capture.detections import read_image

    views, cams = _stereo_images(inp)
    names = sorted(set(views.files[cams[0]]) & set(views.files[cams[1]]), key=lambda s: (len(s), s))
    if kind == "klt":
        grey_views = [[as_gray(read_image(views.files[c][n])) for n in names] for c in cams[:2]]
        out = [StereoView(*t) for t in klt_tracks(grey_views[0], grey_views[1])]
        for k in range(len(out) - 1):
            carried = np.intersect1d(out[k].ids, out[k + 1].ids).size
            if carried < MIN_KLT_CARRIED:
                raise DegenerateInputError(
                    f"KLT followed only {carried} points from {names[k]} to {names[k + 1]} (at least "
                    f"{MIN_KLT_CARRIED} are needed): Lucas-Kanade follows small image motions only; capture "
                    "positions closer together, or use --features sift for large motions"
                )
        return names, out
    det = cv2.ORB_create(4000) if kind == "orb" else cv2.SIFT_create(4000)
    norm = cv2.NORM_HAMMING if kind == "orb" else cv2.NORM_L2
    matcher = cv2.BFMatcher(norm)

    def match(da: np.ndarray, db: np.ndarray) -> list[tuple[int, int]]:
        out = []
        for pair in matcher.knnMatch(da, db, k=2):
            if len(pair) == 2 and pair[0].distance < 0.75 * pair[1].distance:
                out.append((pair[0].queryIdx, pair[0].trainIdx))
        return out

    def mutual(da: np.ndarray, db: np.ndarray) -> list[tuple[int, int]]:
        """Matches that are each other's best both ways (and pass the ratio test both ways)."""
        back = dict(match(db, da))  # index in b -> index in a
        return [(a, b) for a, b in match(da, db) if back.get(b) == a]

    positions = []
    for name in names:
        kl, dl = det.detectAndCompute(read_image(views.files[cams[0]][name]), None)
        kr, dr = det.detectAndCompute(read_image(views.files[cams[1]][name]), None)
        if dl is None or dr is None:
            positions.append((np.zeros((0, 2)), np.zeros((0, 2)), None))
            continue
        pairs = mutual(dl, dr)
        ql = np.array([kl[a].pt for a, _ in pairs]).reshape(-1, 2)
        qr = np.array([kr[b].pt for _, b in pairs]).reshape(-1, 2)
        positions.append((ql, qr, dl[[a for a, _ in pairs]] if pairs else None))
    next_id = 0
    out = []
    prev_ids: np.ndarray | None = None
    for k, (ql, qr, d) in enumerate(positions):
        ids = np.full(ql.shape[0], -1, np.int64)
        if k > 0 and prev_ids is not None and d is not None and positions[k - 1][2] is not None:
            for a, b in mutual(d, positions[k - 1][2]):
                ids[a] = prev_ids[b]
        fresh = ids < 0
        ids[fresh] = np.arange(next_id, next_id + int(fresh.sum()))
        next_id += int(fresh.sum())
        _, first = np.unique(ids, return_index=True)
        out.append(StereoView(ids[first], ql[first], qr[first]))
        prev_ids = ids
    return names, out


def to_calibration(r: SelfCalibration, names: list[str], sizes: tuple[tuple[int, int], tuple[int, int]],
                   cams: tuple[str, str] = ("cam0", "cam1")) -> Calibration:
    """The rigcal Calibration of a self-calibrated rig (pinhole cameras without distortion; the P5
    skew, the plane at infinity, H_PE, F and the motions are kept in ``extra``)."""
    model = r.camera_model
    cameras = {}
    for cam, K, size, T, rms, key in (
        (cams[0], r.K_left, sizes[0], np.eye(4), r.rms_left_px, "sigma_left"),
        (cams[1], r.K_right, sizes[1], invert_T(r.T_right_left), r.rms_right_px, "sigma_right"),
    ):
        m = PinholeOpenCV.from_values(tuple(size), {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
                                      distortion=())
        sigma: dict[str, float] = {}
        if r.bundle is not None:
            s = getattr(r.bundle, key)
            sigma = {n: v for n, v in s.items() if n != "skew"}
            if "f" in sigma:
                sigma = {"fx": sigma["f"], "fy": sigma.pop("f"), **sigma}
        cameras[cam] = CameraResult(m, T, sigma, rms)
    views = [ViewResult(n, r.T_left_world[k]) for k, n in enumerate(names)]
    rms = float(np.sqrt((r.rms_left_px**2 + r.rms_right_px**2) / 2))
    extra = {
        "camera_model": model,
        "intrinsic_names": list(INTRINSIC_NAMES[model]),
        "skew_px": {cams[0]: float(r.K_left[0, 1]), cams[1]: float(r.K_right[0, 1])},
        "chain": chain_record(r),
        "linear": {cams[0]: r.linear.K_left, cams[1]: r.linear.K_right},
        "F": r.F,
        "plane_at_infinity": r.plane_at_infinity,
        "H_PE": r.H_PE,
        "motions": [{"from": int(i), "to": int(j), "type": m.type.value, "theta_deg": float(np.degrees(m.theta_rad))}
                    for m, (i, j) in zip(r.motions, r.stats["pairs"], strict=True)],
        "scaled": r.scaled,
        "views_frame": "T_rig_board of a view is the rig at that position, from the world = the rig at the first",
    }
    return Calibration("selfcal", cameras, Residuals(rms, len(names), r.observations,
                                                     int(r.stats.get("rejected_observations", 0))), views,
                       extra=extra, checks=[motion_axes_check(r.T_left_world, list(r.stats["pairs"]))])


def chain_record(r: SelfCalibration) -> dict[str, Any]:
    """Which chain ran: ``name`` (paper, full or paper + its additions), ``stages`` (the additions
    that ran), ``skipped`` (those that did not) and ``text``, the line the printout shows."""
    stages = list(r.stats["stages"])
    skipped = [name for _, name in ADDITIONS if name not in stages]
    name = r.stats["chain"]
    if name == "paper":
        text = ("chain paper (Horaud, Csurka & Demirdjian 2000 exactly: consecutive motions, eq. 20 as written, "
                "linear K of eq. 22, no bundle)")
    else:
        text = (f"chain {name}: the paper's chain with {', '.join(stages)}"
                + (f"; without {', '.join(skipped)}" if skipped else ""))
    return {"name": name, "stages": stages, "skipped": skipped, "text": text}


def selfcal_options(o: Any) -> SelfCalOptions:
    """The core's options for ``inp.options`` (:class:`SelfcalMethodOptions`): the named chain,
    the stages set over it, the camera model and the scale."""
    return SelfCalOptions.for_chain(o.chain, **o.stage_overrides(), camera_model=o.camera_model,
                                    baseline_m=o.known_baseline_m, known_length=o.known_length, robust=True)


def selfcal(inp: MethodInput) -> Calibration:
    """The ``selfcal`` method of ``rigcal calibrate``: matches from ``inp.options.features``, image
    sizes from ``inp.sizes`` (every camera of the session, as the calibrate service reads them)."""
    o = inp.options
    names, views = feature_tracks(inp, o.features) if o.features in ("orb", "sift", "klt") else corner_tracks(inp)
    cams = list(inp.images.files)[:2]
    missing = [c for c in cams if c not in inp.sizes]
    if missing:
        raise InputError(f"self-calibration needs the image size of {', '.join(missing)}")
    sizes = (inp.sizes[cams[0]], inp.sizes[cams[1]])
    opt = selfcal_options(o)
    r = self_calibrate(views, sizes[0], sizes[1], opt, trace=inp.trace)
    cal = to_calibration(r, names, sizes, (cams[0], cams[1]))
    cal.solve.update(method="selfcal", camera_model=opt.camera_model, features=o.features, chain=opt.chain,
                     stages=opt.stages,
                     known_length=list(opt.known_length) if opt.known_length else None,
                     known_baseline=opt.baseline_m, input=inp.source)
    if inp.target is not None:
        cal.solve["target"] = inp.target.to_dict()
    return cal
