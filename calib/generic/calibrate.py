"""The complete generic calibration (seed 002 §2, §3.2): linear start on overlapping grids,
pose of further grids in order of overlap, rays, bundle adjustment, and the relaxed
non-central refinement of a central result.

Frames: the solvers work in the frame of the reference grid (the grid with most overlap,
"the grid which covers the largest area", §2.3.1). The result also carries ``T_cam_ref``, a
camera frame built from the rays: origin at the optical centre (or the point closest to
every ray), z along the ray of the image centre, x along increasing u — so that the rays
read as any rigcal camera's (x right, y down, z forward). The data determine the rays only up
to a mirror image; the right-handed one is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import Cancelled, InputError
from ..trace import NULL_TRACE, Trace
from .bundle import bundle_adjust_generic
from .linear_central import MIN_SHARED, linear_central
from .matches import GenericInputError, GridMatches, Lattice, Observations, scene_size, to_global
from .pose import ransac_pose
from .rays import central_rays, closest_point_to_lines, fit_lines

_S = np.diag([1.0, 1.0, -1.0])


@dataclass
class GenericCalibration:
    """A generic calibration of one camera on a pixel lattice.

    ``poses``: T_ref_grid by grid name (reference grid = identity); ``centre`` (3,) or None;
    ``origins``, ``directions`` (nu*nv, 3): the ray of every lattice pixel in the reference
    frame (NaN: not calibrated); ``distances`` (M,) ray-point distances (m) of the bundle's
    observations; ``rms_percent``: their RMS over the scene size (largest distance between
    grid points), in percent, as Table 3 reports it.
    """

    method: str
    image_size: tuple[int, int]
    lattice: Lattice
    reference: str
    poses: dict[str, np.ndarray]
    centre: np.ndarray | None
    origins: np.ndarray
    directions: np.ndarray
    distances: np.ndarray
    rms_m: float
    scene_size_m: float
    unposed: list[str]
    T_cam_ref: np.ndarray
    stages: list[dict[str, Any]] = field(default_factory=list)

    @property
    def central(self) -> bool:
        return self.centre is not None

    @property
    def rms_percent(self) -> float:
        return 100.0 * self.rms_m / self.scene_size_m

    @property
    def n_rays(self) -> int:
        return int(np.sum(np.all(np.isfinite(self.directions), axis=1)))

    @property
    def n_points(self) -> int:
        return int(self.distances.shape[0])

    @property
    def n_images(self) -> int:
        return len(self.poses)

    def rays_in_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Origins and directions (nu*nv, 3) in the camera frame (NaN where not calibrated)."""
        R, t = self.T_cam_ref[:3, :3], self.T_cam_ref[:3, 3]
        return self.origins @ R.T + t, self.directions @ R.T

    def T_cam_grid(self, name: str) -> np.ndarray:
        return self.T_cam_ref @ self.poses[name]

    def table_row(self) -> dict[str, Any]:
        """The columns of seed 002 Table 3: images, rays, points, RMS (% of scene size)."""
        return {"images": self.n_images, "rays": self.n_rays, "points": self.n_points,
                "rms_percent": self.rms_percent}


def _pick_initial(ov: np.ndarray, initial: int) -> tuple[int, list[int]]:
    G = ov.shape[0]
    best = None
    for k in range(G):
        o = ov[k].copy()
        o[k] = -1
        order = [int(j) for j in np.argsort(-o) if o[j] >= MIN_SHARED][: initial - 1]
        score = (len(order), float(o[order].sum()) if order else 0.0)
        if best is None or score > best[0]:
            best = (score, k, order)
    return best[1], best[2]


def _handedness(lattice: Lattice, d: np.ndarray) -> tuple[float, np.ndarray]:
    """(det of [d_u, d_v, d] at the valid node nearest the image centre, (3, 3) frame axes)."""
    D = d.reshape(lattice.nv, lattice.nu, 3)
    ok = np.all(np.isfinite(D), axis=2)
    inner = ok[1:-1, 1:-1] & ok[:-2, 1:-1] & ok[2:, 1:-1] & ok[1:-1, :-2] & ok[1:-1, 2:]
    rr, cc = np.nonzero(inner)
    if rr.size == 0:
        raise GenericInputError("no calibrated pixel has calibrated neighbours; use a finer lattice or more grids")
    rr, cc = rr + 1, cc + 1
    r0, c0 = (lattice.nv - 1) / 2, (lattice.nu - 1) / 2
    i = int(np.argmin((rr - r0) ** 2 + (cc - c0) ** 2))
    r, c = rr[i], cc[i]
    du = D[r, c + 1] - D[r, c - 1]
    dv = D[r + 1, c] - D[r - 1, c]
    z = D[r, c] / np.linalg.norm(D[r, c])
    x = du - (du @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return float(np.linalg.det(np.column_stack([du, dv, z]))), np.column_stack([x, y, z])


def _camera_frame(lattice: Lattice, origins: np.ndarray, d: np.ndarray, centre: np.ndarray | None) -> np.ndarray:
    _, R = _handedness(lattice, d)
    ok = np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(origins), axis=1)
    o = centre if centre is not None else closest_point_to_lines(origins[ok], d[ok])
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ o
    return T


def _reflect(poses: dict[int, np.ndarray], centre, origins, directions):
    P = {}
    for k, T in poses.items():
        M = np.eye(4)
        M[:3, :3] = _S @ T[:3, :3] @ _S
        M[:3, 3] = _S @ T[:3, 3]
        P[k] = M
    return P, (None if centre is None else _S @ centre), origins @ _S, directions @ _S


def calibrate_central(
    matches: GridMatches,
    *,
    initial: int = 5,
    rng: np.random.Generator | int = 0,
    min_pose_overlap: int = 8,
    bundle_iterations: int = 15,
    final_iterations: int = 100,
    trace: Trace = NULL_TRACE,
) -> GenericCalibration:
    """Central generic calibration of every grid in ``matches`` (§2.1–2.3).

    ``initial``: how many grids (the reference and those overlapping it most) the multi-grid
    linear step uses ("four to five images", §3.2). Grids that never share ``min_pose_overlap``
    calibrated pixels stay unposed and are named in the result.
    """
    rng = np.random.default_rng(rng)
    G = len(matches.grids)
    if G < 3:
        raise GenericInputError(f"generic calibration needs at least 3 grid images, got {G}")
    names = [g.name for g in matches.grids]
    n_pix = matches.lattice.size
    ov = matches.overlap()
    ref, others = _pick_initial(ov, initial)
    stages: list[dict[str, Any]] = []
    lin = linear_central(matches, ref, others)
    trace.stage("generic/linear", reference=names[ref], grids=[names[k] for k in others],
                centre=lin.centre, conditioning=np.array([lin.conditioning[k] for k in others]))
    poses = dict(lin.poses)
    centre = lin.centre
    obs = Observations.from_matches(matches)

    def rays_now(poses, centre):
        o = obs.select(np.isin(obs.grid, list(poses)))
        return central_rays(o.pixel, to_global(o, poses), centre, n_pix)

    d = rays_now(poses, centre)
    b = bundle_adjust_generic(obs, poses, ref, n_pix, centre=centre, directions=d,
                              max_iterations=bundle_iterations, trace=trace, trace_name="generic/bundle-initial")
    poses, centre, d = b.poses, b.centre, b.directions
    stages.append({"stage": "linear", "grids": len(poses), "rms_m": b.rms_m})
    trace.progress(len(poses), G, "grids posed")
    unposed = [k for k in range(G) if k not in poses]
    while unposed:
        if trace.cancelled():
            raise Cancelled("generic calibration cancelled while posing grids")
        k = _pose_next_grid(matches, obs, poses, np.broadcast_to(centre, d.shape), d, unposed,
                            min_pose_overlap, b.rms_m, rng, names, trace)
        if k is None:
            break
        d = rays_now(poses, centre)
        b = bundle_adjust_generic(obs, poses, ref, n_pix, centre=centre, directions=d,
                                  max_iterations=bundle_iterations, trace=trace,
                                  trace_name=f"generic/bundle-{len(poses)}")
        poses, centre, d = b.poses, b.centre, b.directions
        stages.append({"stage": "pose", "grid": names[k], "grids": len(poses), "rms_m": b.rms_m})
        trace.progress(len(poses), G, "grids posed")
        unposed.remove(k)
    d = rays_now(poses, centre)
    b = bundle_adjust_generic(obs, poses, ref, n_pix, centre=centre, directions=d,
                              max_iterations=final_iterations, trace=trace, trace_name="generic/bundle-final")
    poses, centre, d = b.poses, b.centre, b.directions
    det, _ = _handedness(matches.lattice, d)
    origins = np.where(np.isfinite(d), centre, np.nan)
    if det < 0:
        poses, centre, origins, d = _reflect(poses, centre, origins, d)
    X = to_global(obs.select(b.used), poses)
    size = scene_size(X)
    trace.stage("generic/rays", centre=centre, directions=d[np.all(np.isfinite(d), axis=1)],
                grid_points=X, distances=b.distances)
    trace.scalar("generic/rms_percent", 100 * b.rms_m / size, len(poses))
    return GenericCalibration(
        method="generic-central", image_size=matches.image_size, lattice=matches.lattice,
        reference=names[ref], poses={names[k]: T for k, T in poses.items()}, centre=centre,
        origins=origins, directions=d, distances=b.distances, rms_m=b.rms_m, scene_size_m=size,
        unposed=[names[k] for k in unposed], T_cam_ref=_camera_frame(matches.lattice, origins, d, centre),
        stages=stages,
    )


def _next_grid(
    matches: GridMatches, d: np.ndarray, unposed: list[int], min_overlap: int
) -> tuple[int, np.ndarray] | None:
    """The unposed grid that shares most calibrated pixels (§2.2: grids join in order of overlap)
    and the mask of its pixels that have a ray; None when none shares ``min_overlap`` pixels."""
    calibrated = np.all(np.isfinite(d), axis=1)
    counts = [int(calibrated[matches.grids[k].pixel].sum()) for k in unposed]
    j = int(np.argmax(counts))
    if counts[j] < min_overlap:
        return None
    k = unposed[j]
    return k, calibrated[matches.grids[k].pixel]


def _pose_next_grid(
    matches: GridMatches, obs: Observations, poses: dict[int, np.ndarray], origins: np.ndarray, d: np.ndarray,
    unposed: list[int], min_overlap: int, rms_m: float, rng: np.random.Generator, names: list[str], trace: Trace,
) -> int | None:
    """§2.2 / §3.2: pose the unposed grid that shares most calibrated pixels by RANSAC from their
    rays (``origins`` and directions ``d``, (P, 3) per pixel) and store it in ``poses``; its index,
    or None when no grid shares ``min_overlap`` pixels. The inlier bound is 5 × the current RMS,
    at least 1e-5 of the scene."""
    nxt = _next_grid(matches, d, unposed, min_overlap)
    if nxt is None:
        return None
    k, m = nxt
    g = matches.grids[k]
    scale = scene_size(to_global(obs.select(np.isin(obs.grid, list(poses))), poses))
    pr = ransac_pose(origins[g.pixel[m]], d[g.pixel[m]], g.points3()[m], rng, threshold=max(5.0 * rms_m, 1e-5 * scale))
    poses[k] = pr.T
    trace.stage("generic/pose", grid=names[k], T_ref_grid=pr.T, inliers=int(pr.inliers.sum()), shared=int(m.sum()))
    return k


def relax_to_noncentral(
    matches: GridMatches,
    central: GenericCalibration,
    *,
    iterations: int = 100,
    trace: Trace = NULL_TRACE,
) -> GenericCalibration:
    """§3.2: from a central calibration, fit a free line to every pixel seen by two or more posed
    grids, then run the non-central bundle adjustment (four parameters per ray).

    The camera frame of the central calibration is kept, so both results compare directly.
    """
    names = [g.name for g in matches.grids]
    idx = {n: i for i, n in enumerate(names)}
    poses = {idx[n]: T for n, T in central.poses.items()}
    ref = idx[central.reference]
    n_pix = matches.lattice.size
    obs = Observations.from_matches(matches)
    o = obs.select(np.isin(obs.grid, list(poses)))
    X = to_global(o, poses)
    org, d = fit_lines(o.pixel, X, n_pix, toward=central.directions)
    if not np.any(np.all(np.isfinite(d), axis=1)):
        raise GenericInputError("no pixel is seen by two posed grids; a non-central calibration needs them")
    b = bundle_adjust_generic(obs, poses, ref, n_pix, origins=org, directions=d, max_iterations=iterations,
                              min_points=3, trace=trace, trace_name="generic/bundle-noncentral")
    org, d = _complete_lines(obs, b, n_pix)
    size = scene_size(to_global(obs.select(b.used), b.poses))
    trace.stage("generic/rays-noncentral", origins=org[np.all(np.isfinite(d), axis=1)],
                directions=d[np.all(np.isfinite(d), axis=1)], distances=b.distances)
    return replace(
        central, method="generic-noncentral", poses={names[k]: T for k, T in b.poses.items()}, centre=None,
        origins=org, directions=d, distances=b.distances, rms_m=b.rms_m, scene_size_m=size,
        stages=[*central.stages, {"stage": "noncentral", "grids": len(b.poses), "rms_m": b.rms_m}],
    )


def _complete_lines(obs: Observations, b, n_pix: int) -> tuple[np.ndarray, np.ndarray]:
    """The bundle's lines, plus lines through the pixels seen by exactly two posed grids (fitted
    with the final poses; they fit their two points exactly)."""
    o = obs.select(np.isin(obs.grid, list(b.poses)))
    org2, d2 = fit_lines(o.pixel, to_global(o, b.poses), n_pix)
    have = np.all(np.isfinite(b.directions), axis=1)
    org = np.where(have[:, None], b.origins, org2)
    d = np.where(have[:, None], b.directions, d2)
    if have.any():
        p0 = closest_point_to_lines(b.origins[have], b.directions[have])
        # orient the added lines like their calibrated neighbours: away from the rays' common point
        add = ~have & np.all(np.isfinite(d), axis=1)
        flip = add & (np.einsum("ij,ij->i", np.nan_to_num(org2 - p0), np.nan_to_num(d2)) < 0)
        d[flip] *= -1
        # a ray is a half-line from the camera: start each at its point nearest the camera (the
        # rays' common point), not at its point nearest the reference grid's origin
        org = org + np.einsum("ij,ij->i", p0 - org, d)[:, None] * d
    return org, d


def _pick_triple(matches: GridMatches) -> tuple[int, int, int]:
    masks = np.zeros((len(matches.grids), matches.lattice.size), bool)
    for k, g in enumerate(matches.grids):
        masks[k, g.pixel] = True
    ov = masks.astype(float) @ masks.T.astype(float)
    best = None
    G = len(matches.grids)
    for a in range(G):
        for b in np.argsort(-ov[a])[:6]:
            if b == a:
                continue
            ab = masks[a] & masks[b]
            for c in range(G):
                if c in (a, b):
                    continue
                n = int(np.sum(ab & masks[c]))
                if best is None or n > best[0]:
                    best = (n, a, int(b), c)
    if best is None:
        raise GenericInputError(f"a non-central start needs three grid images, got {G}")
    return best[1], best[2], best[3]


def calibrate_noncentral(
    matches: GridMatches,
    *,
    rng: np.random.Generator | int = 0,
    min_pose_overlap: int = 8,
    bundle_iterations: int = 15,
    final_iterations: int = 100,
    trace: Trace = NULL_TRACE,
) -> GenericCalibration:
    """Non-central generic calibration (§3.1): the three grids sharing most pixels start it by the
    tensors of Table 2; lines for pixels seen twice or more; further grids by the generalised
    3-point pose; the non-central bundle adjustment. For highly non-central cameras (a
    multi-camera rig); slightly non-central ones go central first (:func:`relax_to_noncentral`).
    """
    from .linear_noncentral import linear_noncentral

    rng = np.random.default_rng(rng)
    G = len(matches.grids)
    if G < 3:
        raise GenericInputError(f"non-central generic calibration needs at least 3 grid images, got {G}")
    names = [g.name for g in matches.grids]
    n_pix = matches.lattice.size
    a, b, c = _pick_triple(matches)
    lin = linear_noncentral(matches, a, b, c)
    trace.stage("generic/linear-noncentral", grids=[names[a], names[b], names[c]],
                conditioning=lin.conditioning)
    poses = dict(lin.poses)
    obs = Observations.from_matches(matches)

    def lines_now(poses, toward=None):
        o = obs.select(np.isin(obs.grid, list(poses)))
        return fit_lines(o.pixel, to_global(o, poses), n_pix, toward=toward)

    org, d = lines_now(poses)
    # orient every line the same way as its neighbours: away from the point closest to all lines
    ok = np.all(np.isfinite(d), axis=1)
    if not ok.any():
        raise GenericInputError("no pixel is seen by two of the starting grids")

    def orient(org, d):
        ok = np.all(np.isfinite(d), axis=1)
        p0 = closest_point_to_lines(org[ok], d[ok])
        flip = np.einsum("ij,ij->i", np.nan_to_num(org - p0), np.nan_to_num(d)) < 0
        d[flip] *= -1
        return d

    d = orient(org, d)
    bres = bundle_adjust_generic(obs, poses, a, n_pix, origins=org, directions=d,
                                 max_iterations=bundle_iterations, min_points=3, trace=trace,
                                 trace_name="generic/bundle-noncentral-initial")
    poses, org, d = bres.poses, bres.origins, bres.directions
    stages: list[dict[str, Any]] = [{"stage": "linear-noncentral", "grids": 3, "rms_m": bres.rms_m}]
    unposed = [k for k in range(G) if k not in poses]
    while unposed:
        if trace.cancelled():
            raise Cancelled("generic calibration cancelled while posing grids")
        k = _pose_next_grid(matches, obs, poses, org, d, unposed, min_pose_overlap, bres.rms_m, rng, names, trace)
        if k is None:
            break
        org, d = lines_now(poses, toward=d)
        bres = bundle_adjust_generic(obs, poses, a, n_pix, origins=org, directions=d,
                                     max_iterations=bundle_iterations, min_points=3, trace=trace,
                                     trace_name=f"generic/bundle-noncentral-{len(poses)}")
        poses = bres.poses
        org, d = _complete_lines(obs, bres, n_pix)
        stages.append({"stage": "pose", "grid": names[k], "grids": len(poses), "rms_m": bres.rms_m})
        unposed.remove(k)
    org, d = lines_now(poses, toward=d)
    bres = bundle_adjust_generic(obs, poses, a, n_pix, origins=org, directions=d,
                                 max_iterations=final_iterations, min_points=3, trace=trace,
                                 trace_name="generic/bundle-noncentral-final")
    poses = bres.poses
    org, d = _complete_lines(obs, bres, n_pix)
    det, _ = _handedness(matches.lattice, d)
    if det < 0:
        poses, _, org, d = _reflect(poses, None, org, d)
    X = to_global(obs.select(bres.used), poses)
    size = scene_size(X)
    trace.stage("generic/rays-noncentral", origins=org[np.all(np.isfinite(d), axis=1)],
                directions=d[np.all(np.isfinite(d), axis=1)], grid_points=X, distances=bres.distances)
    return GenericCalibration(
        method="generic-noncentral", image_size=matches.image_size, lattice=matches.lattice,
        reference=names[a], poses={names[k]: T for k, T in poses.items()}, centre=None,
        origins=org, directions=d, distances=bres.distances, rms_m=bres.rms_m, scene_size_m=size,
        unposed=[names[k] for k in unposed], T_cam_ref=_camera_frame(matches.lattice, org, d, None),
        stages=stages,
    )


@dataclass
class AutoResult:
    """What ``generic-auto`` did: the chosen calibration, both candidates (central may be None
    when the central start fails) and the model selection's figures."""

    chosen: GenericCalibration
    central: GenericCalibration | None
    noncentral: GenericCalibration | None
    choice: Any


@dataclass
class ModelChoiceCentralOnly:
    """The choice when no non-central calibration can be fitted (too few pixels seen three times)."""

    model: str = "central"
    axial: bool = False
    F: float = float("nan")
    rank_gap: float = float("nan")

    def as_dict(self) -> dict[str, Any]:
        return {"model": self.model, "axial": self.axial, "F": self.F, "rank_gap": self.rank_gap,
                "note": "no pixel set supports a non-central fit; central kept"}


def calibrate_auto(matches: GridMatches, *, rng: np.random.Generator | int = 0,
                   trace: Trace = NULL_TRACE) -> AutoResult:
    """Central calibration, the non-central one relaxed from it (§3.2), and the model selection of
    §3.3 between them. When the central start fails, or the selection finds the camera
    non-central, the non-central linear start of §3.1 is tried too and the better non-central
    result (lower RMS) is kept."""
    from .selection import F_THRESHOLD, RANK_GAP_THRESHOLD, nested_f_test, select_model, tensor_rank_gap

    try:  # the rank analysis of §3.3 on the three grids sharing most pixels
        gap = tensor_rank_gap(matches, _pick_triple(matches))[0]
    except InputError:
        gap = float("nan")
    trace.stage("generic/rank-analysis", rank_gap=gap)
    central = None
    candidates = []
    try:
        central = calibrate_central(matches, rng=rng, trace=trace)
        candidates.append(relax_to_noncentral(matches, central, trace=trace))
    except InputError as e:  # no central start, or too few pixels seen three times to relax it
        trace.stage("generic/central-or-relaxed-failed", message=str(e))
    if (not candidates or gap > RANK_GAP_THRESHOLD
            or nested_f_test(matches, central, candidates[0])["F"] > F_THRESHOLD):
        try:
            candidates.append(calibrate_noncentral(matches, rng=rng, trace=trace))
        except InputError as e:
            if central is None and not candidates:
                raise
            trace.stage("generic/noncentral-linear-failed", message=str(e))
    if not candidates:
        # nothing non-central can be fitted: the central calibration is the answer
        choice = ModelChoiceCentralOnly(rank_gap=gap)
        return AutoResult(central, central, None, choice)
    nc = min(candidates, key=lambda c: c.rms_percent)
    choice = select_model(matches, central, nc, rank_gap=gap)
    chosen = nc if choice.model == "non-central" else central
    trace.stage("generic/model-selection", **{k: v for k, v in choice.as_dict().items() if not isinstance(v, str)})
    return AutoResult(chosen, central, nc, choice)
