"""The rig calibration on the simulated turntable rig: the σ it reports are honest over 20 seeds.

The corners are the exact projections of the simulated board through the true models, with
Gaussian noise of 0.2 px, at the poses of the demo's turntable sweep — the geometry of
``rigcal demo`` without the rendering (rendered sessions are measured in ``make bench``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigcal.calib.geometry import transform_points
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.drivers.sim.world import turntable_stereo_world

NOISE_PX = 0.2
SEEDS = 20
PARAMS = ("fx", "fy", "cx", "cy")


@dataclass
class Det:
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray


def observe(world, rng: np.random.Generator) -> dict[str, dict[int, Det]]:
    ids, P = world.target.corners()
    start, stop, step = world.sweep_range_deg
    dets: dict[str, dict[int, Det]] = {c: {} for c in world.cameras}
    for v, A in enumerate(np.arange(start, stop + step / 2, step)):
        for cam, (model, _) in world.cameras.items():
            q = model.project(transform_points(world.T_cam_board(cam, A), P))
            w, h = model.image_size
            ok = np.all(np.isfinite(q), axis=1) & (q[:, 0] > 0) & (q[:, 0] < w - 1) & (q[:, 1] > 0) & (q[:, 1] < h - 1)
            dets[cam][v] = Det(ids[ok], q[ok] + rng.normal(0.0, NOISE_PX, (int(ok.sum()), 2)), P[ok])
    return dets


def test_reported_sigma_is_honest_over_seeds():
    world = turntable_stereo_world()
    sizes = {c: m.image_size for c, (m, _) in world.cameras.items()}
    z = {c: [] for c in world.cameras}
    for seed in range(SEEDS):
        cal = calibrate_rig(observe(world, np.random.default_rng(seed)), sizes, CalibrationOptions(outliers="keep"))
        for cam, (true_model, _) in world.cameras.items():
            est = cal.cameras[cam]
            err = np.array([est.model.param(p) - true_model.param(p) for p in PARAMS])
            sig = np.array([est.sigma[p] for p in PARAMS])
            z[cam].append(err / sig)
    for cam, zs in z.items():
        zs = np.array(zs)  # (seeds, 4)
        assert np.mean(np.abs(zs) <= 3.0) >= 0.97, (cam, zs)
        # pooled over the four intrinsics (80 values: the band holds for an honest σ with
        # probability > 0.999); each parameter alone (20 values) within a wider band
        assert 0.7 < zs.std() < 1.4, (cam, zs.std())
        spread = zs.std(axis=0)
        assert np.all((spread > 0.5) & (spread < 1.6)), (cam, dict(zip(PARAMS, spread)))
