"""Simulated grid images for generic calibration: grid poses around a camera and the exact
dense pixel-to-grid maps (seed 002 §4: "in simulation also from the exact dense maps").

A camera here is anything with ``image_size`` and ``unproject(q) -> (origins, directions)``
(a calib camera model or a ray provider of ``drivers/sim/catadioptric.py`` and
``drivers/sim/multicam.py``). The grid point matched to a lattice pixel is where the pixel's
ray meets the grid plane; image noise of ``noise_px`` moves the pixel whose ray is cast, so the
match carries exactly the error a detector with that pixel noise would give.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rigcal.calib.generic.matches import GridMatches, GridView, Lattice
from rigcal.calib.geometry import rotation_about_axis


def radial_over_tangential(cam: Any, q: np.ndarray, centre: tuple[float, float], step_px: float = 0.5) -> np.ndarray:
    """The angle a camera's ray turns per pixel radially (away from ``centre``, pixels) over the
    angle it turns per pixel tangentially, at pixels ``q`` (N, 2), by steps of ``step_px``
    (N,; 1 where the view is spread evenly; NaN where a pixel has no ray). At ``centre`` itself
    any direction is radial."""
    q = np.asarray(q, float).reshape(-1, 2)
    rel = q - np.asarray(centre, float)
    r = np.linalg.norm(rel, axis=1)
    u = np.where(r[:, None] > 0, rel / np.where(r > 0, r, 1.0)[:, None], [1.0, 0.0])
    _, d0 = cam.unproject(q)
    _, d_rad = cam.unproject(q + step_px * u)
    _, d_tan = cam.unproject(q + step_px * u[:, ::-1] * [-1.0, 1.0])
    with np.errstate(invalid="ignore", divide="ignore"):
        a_rad = np.arccos(np.clip(np.einsum("ij,ij->i", d0, d_rad), -1, 1))
        a_tan = np.arccos(np.clip(np.einsum("ij,ij->i", d0, d_tan), -1, 1))
        return a_rad / a_tan


@dataclass(frozen=True)
class GridScene:
    """Grid poses ``T_cam_grid`` (4x4 each) and grid sizes (width, height) in metres; a grid's
    points cover ``[0, width] x [0, height]`` on its z = 0 plane."""

    T_cam_grid: list[np.ndarray]
    sizes: list[tuple[float, float]]


def _frame_facing(direction: np.ndarray, tilt: float, tilt_azimuth: float, spin: float) -> np.ndarray:
    """Rotation whose z axis points back along ``direction`` (the grid faces the camera),
    tilted by ``tilt`` rad about an in-plane axis at ``tilt_azimuth``, spun by ``spin``."""
    z = -direction / np.linalg.norm(direction)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    axis = R @ np.array([np.cos(tilt_azimuth), np.sin(tilt_azimuth), 0.0])
    return rotation_about_axis(axis, tilt) @ R @ rotation_about_axis(np.array([0.0, 0.0, 1.0]), spin)


def grids_around(
    camera: Any,
    targets_px: np.ndarray,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.4, 0.9),
    size_rad: tuple[float, float] = (0.6, 1.0),
    max_tilt_rad: float = 0.6,
    aspect: float = 0.75,
) -> GridScene:
    """One grid per target pixel (K, 2): centred on the pixel's ray at a random distance, seen
    under a random angular size (radians across), tilted up to ``max_tilt_rad``."""
    o, d = camera.unproject(np.asarray(targets_px, dtype=float))
    T_list, sizes = [], []
    for k in range(targets_px.shape[0]):
        if not np.all(np.isfinite(d[k])):
            raise ValueError(f"target pixel {targets_px[k]} has no ray in this camera")
        D = rng.uniform(*distance_m)
        width = 2 * D * np.tan(0.5 * rng.uniform(*size_rad))
        height = aspect * width
        R = _frame_facing(d[k], rng.uniform(0.15, max_tilt_rad), rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi))
        centre = o[k] + D * d[k] / np.linalg.norm(d[k])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = centre - R @ np.array([0.5 * width, 0.5 * height, 0.0])
        T_list.append(T)
        sizes.append((float(width), float(height)))
    return GridScene(T_list, sizes)


def exact_matches(
    camera: Any,
    lattice: Lattice,
    scene: GridScene,
    *,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
    names: list[str] | None = None,
    min_pixels: int = 1,
) -> GridMatches:
    """The exact pixel-to-grid matches of every grid of ``scene`` on ``lattice``.

    A lattice pixel is matched to a grid when its ray (of the pixel moved by N(0, noise_px²)
    per coordinate) meets the grid's rectangle in front of the camera. Grids matching fewer
    than ``min_pixels`` pixels are left out.
    """
    q = lattice.pixels()
    rng = rng if rng is not None else np.random.default_rng(0)
    grids = []
    for k, (T, (W, H)) in enumerate(zip(scene.T_cam_grid, scene.sizes)):
        qn = q + rng.normal(0.0, noise_px, q.shape) if noise_px > 0 else q
        o, d = camera.unproject(qn)
        R, t = T[:3, :3], T[:3, 3]
        og = (o - t) @ R  # R^T (o - t), row-wise
        dg = d @ R
        with np.errstate(invalid="ignore", divide="ignore"):
            lam = -og[:, 2] / dg[:, 2]
            p = og[:, :2] + lam[:, None] * dg[:, :2]
        ok = np.isfinite(lam) & (lam > 0) & np.all(np.isfinite(p), axis=1)
        ok &= (p[:, 0] >= 0) & (p[:, 0] <= W) & (p[:, 1] >= 0) & (p[:, 1] <= H)
        idx = np.flatnonzero(ok)
        if idx.size >= min_pixels:
            grids.append(GridView(names[k] if names else f"grid{k:02d}", idx, p[idx]))
    return GridMatches(tuple(int(v) for v in camera.image_size), lattice, grids)


def covering_targets(camera: Any, n_grids: int, rng: np.random.Generator, *, initial: int = 5,
                     step_px: float = 8.0) -> np.ndarray:
    """Target pixels (n_grids, 2) for :func:`grids_around` covering the camera's image.

    The first ``initial`` targets cluster where the multi-grid linear step starts (the valid
    pixel nearest the middle of the valid area); the others are spread by farthest-point
    sampling over the pixels that have rays and chained by nearest neighbours from there, so
    that each new grid overlaps grids before it (the report collects images in succession).
    """
    lat = Lattice.covering(camera.image_size, step_px)
    q = lat.pixels()
    _, d = camera.unproject(q)
    q = q[np.all(np.isfinite(d), axis=1)]
    if q.shape[0] == 0:
        raise ValueError(f"{getattr(camera, 'name', 'camera')}: no pixel has a ray")
    mid = np.median(q, axis=0)
    start = q[np.argmin(np.sum((q - mid) ** 2, axis=1))]
    w, h = camera.image_size
    jitter = 0.04 * min(w, h)
    targets = [start + rng.uniform(-jitter, jitter, 2) for _ in range(min(initial, n_grids))]
    rest = n_grids - len(targets)
    if rest > 0:
        chosen = [start]
        dist = np.sum((q - start) ** 2, axis=1)
        for _ in range(rest):
            i = int(np.argmax(dist))
            chosen.append(q[i])
            dist = np.minimum(dist, np.sum((q - q[i]) ** 2, axis=1))
        pts = chosen[1:]
        order = []
        cur = start
        while pts:
            j = int(np.argmin([np.sum((p - cur) ** 2) for p in pts]))
            cur = pts.pop(j)
            order.append(cur)
        targets.extend(order)
    out = np.array(targets)
    # keep targets on pixels with rays (the jitter may leave the valid area)
    _, dt = camera.unproject(out)
    bad = ~np.all(np.isfinite(dt), axis=1)
    out[bad] = start
    return out


def rig_scene(rig: Any, n_grids: int, rng: np.random.Generator, *, distance_m: float = 1.0,
              size_m: tuple[float, float] = (1.2, 0.9)) -> GridScene:
    """Grids that every camera of a converging rig sees at once (seed 002 Figure 8): centred near
    the convergence point ``distance_m`` ahead, facing the rig, tilted up to about 0.5 rad."""
    Ts, sizes = [], []
    for k in range(n_grids):
        R = (rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi + rng.uniform(-0.5, 0.5))
             @ rotation_about_axis(np.array([0.0, 1.0, 0.0]), rng.uniform(-0.5, 0.5)))
        W, H = size_m
        c = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), distance_m + 0.2 * k])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ np.array([W / 2, H / 2, 0.0])
        Ts.append(T)
        sizes.append((W, H))
    return GridScene(Ts, sizes)


def turntable_scene(camera: Any, n_positions: int, step_deg: float, *, distance_m: float = 0.45,
                    radius_m: float = 0.12, size_m: tuple[float, float] = (0.3, 0.225),
                    axis_tilt_rad: float = 0.3, start_deg: float = 0.0,
                    look_px: np.ndarray | None = None) -> tuple[GridScene, np.ndarray]:
    """A grid on a turntable before the camera (seed 002 §5, Figure 7): the axis stands
    ``distance_m`` along the ray of pixel ``look_px`` (default the image centre), tilted by
    ``axis_tilt_rad`` towards the camera; the grid stands ``radius_m`` off the axis, facing
    outwards. Returns the scene and the commanded angles (degrees)."""
    w, h = camera.image_size
    look = np.array([[(w - 1) / 2, (h - 1) / 2]]) if look_px is None else np.asarray(look_px, float).reshape(1, 2)
    o, d = camera.unproject(look)
    centre = o[0] + distance_m * d[0] / np.linalg.norm(d[0])
    z = -d[0] / np.linalg.norm(d[0])
    up = np.array([0.0, -1.0, 0.0])
    up = up - (up @ z) * z
    up /= np.linalg.norm(up)
    axis = rotation_about_axis(np.cross(up, z), axis_tilt_rad) @ up
    angles = start_deg + step_deg * np.arange(n_positions)
    # the grid at angle 0: radius_m from the axis towards the camera, facing it, upright along the axis
    out = np.cross(axis, np.cross(z, axis))
    out /= np.linalg.norm(out)
    x = np.cross(axis, out)
    R0 = np.column_stack([x, -axis, out])  # grid x along the turn, y down the axis, z towards the camera
    Ts = []
    for a in angles:
        Ra = rotation_about_axis(axis, np.radians(a))
        R = Ra @ R0
        c = centre + Ra @ (radius_m * out)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ np.array([0.5 * size_m[0], 0.5 * size_m[1], 0.0])
        Ts.append(T)
    return GridScene(Ts, [size_m] * n_positions), angles
