"""The generic-calibration demos (seed 002): ``generic-pinhole``, ``generic-fisheye``,
``generic-hyperbolic``, ``generic-spherical``, ``generic-multicam``.

A simulated camera of the named kind sees planar grids placed around it (the report's
setups: 3 grids for the pinhole and the rig, 23-24 overlapping grids for the wide-angle
cameras); the pixel-to-grid matches are the simulator's exact dense maps with 0.1 px of image
noise. ``generic-auto`` calibrates them — central, relaxed non-central, model selection — and
the result is checked against the simulated truth, and every grid left unposed is named (the
demo fails with one). The output folder holds ``truth.yaml``, ``recording.rrd`` (every stage) and
``results/`` (calibration.yaml, the ray table, validation). ``generic-multicam``'s folder is also
a session of rendered ChArUco frames of its three cameras (:func:`write_rig_session`), for
``rigcal calibrate OUT --method generic-noncentral`` from images. ``generic-fisheye-images`` and
``generic-spherical-images`` take the matches from rendered images instead (:func:`rendered_matches`),
and their ``validation.yaml`` states the matches' error against the exact maps and, for a
non-central camera, its departure from a centre on the same pixels (:func:`match_evidence`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rigcal.app.demos.scenarios import DemoRequest
from rigcal.calib.errors import InputError
from rigcal.calib.io.atomic import atomic_write_text

#: kind -> (grids, grids_around options, lattice step px, expected model)
SETUPS: dict[str, tuple[int, dict[str, Any], float, str]] = {
    "pinhole": (3, {"size_rad": (0.9, 1.1)}, 16.0, "central"),
    "fisheye": (23, {"size_rad": (1.5, 1.9)}, 12.0, "central"),
    "hyperbolic": (24, {"size_rad": (1.2, 1.6)}, 12.0, "central"),
    "spherical": (24, {"size_rad": (1.5, 2.2), "distance_m": (0.3, 0.6)}, 12.0, "non-central"),
    "multicam": (3, {}, 32.0, "non-central"),
}
NOISE_PX = 0.1
#: kind -> the largest anisotropy (:func:`anisotropy`) at a grid's centre. The spherical mirror
#: squeezes its view across the rim (2x at 0.77 of the rim radius, 3.5x at 0.9,
#: ``SphericalMirrorCamera.radial_compression``): grids spread evenly over its image put half of
#: them wholly in that band, where a 12 x 9 ChArUco board's squares are a few pixels across the rim
#: and hardly a marker is read (11 of 24 grids lost, 0-8 lattice pixels matched; at twice the
#: pixels the same 11 were lost). The 200° fisheye stretches its view along the image circle (1.5x
#: at 200 px of its 230): its outermost grids gave strips of corners that no other grid overlapped
#: (1 of 21 unposed). Grids are centred where the anisotropy is at most 1.6 (0.69 of the mirror's
#: rim radius, 205 px on the fisheye) and reach into the band from there.
MAX_COMPRESSION = {"spherical": 1.6, "fisheye": 1.6}


def anisotropy(cam: Any, q: np.ndarray, step_px: float = 0.5) -> np.ndarray:
    """How unequally the camera spreads its view at pixels ``q`` (N, 2): the angle its ray turns
    per pixel radially (away from the image centre) over the angle per pixel tangentially, or the
    inverse, whichever is larger (N,; 1 where a pixel's neighbourhood is seen at one scale; NaN
    where a pixel has no ray)."""
    from rigcal.drivers.sim.generic_scenes import radial_over_tangential

    w, h = cam.image_size
    ratio = radial_over_tangential(cam, q, ((w - 1) / 2, (h - 1) / 2), step_px)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.maximum(ratio, 1.0 / ratio)
#: the three-camera rig's image size: its session's ChArUco markers need some 5 px per cell
RIG_IMAGE_SIZE = (640, 480)
#: the rig's target, as large as the grids of ``rig_scene`` (1.2 m x 0.9 m)
RIG_TARGET = "charuco:12x9:0.100:0.075:DICT_5X5_100"
#: what the renderer adds to a rig frame: optical blur (px) and read noise (grey levels)
RIG_BLUR_PX, RIG_READ_NOISE = 0.6, 2.0


def simulated_camera(kind: str) -> Any:
    """The simulated camera of a demo kind."""
    from rigcal.calib.models import PinholeOpenCV
    from rigcal.drivers.sim.catadioptric import HyperbolicCatadioptric, SphericalMirrorCamera
    from rigcal.drivers.sim.generic_cameras import equidistant_fisheye, three_camera_rig

    return {
        "pinhole": PinholeOpenCV.example,
        "fisheye": equidistant_fisheye,
        "hyperbolic": HyperbolicCatadioptric,
        "spherical": lambda: SphericalMirrorCamera(radius_m=0.05, distance_m=0.1, f=380.0),
        "multicam": lambda: three_camera_rig(RIG_IMAGE_SIZE),
    }[kind]()


class _ResolvedPart:
    """The pixels of a camera where its :func:`anisotropy` is at most ``max_compression`` (the
    others give no ray): where :func:`simulate` centres its grids."""

    def __init__(self, camera: Any, max_compression: float) -> None:
        self.camera, self.max_compression = camera, float(max_compression)
        self.image_size, self.name = camera.image_size, camera.name

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o, d = self.camera.unproject(q)
        with np.errstate(invalid="ignore"):
            squeezed = ~(anisotropy(self.camera, q) <= self.max_compression)
        o, d = o.copy(), d.copy()
        o[squeezed], d[squeezed] = np.nan, np.nan
        return o, d


def simulate(kind: str, seed: int, grids: int | None = None, noise_px: float = NOISE_PX) -> tuple[Any, Any, Any]:
    """(camera, scene, matches) of a demo kind."""
    from rigcal.calib.generic.matches import Lattice
    from rigcal.drivers.sim.generic_scenes import covering_targets, exact_matches, grids_around, rig_scene

    n, opts, step, _ = SETUPS[kind]
    n = n if grids is None else int(grids)
    if n < 3:
        raise InputError(f"--poses {n}: generic calibration needs at least 3 grid images")
    cam = simulated_camera(kind)
    rng = np.random.default_rng(seed)
    if kind == "multicam":
        scene = rig_scene(cam, n, rng)
    else:
        where = _ResolvedPart(cam, MAX_COMPRESSION[kind]) if kind in MAX_COMPRESSION else cam
        scene = grids_around(cam, covering_targets(where, n, rng, initial=min(5, n)), rng, **opts)
    m = exact_matches(cam, Lattice.covering(cam.image_size, step), scene, noise_px=noise_px,
                      rng=np.random.default_rng(10_000 + seed), min_pixels=10)
    return cam, scene, m


#: a rendered grid: a ChArUco board of this many squares, sized to the grid (seed 002 §4: dense
#: matches from the detected corners by local homographies)
RENDERED_SQUARES = (12, 9)
#: its markers' side over the square's, and their dictionary: 4 x 4 codes (6 cells across with the
#: border, not 7) on 0.8 of the square, as the mirror shows a board small (squares of 10-20 px, their
#: markers bent): on the spherical demo's 24 grids 24 used and posed, against 22 with 5 x 5 codes
#: on 0.75
RENDERED_MARKER, RENDERED_DICTIONARY = 0.8, "DICT_4X4_100"


def rendered_matches(cam: Any, scene: Any, lattice: Any, seed: int) -> tuple[Any, dict[str, str]]:
    """The grid matches of ``scene`` from rendered images: each grid printed as a ChArUco board of
    :data:`RENDERED_SQUARES` squares over its width, rendered through ``cam`` (blur 0.6 px, read
    noise 2 grey levels), detected, and matched densely to ``lattice`` (``calib/generic/dense.py``).
    Returns the matches, in each grid's own frame (as ``scene`` and ``truth.yaml`` give it), and
    every grid left out with the reason. The board faces the rays that see it (its print is on its
    -z side; a grid whose +z faces them is the board turned half a turn, board (x, y) = grid
    (x, H - y))."""
    from rigcal.calib.detect import detect
    from rigcal.calib.generic.dense import dense_matches
    from rigcal.calib.generic.matches import GridMatches, GridView
    from rigcal.calib.targets import load_target
    from rigcal.drivers.sim.generic_scenes import exact_matches
    from rigcal.drivers.sim.render import RayTable, render

    # a calib model is rendered by inverting its projection (faster); a ray provider by its rays
    rays = RayTable.for_model(cam, supersample=2, method="auto" if hasattr(cam, "project") else "unproject")
    hits = {g.name: g for g in exact_matches(cam, lattice, scene).grids}
    rng = np.random.default_rng(40_000 + seed)
    nx, ny = RENDERED_SQUARES
    grids, left_out = [], {}
    for k, (T, (W, H)) in enumerate(zip(scene.T_cam_grid, scene.sizes)):
        name = f"grid{k:02d}"
        if name not in hits or hits[name].pixel.size == 0:
            left_out[name] = "not in the image"
            continue
        _, d = cam.unproject(lattice.pixels()[hits[name].pixel[:1]])
        T_board = T
        turned = float(T[:3, 2] @ d[0]) < 0
        if turned:
            F = np.diag([1.0, -1.0, -1.0, 1.0])
            F[1, 3] = H
            T_board = T @ F
        sq = W / nx
        target = load_target(f"charuco:{nx}x{ny}:{sq:.6g}:{RENDERED_MARKER * sq:.6g}:{RENDERED_DICTIONARY}")
        img = render(rays, T_board, target.texture(px_per_m=100 * nx / W), blur_sigma_px=RIG_BLUR_PX,
                     noise_sigma=RIG_READ_NOISE, rng=rng)
        det = detect(target, img)
        if len(det.ids) < 4:  # a mirror shows the board mirrored: read the image mirrored, as one would
            flipped = detect(target, np.ascontiguousarray(img[:, ::-1]))
            if len(flipped.ids) > len(det.ids):
                q = flipped.q.copy()
                q[:, 0] = img.shape[1] - 1 - q[:, 0]
                det = type(flipped)(flipped.ids, q, flipped.p_board)
        if len(det.ids) < 4:
            left_out[name] = f"{len(det.ids)} corners detected"
            continue
        g = dense_matches(name, det.q, det.p_board, lattice)
        if g.pixel.size < 10:
            left_out[name] = f"{g.pixel.size} lattice pixels matched"
            continue
        grids.append(GridView(name, g.pixel, g.points * [1.0, -1.0] + [0.0, H]) if turned else g)
    return GridMatches(tuple(int(v) for v in cam.image_size), lattice, grids), left_out


def match_evidence(cam: Any, scene: Any, matches: Any, expected: str) -> dict[str, Any]:
    """What the truth says about matches from images: their error against the exact map of the
    same pixels (RMS, metres), and the camera's own departure from a centre there (the RMS a
    noise-free central calibration of the exact maps leaves, metres). The expected model is
    ``expected``, but central when that departure is below the matches' error: then no model
    selection can see it (the spherical mirror: some 0.06 mm against 2 mm)."""
    from rigcal.calib.generic.calibrate import calibrate_central
    from rigcal.calib.generic.matches import GridMatches, GridView
    from rigcal.drivers.sim.generic_scenes import exact_matches

    exact = {g.name: g for g in exact_matches(cam, matches.lattice, scene).grids}
    views, d2 = [], []
    for g in matches.grids:
        e = exact[g.name]
        where = {int(p): i for i, p in enumerate(e.pixel)}
        # a pixel matched from the image whose exact ray misses the grid sits on its edge: left out here
        keep = np.array([int(p) in where for p in g.pixel], bool)
        pts = e.points[[where[int(p)] for p in g.pixel[keep]]]
        d2.append(np.sum((g.points[keep] - pts) ** 2, axis=1))
        views.append(GridView(g.name, g.pixel[keep], pts))
    error = float(np.sqrt(np.mean(np.concatenate(d2))))
    out: dict[str, Any] = {"match_error_rms_m": error}
    if expected == "non-central":
        departure = calibrate_central(GridMatches(matches.image_size, matches.lattice, views)).rms_m
        out["departure_from_central_rms_m"] = float(departure)
        if departure < error:
            out["expected_model"] = "central"
            out["expected_model_reason"] = (
                f"the camera departs from a centre by {departure * 1e3:.3f} mm RMS on these pixels, below the "
                f"{error * 1e3:.2f} mm error of the matches from images: no model selection can see it")
    return out


#: kind -> the turntable sequence of Table 4 (seed 002 §5): positions (the report's 14 for the
#: fisheye, 19 for the spherical mirror), step (deg), and the options of ``turntable_scene``
#: (a board large and near enough for its 12 x 9 squares to be read through the lens or mirror)
TURNTABLES: dict[str, tuple[int, float, dict[str, Any]]] = {
    "fisheye": (14, 8.0, {"distance_m": 0.5, "size_m": (0.6, 0.45), "radius_m": 0.15}),
    "spherical": (19, 6.0, {"distance_m": 0.6, "size_m": (0.9, 0.675), "radius_m": 0.15}),
}


def _right_handed(scene: Any) -> Any:
    """The scene with every left-handed grid frame made right-handed (its x reversed: the same
    plane and rectangle, grid (x, y) = (W - x, y)), as the renderer needs a rotation."""
    from rigcal.drivers.sim.generic_scenes import GridScene

    Ts = []
    for T, (W, _) in zip(scene.T_cam_grid, scene.sizes):
        if np.linalg.det(T[:3, :3]) < 0:
            F = np.diag([-1.0, 1.0, 1.0, 1.0])
            F[0, 3] = W
            T = T @ F
        Ts.append(T)
    return GridScene(Ts, list(scene.sizes))


def turntable_table4(kind: str, cam: Any, lattice: Any, calibrations: dict[str, Any], seed: int) -> dict[str, Any]:
    """Seed 002 Table 4 from rendered images: a grid on a turntable (:data:`TURNTABLES`) rendered
    at every position, detected and matched densely as the calibration grids were, posed with each
    calibration's rays, and the RMS of circle fits to 12 of its points in % of the scene size.

    Beside each what the truth gives, for the bound: ``truth_rays`` (the true rays of the pixels
    the calibration has rays for, on the same matches: the turntable images' own error) and
    ``calibration_only`` (its rays on the exact maps of the turntable: its own error);
    independent, a calibration's figure is about sqrt(truth_rays² + calibration_only²)."""
    from dataclasses import replace

    from rigcal.calib.generic.matches import GridView
    from rigcal.calib.generic.validation import turntable_circles
    from rigcal.drivers.sim.generic_scenes import exact_matches, turntable_scene

    n, step, opts = TURNTABLES[kind]
    look = None
    if hasattr(cam, "rim_radius_px"):  # the mirror's image centre is the camera's own: look above it
        look = np.array([cam.cx, cam.cy - 0.4 * cam.rim_radius_px()])
    scene, angles = turntable_scene(cam, n, step, start_deg=-step * (n - 1) / 2, look_px=look, **opts)
    scene = _right_handed(scene)
    m, left_out = rendered_matches(cam, scene, lattice, 50_000 + seed)
    exact = {g.name: g for g in exact_matches(cam, lattice, scene).grids}
    seen = [int(g.name[4:]) for g in m.grids]
    W, H = opts["size_m"]
    p_grid = np.array([(x, y, 0.0) for x in np.linspace(0.1 * W, 0.9 * W, 4) for y in np.linspace(0.1 * H, 0.9 * H, 3)])
    out: dict[str, Any] = {"positions": n, "step_deg": step, "grids_left_out": left_out}
    if len(seen) < 3:
        out["error"] = f"{len(seen)} turntable images matched; circle fits need 3"
        return out
    ang = angles[seen]
    # the exact maps of the pixels matched from the images: the same pixels, their true points
    same_pixels = []
    for g in m.grids:
        e = exact[g.name]
        where = {int(p): i for i, p in enumerate(e.pixel)}
        keep = np.array([int(p) in where for p in g.pixel], bool)
        same_pixels.append(GridView(g.name, g.pixel[keep], e.points[[where[int(p)] for p in g.pixel[keep]]]))
    o, d = cam.unproject(lattice.pixels())
    for name, cal in calibrations.items():
        try:
            out[name] = turntable_circles(cal, m.grids, ang, p_grid, rng=seed).rms_percent
            has = np.all(np.isfinite(cal.directions), axis=1, keepdims=True) & np.isfinite(d)
            truth = replace(cal, centre=None, origins=np.where(has, o, np.nan), directions=np.where(has, d, np.nan))
            out[f"{name}_truth_rays_percent"] = turntable_circles(truth, m.grids, ang, p_grid, rng=seed).rms_percent
            out[f"{name}_calibration_only_percent"] = turntable_circles(cal, same_pixels, ang, p_grid,
                                                                        rng=seed).rms_percent
        except InputError as e:  # a turntable image on pixels the calibration has no rays for
            out[f"{name}_error"] = str(e)
    return out


def _table4_lines(t4: dict[str, Any] | None) -> list[str]:
    """The demo's lines of :func:`turntable_table4`'s figures (none without a turntable)."""
    if not t4:
        return []
    if "error" in t4:
        return [f"Table 4: {t4['error']}"]
    lines = [f"Table 4 turntable grid {n} left out: {why}" for n, why in t4["grids_left_out"].items()]
    for k in ("central", "non-central"):
        if k in t4:
            lines.append(f"Table 4 {k}: {t4['positions'] - len(t4['grids_left_out'])} positions, circle-fit RMS "
                         f"{t4[k]:.3f} % (true rays on the same images {t4[k + '_truth_rays_percent']:.3f} %, "
                         f"the calibration on exact maps {t4[k + '_calibration_only_percent']:.3f} %)")
        elif f"{k}_error" in t4:
            lines.append(f"Table 4 {k}: {t4[k + '_error']}")
    return lines


def rig_board_poses(scene: Any) -> list[np.ndarray]:
    """T_rig_board (4, 4) of the printed board on each grid of ``rig_scene``: the grids face the
    rig with their +z, a board shows its print towards its -z, so the board is the grid turned
    half a turn about its x axis (board (x, y) = grid (x, H - y))."""
    out = []
    for T, (_, H) in zip(scene.T_cam_grid, scene.sizes):
        F = np.diag([1.0, -1.0, -1.0, 1.0])
        F[1, 3] = H
        out.append(T @ F)
    return out


def write_rig_session(out: Path, rig: Any, scene: Any, seed: int) -> Path:
    """Render the three-camera rig's session into the empty folder ``out``: ``session.yaml``
    (target :data:`RIG_TARGET`), one pose per grid of ``scene`` with a frame of every camera
    (``frames/cam0..cam2``), so that ``rigcal calibrate OUT --method generic-noncentral``
    calibrates the rig as one camera from images, through detection and dense matching."""
    import time

    from rigcal.app.capture.session import PoseRecord, Session
    from rigcal.calib.targets import load_target
    from rigcal.drivers.sim.render import RayTable, render

    target = load_target(RIG_TARGET)
    session = Session.create(out, meta={"scenario": "generic-multicam", "camera": "sim:generic-multicam",
                                        "target": target.to_dict()})
    texture = target.texture(px_per_m=1000.0)
    rng = np.random.default_rng(30_000 + seed)
    names = [f"cam{k}" for k in range(len(rig.cameras))]
    rays = [RayTable.for_model(c, supersample=2) for c in rig.cameras]
    for i, T_rig_board in enumerate(rig_board_poses(scene)):
        frames = {}
        for name, r, T_rig_cam in zip(names, rays, rig.T_rig_cam):
            img = render(r, np.linalg.inv(T_rig_cam) @ T_rig_board, texture, blur_sigma_px=RIG_BLUR_PX,
                         noise_sigma=RIG_READ_NOISE, rng=rng)
            frames[name] = session.write_frame(name, i, img)
        session.append_record(PoseRecord(index=i, commanded={}, reported={}, frames=frames, skew_s=0.0, gates={},
                                         time=time.time(), extra={"grid": f"grid{i:02d}"}))
    return Path(out)


def ray_errors(cam: Any, cal: Any) -> dict[str, float]:
    """Calibrated rays of a central calibration against the true ones after the best rotation
    (degrees); empty for a non-central one (the rig is checked by its centres). A camera that
    images through a mirror (``mirrored``) is compared after the best rotation and reflection:
    the data fix the rays up to a mirror image and the calibration keeps the right-handed one."""
    o, d = cal.rays_in_camera()
    ok = np.all(np.isfinite(d), axis=1)
    _, td_all = cam.unproject(cal.lattice.pixels())
    # pixels at the edge of the field: noisy matches can give them a ray the exact pixel lacks
    ok &= np.all(np.isfinite(td_all), axis=1)
    td = td_all[ok]
    if cal.central:
        U, _, Vt = np.linalg.svd(td.T @ d[ok])
        R = U @ Vt if getattr(cam, "mirrored", False) else U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        ang = np.degrees(np.arccos(np.clip(np.sum((d[ok] @ R.T) * td, axis=1), -1, 1)))
        return {"ray_angle_rms_deg": float(np.sqrt(np.mean(ang**2))), "ray_angle_max_deg": float(ang.max())}
    return {}


def grid_pose_errors(scene: Any, matches: Any, cal: Any) -> dict[str, Any]:
    """Seed 002 Table 5 against the truth: for every grid but the reference, the angle (rad) of the
    rotation between estimated and true pose relative to the reference grid, and the distance
    between estimated and true grid centroids (% of the scene size)."""
    from rigcal.calib.geometry import rotation_angle

    sizes = {g.name: scene.sizes[int(g.name[4:])] for g in matches.grids}
    T_ref = np.linalg.inv(scene.T_cam_grid[int(cal.reference[4:])])
    rot, trans = {}, {}
    for name, T in cal.poses.items():
        if name == cal.reference:
            continue
        truth = T_ref @ scene.T_cam_grid[int(name[4:])]
        c = np.array([sizes[name][0] / 2, sizes[name][1] / 2, 0.0])
        rot[name] = float(rotation_angle(T[:3, :3].T @ truth[:3, :3]))
        trans[name] = float(100 * np.linalg.norm((T[:3, :3] - truth[:3, :3]) @ c + T[:3, 3] - truth[:3, 3])
                            / cal.scene_size_m)
    return {"grid_rotation_error_rad": rot, "grid_centroid_error_percent": trans}


def run_generic_demo(req: DemoRequest, kind: str, from_images: bool = False) -> dict[str, Any]:
    """Simulate, calibrate (``generic-auto``), check against the truth. ``from_images``: the
    matches come from rendered images through detection and dense matching
    (:func:`rendered_matches`), not from the simulator's exact maps."""
    from rigcal.app.methods.generic import model_selection_check, posed_grids_check
    from rigcal.app.output.recording import Recording
    from rigcal.calib.assess import assess_calibration
    from rigcal.calib.generic.calibrate import calibrate_auto
    from rigcal.calib.generic.clusters import cluster_rays
    from rigcal.calib.generic.result import camera_model, to_calibration, write_generic_model
    from rigcal.calib.io.calibration_yaml import write_calibration

    out = Path(req.out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not empty; choose another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    cam, scene, m = simulate(kind, req.seed, req.poses)
    left_out: dict[str, str] = {}
    if from_images:
        m, left_out = rendered_matches(cam, scene, m.lattice, req.seed)
    if kind == "multicam":  # the rig's frames too: rigcal calibrate OUT --method generic-noncentral
        write_rig_session(out, cam, scene, req.seed)
    truth = {
        "camera": getattr(cam, "name", kind), "kind": kind, "noise_px": NOISE_PX, "seed": req.seed,
        "T_cam_grid": {g.name: scene.T_cam_grid[int(g.name[4:])].tolist() for g in m.grids},
        "grid_size_m": {g.name: list(scene.sizes[int(g.name[4:])]) for g in m.grids},
    }
    if kind == "multicam":
        truth["optical_centres_rig"] = cam.centres().tolist()
        truth["T_rig_cam"] = {f"cam{k}": T.tolist() for k, T in enumerate(cam.T_rig_cam)}
        truth["T_rig_board"] = [T.tolist() for T in rig_board_poses(scene)]
    atomic_write_text(out / "truth.yaml", yaml.safe_dump(truth, sort_keys=False))
    recording = Recording(out / "recording.rrd")
    try:
        from rigcal.app.output.progress import ProgressTrace

        auto = calibrate_auto(m, rng=req.seed, trace=ProgressTrace(recording) if req.progress else recording)
    finally:
        recording.close()
    cal = auto.chosen
    results = out / "results"
    results.mkdir(parents=True, exist_ok=True)
    calib = to_calibration(cal, m, extra={"selection": auto.choice.as_dict()})
    calib.checks += [posed_grids_check(cal, camera="cam0"),
                     model_selection_check(auto.choice.as_dict(), camera="cam0")]
    # the verdict every calibration carries (a ray table has no covariance: the whole image is not vouched for)
    calib.verdict = assess_calibration(calib, None)
    write_calibration(calib, results / "calibration.yaml")
    write_generic_model(camera_model(cal), results / "cam0.rays.yaml")
    rows = {}
    if auto.central is not None:
        rows["central"] = auto.central.table_row()
    if auto.noncentral is not None:
        rows["non-central"] = auto.noncentral.table_row()
    validation: dict[str, Any] = {"expected_model": SETUPS[kind][3], "chosen_model": auto.choice.model}
    if from_images:
        validation.update(match_evidence(cam, scene, m, SETUPS[kind][3]))
        if kind in TURNTABLES:
            cals = {"central": auto.central, "non-central": auto.noncentral}
            validation["table4"] = turntable_table4(kind, cam, m.lattice,
                                                    {k: c for k, c in cals.items() if c is not None}, req.seed)
    validation.update(ray_errors(cam, cal))
    if kind == "multicam":
        o, d = cal.rays_in_camera()
        cl = cluster_rays(o, d, len(cam.cameras), rng=req.seed)
        C = cam.centres()
        D_true = np.sort(np.linalg.norm(C[:, None] - C[None], axis=2).ravel())
        D_est = np.sort(np.linalg.norm(cl.centres[:, None] - cl.centres[None], axis=2).ravel())
        validation["centre_distance_error_percent"] = float(100 * np.abs(D_est - D_true).max() / cal.scene_size_m)
        validation.update(grid_pose_errors(scene, m, cal))
    # every grid left out is named: its pixels have no rays (the hyperbolic scene leaves some)
    validation["unposed_grids"] = list(cal.unposed)
    validation["matches"] = "rendered images" if from_images else "exact maps"
    validation["grids_left_out"] = left_out
    validation["checks"] = {c.name: {"pass": bool(c.passed), "detail": c.detail} for c in calib.checks}
    ok = validation["chosen_model"] == validation["expected_model"] and not cal.unposed
    validation["pass"] = bool(ok)
    # the demo vouches for its calibration only as the verdict does; the truth comparison is shown beside it
    validation["calibration_verdict"] = calib.verdict.to_dict()
    ok = ok and calib.verdict.passed
    atomic_write_text(results / "validation.yaml", yaml.safe_dump(validation, sort_keys=False))
    return {
        "ok": bool(ok), "session": str(out), "calibration": str(results / "calibration.yaml"),
        "ray_table": str(results / "cam0.rays.yaml"), "recording": str(out / "recording.rrd"),
        "truth": str(out / "truth.yaml"), "model": auto.choice.model, "method": cal.method,
        "rms_percent": cal.rms_percent, "rms_px": calib.residuals.rms_px, "views": cal.n_images,
        "points": cal.n_points, "rays": cal.n_rays, "unposed": list(cal.unposed), "table3": rows,
        "selection": auto.choice.as_dict(),
        "truth_comparison_pass": bool(validation["pass"]), "verdict": calib.verdict.to_dict(),
        "demo_lines": [f"calibration: {calib.verdict.line()}"]
        + [f"{c.name}: {'pass' if c.passed else 'FAIL'}: {c.detail}" for c in calib.checks]
        + [f"grid {n} left out: {why}" for n, why in left_out.items()]
        + [f"Table 3 {k}: {r['images']} images, {r['rays']} rays, {r['points']} points, RMS {r['rms_percent']:.4f} %"
           for k, r in rows.items()]
        + _table4_lines(validation.get("table4")),
        "validation": validation,
    }
