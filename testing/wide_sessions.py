"""Wide-angle (190–220°) mono and stereo views for the tests and benches: exact corners with
noise, or rendered frames written to an image folder (``drivers/sim/wide_lens.py``), with the
truth they came from."""

from __future__ import annotations

import numpy as np

from rigcal.calib.detect import Detection
from rigcal.calib.targets import load_target
from rigcal.drivers.sim.wide_lens import (
    WIDE_TARGET,
    WideTruth,
    camera_pose,
    exact_corners,
    wide_rig,
)
from rigcal.drivers.sim.wide_lens import write_wide_frames as write_wide_images

__all__ = ["WIDE_TARGET", "WideTruth", "wide_corner_views", "wide_rig", "write_wide_images"]


def wide_corner_views(kind: str, n_views: int = 24, *, stereo: bool = False, seed: int = 0, noise_px: float = 0.05,
                      fov_deg: float = 200.0, rim: str = "circle") -> tuple[
                          WideTruth, dict[str, dict[str, Detection]], dict[str, tuple[int, int]]]:
    """(truth, detections[cam][view], image sizes) of exact corners plus N(0, noise_px²) per coordinate;
    corners outside the field of view or on the board's back are not seen."""
    truth = wide_rig(kind, n_views, stereo=stereo, seed=seed, fov_deg=fov_deg, rim=rim)
    ids, P = load_target(WIDE_TARGET).corners()
    rng = np.random.default_rng(10_000 + seed)
    dets: dict[str, dict[str, Detection]] = {}
    for cam, model in truth.models.items():
        dets[cam] = {}
        for k, T in enumerate(truth.T_rig_board):
            ok, q = exact_corners(model, camera_pose(truth.T_rig_cam[cam], T), P, fov_deg, noise_px, rng)
            dets[cam][f"{k:02d}"] = Detection(ids[ok], q, P[ok])
    return truth, dets, {c: m.image_size for c, m in truth.models.items()}


def assert_within_sigma(params: dict, sigma: dict, truth_model, z_limit: float, fixed: tuple[str, ...] = ()) -> None:
    """Every estimated parameter within ``z_limit`` of its σ from ``truth_model``'s value (names
    as the model's); a ``fixed`` parameter exactly at the truth."""
    for n, v in params.items():
        if n in fixed:
            assert v == truth_model.param(n)
            continue
        z = (v - truth_model.param(n)) / sigma[n]
        assert abs(z) < z_limit, f"{n}: {v} vs truth {truth_model.param(n)} ({z:+.2f} σ)"
