"""Simulated turntable sweeps with exact truth and no rendering: the simulated rig's exact
projections plus Gaussian noise, for the validation, comparison and uncertainty tests."""

from __future__ import annotations

import math

import numpy as np

from rigcal.calib.detect import Detection
from rigcal.drivers.sim.world import turntable_stereo_world

PINHOLE = ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2", "k3"]})
FISHEYE = ("kannala-brandt", {})


def true_angles(commanded: np.ndarray, step_error_deg: float) -> np.ndarray:
    """The angles a stage reaches that over-travels every move by ``step_error_deg`` (from home 0),
    as ``drivers/sim/turntable.py`` moves."""
    out, true, rep = [], 0.0, 0.0
    for c in commanded:
        delta = c - rep
        true += delta + (math.copysign(step_error_deg, delta) if delta else 0.0)
        rep = c
        out.append(true)
    return np.array(out)


def synthetic_sweep(model: str = "pinhole", *, step_deg: float = 5.0, step_error_deg: float = 0.0,
                    noise_px: float = 0.05, seed: int = 0, sweep_deg: tuple[float, float] | None = None):
    """(world, detections[cam][view], sizes, commanded {view: rad}) of a simulated turntable sweep.

    The arguments are in degrees, as a person writes a plan; the commanded angles come back in
    radians, as ``calib`` takes them.

    The default noise, 0.05 px per coordinate, is about what the detector leaves on the
    rendered frames of ``rigcal demo`` (RMS 0.06 px). ``sweep_deg`` (start, stop) widens the
    world's sweep; corners outside the image are dropped, and views where the board turns more
    than 70° from the camera are empty, as a detector would find them."""
    world = turntable_stereo_world(model=model, seed=seed)
    start, stop, _ = world.sweep_range_deg if sweep_deg is None else (*sweep_deg, None)
    commanded = np.arange(start, stop + 1e-9, step_deg)
    angles = true_angles(commanded, step_error_deg)
    ids, p_board = world.target.corners()
    rng = np.random.default_rng(seed)
    detections: dict[str, dict[str, Detection]] = {}
    sizes = {}
    for cam, (m, _) in world.cameras.items():
        sizes[cam] = tuple(m.image_size)
        detections[cam] = {}
        for k, a in enumerate(angles):
            T = world.T_cam_board(cam, a)
            p = p_board @ T[:3, :3].T + T[:3, 3]
            q = m.project(p) + rng.normal(0.0, noise_px, (len(p), 2))
            w, h = m.image_size
            ok = (q[:, 0] > 5) & (q[:, 0] < w - 6) & (q[:, 1] > 5) & (q[:, 1] < h - 6) & (p[:, 2] > 0)
            centre = p.mean(axis=0)
            if abs(T[:3, 2] @ centre) < math.cos(math.radians(70)) * np.linalg.norm(centre):
                ok[:] = False
            detections[cam][str(k)] = Detection(ids[ok], q[ok], p_board[ok])
    return world, detections, sizes, {str(k): math.radians(c) for k, c in enumerate(commanded)}
