"""The ``selfcal-general`` and ``selfcal-planar`` demos: self-calibrate a moving stereo rig.

A simulated stereo head (640 x 480, no distortion) moves before three mutually orthogonal ChArUco
faces (the object of seed 001 §VI, each face its own dictionary): 5 general motions, or 6 planar
motions in distinct planes. Every position is rendered (one render per face, composited by
depth) into a session with ``truth.yaml``; then the rig is self-calibrated from the frames alone
(``--method selfcal``: the corners only as 2-D tracks, the scale from one known length of the
object); on the same frames the paper's off-line reference is computed too (the same corners with
the object's known 3-D geometry, ``cv2.calibrateCamera``), and the bundle method's calibration
from one face; all are checked against the truth.

Two chains are measured on the same corner tracks (``calib/selfcal/pipeline.py``): the paper's
chain exactly (``--chain paper``: the consecutive motions, eq. 20 as written, the linear K of
eq. 22, no bundle; its error is ``linear_error``, before any bundle), and the full chain that
``calibration.yaml`` holds (``--chain full``: with reweighting, the affine and projective bundles,
all pairs of positions and the rig's bundle). The demo's limit (K within 2 % of α) applies to the
paper's chain when it meets it, else to the full chain; the printout names both and their
figures. In ``selfcal-planar`` the paper's chain is the planar-only case of Corollary 1.2: the 6
planar motions as captured, each used as a planar motion (with all pairs, their compositions are
general motions), shown beside Table II; ``selfcal-general`` beside Table I.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rigcal.app.demos.scenarios import DemoRequest
from rigcal.calib.errors import InputError
from rigcal.calib.geometry import rotation_angle
from rigcal.calib.io.atomic import atomic_write_text
from rigcal.calib.selfcal.paper_tables import PAPER_TABLES, PARAMS

#: pass when the self-calibrated α, kα, u0, v0 lie within this fraction of α of the truth
K_TOLERANCE = 0.02
BASELINE_TOLERANCE = 0.02  # relative, with the scale from one known length
SQUARES, SQUARE_M, MARKER_M = 7, 0.04, 0.03
DISTANCE_M = 0.8


def _scene_and_rig(textured: bool = False, seed: int = 0) -> tuple[Any, Any]:
    """The three ChArUco faces (or three randomly textured faces of the same cube corner, for
    natural features) and the bench stereo head."""
    from rigcal.drivers.sim import scenes as sc

    rig = sc.bench_rig((640, 480), distance_m=DISTANCE_M, baseline_m=0.12)
    if textured:
        return sc.textured_planes_scene(np.random.default_rng(seed + 7919), SQUARES * SQUARE_M), rig
    return sc.orthogonal_charuco_scene(SQUARES, SQUARE_M, MARKER_M, texture_px_per_m=4000.0), rig


def truth_dict(scene: Any, rig: Any, seq: Any) -> dict[str, Any]:
    """The true rig in the calibration.yaml shape, the rig's poses and motions, and the scene."""
    cams = rig.truth_dict()
    return {
        "schema_version": 1,
        "method": "truth",
        "cameras": cams,
        "rig": {"baseline_m": float(np.linalg.norm(rig.T_right_left()[:3, 3]))},
        "motions": {"kind": seq.kind, "T_world_rig": seq.T_world_rig.tolist(), "axes": seq.axes.tolist()},
        "scene": scene.truth_dict(),
    }


def capture(out: Path, kind: str, n_motions: int, seed: int, progress: bool = False,
            textured: bool = False, angle_deg: tuple[float, float] = (12.0, 25.0)) -> Path:
    """Render the session: frames, poses.jsonl, session.yaml (with its ``scene``), truth.yaml.

    ``textured``: the faces carry a random texture instead of ChArUco boards (no target; for
    ``--features orb|sift|klt``); ``angle_deg``: the range of the motions' rotation angles."""
    from rigcal.app.capture.session import PoseRecord, Session
    from rigcal.drivers.sim import scenes as sc
    from rigcal.drivers.sim.render import RayTable

    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not empty; choose another --out or remove it")
    scene, rig = _scene_and_rig(textured, seed)
    rng = np.random.default_rng(seed)
    seq = sc.rig_motions(scene, rig, n_motions, kind, rng, distance_m=DISTANCE_M, min_fraction=0.7,
                         angle_deg=angle_deg)
    faces = [{"target": p.target.to_dict(), "id_offset": int(k * sc.FACE_ID_STRIDE)}
             for k, p in enumerate(scene.planes) if p.target is not None]
    meta: dict[str, Any] = {"scenario": f"selfcal-{kind}", "camera": "sim:scene-stereo",
                            "scene": {"kind": scene.kind, "faces": faces},
                            "rig_motions": {"kind": kind, "count": n_motions}}
    if faces:
        meta["target"] = faces[0]["target"]
    session = Session.create(out, meta=meta)
    atomic_write_text(session.truth_path, yaml.safe_dump(truth_dict(scene, rig, seq), sort_keys=False))
    rays = {name: RayTable.for_model(m, 2) for name, (m, _) in rig.cameras.items()}
    for k, T_world_rig in enumerate(seq.T_world_rig):
        frames = {}
        for name, (_, T_rig_cam) in rig.cameras.items():
            img = sc.render_view(scene, rays[name], T_world_rig @ T_rig_cam, rng)
            frames[name] = session.write_frame(name, k, img)
        session.append_record(PoseRecord(index=k, commanded={}, reported={}, frames=frames, skew_s=0.0, gates={},
                                         time=time.time(), extra={"T_world_rig": T_world_rig.tolist()}))
        if progress:
            print(f"\rrendered position {k + 1}/{len(seq.T_world_rig)}", end="", flush=True)
    if progress:
        print()
    return out


def _rel(K: np.ndarray, model: Any) -> dict[str, float]:
    p = model.params_dict()
    a = p["fx"]
    return {"alpha": float((K[0, 0] - p["fx"]) / a), "k_alpha": float((K[1, 1] - p["fy"]) / a),
            "u0": float((K[0, 2] - p["cx"]) / a), "v0": float((K[1, 2] - p["cy"]) / a)}


def run_selfcal_demo(req: DemoRequest, kind: str) -> dict[str, Any]:
    """Capture, self-calibrate, compare with the target-based calibration and the truth."""
    from rigcal.app.capture.session import Session
    from rigcal.app.methods.options import BoardOptions, SelfcalMethodOptions
    from rigcal.app.methods.selfcal import corner_tracks
    from rigcal.app.services.calibrate import CalibrateOptions, calibrate_session

    n = {"general": 5, "planar": 6}[kind] if req.poses is None else max(2, req.poses - 1)
    out = capture(req.out, kind, n, req.seed, progress=req.progress)
    session = Session.open(out)
    scene, rig = _scene_and_rig()
    target = scene.planes[0].target
    results = session.results_dir
    # the scale: the first row of face 0 (corner ids 0 and 5, 5 squares apart)
    length = (0, SQUARES - 2, (SQUARES - 2) * SQUARE_M)
    solved = calibrate_session(CalibrateOptions(
        input=str(out), method="selfcal", method_options=SelfcalMethodOptions(known_length=length),
        target=target.to_dict(), recording=session.recording_path))
    cal = solved.calibration
    # the paper's off-line reference: the same corners with the object's known 3-D geometry
    _, tracks = corner_tracks(solved.inputs)
    reference = object_calibration(scene, tracks, solved.inputs.sizes["cam0"])
    # and the one-face calibration a board method makes of the same frames
    board = calibrate_session(CalibrateOptions(
        input=str(out), method="bundle", method_options=BoardOptions(model="pinhole"), target=target.to_dict(),
        out=results / "calibration_target.yaml", record=False)).calibration
    # the paper's chain exactly, on the same corner tracks: no bundle of any kind
    from rigcal.calib.errors import RigcalError
    from rigcal.calib.selfcal import SelfCalOptions, self_calibrate

    sizes = (solved.inputs.sizes["cam0"], solved.inputs.sizes["cam1"])
    try:
        paper, refused = self_calibrate(tracks, sizes[0], sizes[1],
                                        SelfCalOptions.for_chain("paper", known_length=length)), None
    except RigcalError as e:  # the paper's chain gave no answer: said so, the limit is the full chain's
        paper, refused = None, str(e)
    validation = validate(cal, board, rig, reference, paper=paper, kind=kind)
    if refused:
        validation["chains"]["paper"] = {"refused": refused}
    atomic_write_text(results / "validation.yaml", yaml.safe_dump(validation, sort_keys=False))
    s = dict(solved.summary)
    # the demo vouches for its calibration only as the verdict does: the truth comparison is shown beside it
    verdict = cal.verdict.line() if cal.verdict is not None else "NOT TRUSTWORTHY: no verdict"
    s.update(ok=bool(s.get("ok")) and bool(validation["pass"]), truth_comparison_pass=bool(validation["pass"]),
             session=str(out), calibration=str(results / "calibration.yaml"),
             recording=str(session.recording_path), truth=str(session.truth_path), validation=validation,
             demo_lines=[*chain_lines(validation), f"calibration: {verdict}"])
    return s


def _pct(e: dict[str, float]) -> str:
    return " ".join(f"{k} {abs(e[k]) * 100:.2f}" for k in PARAMS)


def chain_lines(validation: dict[str, Any]) -> list[str]:
    """The printout of the two chains: each one's name, what it ran, its K errors against the
    truth (% of α per camera), the limit and which chain it applies to, and the paper's table."""
    ch = validation["chains"]
    lim = validation["tolerances"]["K_fraction_of_alpha"] * 100
    lines = []
    for key in ("paper", "full"):
        c = ch[key]
        if "refused" in c:
            lines.append(f"paper chain: no result ({c['refused']})")
            continue
        errors = "; ".join(f"{cam} {_pct(e)}" for cam, e in c["error"].items())
        verdict = "within" if c["within_limit"] else "beyond"
        applies = ": the demo's limit applies to it" if validation["limit_applies_to"] == key else ""
        lines.append(f"{c['label']}: K error % of α ({errors}), largest {c['max_error'] * 100:.2f} % — "
                     f"{verdict} the {lim:g} % limit{applies}")
        lines.append(f"  motions used: {c['motions_used']}")
    t = validation["paper_table"]
    def table(values: list[float]) -> str:
        return " ".join(f"{k} {v:.2f}" for k, v in zip(PARAMS, values, strict=True))

    lines.append(f"{t['table']} ({t['motions']}, real data), K error % of α: left {table(t['left'])}; "
                 f"right {table(t['right'])}")
    return lines


def object_calibration(scene: Any, views: list[Any], size: tuple[int, int]) -> dict[str, np.ndarray]:
    """K (3, 3) of each camera by ``cv2.calibrateCamera`` on the three-face object with its known
    3-D corners (no distortion: the simulated lenses have none), from the same corner tracks."""
    import cv2

    ids, pts, _ = scene.points()
    where = {int(t): k for k, t in enumerate(ids)}
    obj = [pts[[where[int(t)] for t in v.ids]].astype(np.float32) for v in views]
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3)
    w, h = size
    out = {}
    for cam, q in (("cam0", [v.q_left for v in views]), ("cam1", [v.q_right for v in views])):
        K0 = np.array([[float(w), 0, (w - 1) / 2], [0, float(w), (h - 1) / 2], [0, 0, 1]])
        _, K, *_ = cv2.calibrateCamera(obj, [x.astype(np.float32) for x in q], (w, h), K0, np.zeros(5), flags=flags)
        out[cam] = K
    return out


def _motions_used(motions: list[dict[str, Any]]) -> str:
    kinds = [m["type"] for m in motions]
    pairs = "consecutive" if all(m["to"] == m["from"] + 1 for m in motions) else "all pairs of positions"
    counts = ", ".join(f"{kinds.count(k)} {k}" for k in ("general", "planar", "translation") if k in kinds)
    return f"{len(kinds)} ({pairs}): {counts}"


def validate(cal: Any, board: Any, rig: Any, reference: dict[str, np.ndarray] | None = None,
             paper: Any = None, kind: str = "general") -> dict[str, Any]:
    """Self-calibration, the object-based reference and the one-face calibration against the truth
    (fractions of α). ``cal`` is the full chain's calibration; ``paper`` (a
    :class:`~rigcal.calib.selfcal.SelfCalibration` of ``SelfCalOptions.for_chain("paper")``) the
    paper's chain on the same tracks: its error is ``linear_error``. K must lie within
    K_TOLERANCE of the truth for the paper's chain, or, when it misses, for the full chain
    (``limit_applies_to`` names which); the baseline of ``cal`` within BASELINE_TOLERANCE."""
    out: dict[str, Any] = {"cameras": {}}
    chain_full = cal.extra.get("chain", {})
    full_errors: dict[str, dict[str, float]] = {}
    paper_errors: dict[str, dict[str, float]] = {}
    for name, (true_model, T_true) in rig.cameras.items():
        cam = cal.cameras[name]
        e_self = _rel(cam.model.K(), true_model)
        e_board = _rel(board.cameras[name].model.K(), true_model)
        if reference is not None:
            out.setdefault("object_reference", {})[name] = {
                "error": _rel(reference[name], true_model),
                "selfcal_minus_reference": {k: e_self[k] - v for k, v in _rel(reference[name], true_model).items()},
            }
        rot = float(math.degrees(rotation_angle(cam.T_rig_cam[:3, :3].T @ T_true[:3, :3])))
        entry = {"selfcal_error": e_self, "target_error": e_board, "rotation_error_deg": rot,
                 # the full chain's K before the rig's bundle (after its affine and projective bundles)
                 "before_rig_bundle_error": _rel(np.asarray(cal.extra["linear"][name]), true_model)}
        if paper is not None:
            K_paper = paper.K_left if name == "cam0" else paper.K_right
            entry["linear_error"] = paper_errors[name] = _rel(K_paper, true_model)
        out["cameras"][name] = entry
        full_errors[name] = e_self

    def largest(errors: dict[str, dict[str, float]]) -> float:
        return max(abs(v) for e in errors.values() for v in e.values())

    out["chains"] = {"full": {
        "name": chain_full.get("name", "full"), "stages": list(chain_full.get("stages", [])),
        "label": chain_full.get("text", "full chain"), "error": full_errors, "max_error": largest(full_errors),
        "within_limit": largest(full_errors) <= K_TOLERANCE,
        "motions_used": _motions_used(cal.extra["motions"])}}
    if paper is not None:
        paper_motions = [{"from": int(i), "to": int(j), "type": m.type.value}
                         for m, (i, j) in zip(paper.motions, paper.stats["pairs"], strict=True)]
        out["chains"]["paper"] = {
            "name": paper.stats["chain"], "stages": list(paper.stats["stages"]),
            "label": ("paper chain (Horaud, Csurka & Demirdjian 2000 exactly: consecutive motions, eq. 20, "
                      "linear K of eq. 22, no bundle"
                      + ("; the planar-only case of Corollary 1.2" if kind == "planar" else "") + ")"),
            "error": paper_errors, "max_error": largest(paper_errors),
            "within_limit": largest(paper_errors) <= K_TOLERANCE, "motions_used": _motions_used(paper_motions),
            "motions": paper_motions}
    applies = "paper" if paper is not None and out["chains"]["paper"]["within_limit"] else "full"
    out["limit_applies_to"] = applies
    ok = out["chains"][applies]["within_limit"]
    truth_b = float(np.linalg.norm(rig.T_right_left()[:3, 3]))
    out["baseline"] = {"estimate_m": float(cal.baseline_m), "truth_m": truth_b,
                       "relative_error": float((cal.baseline_m - truth_b) / truth_b),
                       "target_estimate_m": float(board.baseline_m)}
    ok &= abs(out["baseline"]["relative_error"]) <= BASELINE_TOLERANCE
    out["motions"] = cal.extra["motions"]
    t = PAPER_TABLES[kind]
    out["paper_table"] = {"table": t["table"], "motions": t["motions"], "left": list(t["left"]),
                          "right": list(t["right"]), "unit": "% of alpha"}
    out["tolerances"] = {"K_fraction_of_alpha": K_TOLERANCE, "baseline_relative": BASELINE_TOLERANCE}
    out["pass"] = bool(ok)
    return out
