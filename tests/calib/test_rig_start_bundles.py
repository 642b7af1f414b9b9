"""A rig's per-camera bundles are only the joint bundle's start: they stop early and skip σ, and the
joint bundle still reaches the optimum it reaches from fully converged starts."""

from __future__ import annotations

import numpy as np
import pytest

import rigcal.calib.rig_from_boards as rfb
from rigcal.calib.geometry import T_from_rvec_tvec, invert_T, transform_points
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig

SIZE = (1280, 800)


class _Det:
    def __init__(self, q: np.ndarray, p: np.ndarray) -> None:
        self.ids, self.q, self.p_board = np.arange(p.shape[0]), q, p


def _pairs(n: int = 12, seed: int = 3) -> dict[str, dict[int, _Det]]:
    """n views of a 9 × 6 board (30 mm) by two cameras 120 mm apart, 0.3 px noise."""
    rng = np.random.default_rng(seed)
    m = PinholeOpenCV.from_values(SIZE, dict(fx=1000.0, fy=1003.0, cx=641.0, cy=398.5, k1=-0.21, k2=0.09,
                                             p1=0.0008, p2=-0.0004, k3=0.0))
    T_rig_cam1 = T_from_rvec_tvec(np.r_[0.01, -0.04, 0.005], np.r_[0.12, 0.002, -0.001])
    gx, gy = np.meshgrid(np.arange(9), np.arange(6))
    P = np.c_[gx.ravel() * 0.03, gy.ravel() * 0.03, np.zeros(gx.size)]
    out: dict[str, dict[int, _Det]] = {"cam0": {}, "cam1": {}}
    while len(out["cam0"]) < n:
        T = T_from_rvec_tvec(rng.normal(0.0, 0.3, 3), np.zeros(3))
        z = rng.uniform(0.6, 0.9)
        T[:3, 3] = -T[:3, :3] @ P.mean(axis=0) + np.r_[0.06 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), z]
        qs = [m.project(transform_points(Tc, P)) for Tc in (T, invert_T(T_rig_cam1) @ T)]
        if not all(np.all((q > 0) & (q < np.array(SIZE) - 1)) for q in qs):
            continue
        v = len(out["cam0"])
        for c, q in zip(out, qs):
            out[c][v] = _Det(q + rng.normal(0.0, 0.3, q.shape), P)
    return out


OPTS = CalibrationOptions(model_options={"distortion": ["k1", "k2", "p1", "p2"]}, outliers="keep")


def _params(cal) -> np.ndarray:
    return np.r_[cal.cameras["cam0"].model.params, cal.cameras["cam1"].model.params,
                 cal.cameras["cam1"].T_rig_cam[:3].ravel()]


def test_rig_start_bundles_skip_sigma_and_stop_early(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[dict] = []
    real = rfb.bundle_adjust

    def spy(*args, **kwargs):
        calls.append({"cameras": len(args[0]), **kwargs})
        return real(*args, **kwargs)

    monkeypatch.setattr(rfb, "bundle_adjust", spy)
    calibrate_rig(_pairs(), {"cam0": SIZE, "cam1": SIZE}, OPTS)
    starts = [c for c in calls if c["cameras"] == 1]
    joint = [c for c in calls if c["cameras"] == 2]
    assert len(starts) == 2 and len(joint) == 1
    assert all(c["covariance"] is False and c["ftol"] == rfb.RIG_START_FTOL > 1e-15 for c in starts)
    assert joint[0].get("covariance", True) is True and joint[0].get("ftol", 1e-15) == 1e-15


def test_rig_optimum_does_not_depend_on_how_far_the_starts_iterate(monkeypatch: pytest.MonkeyPatch) -> None:
    dets = _pairs()
    fast = calibrate_rig(dets, {"cam0": SIZE, "cam1": SIZE}, OPTS)
    monkeypatch.setattr(rfb, "RIG_START_FTOL", 1e-15)
    full = calibrate_rig(dets, {"cam0": SIZE, "cam1": SIZE}, OPTS)
    a, b = _params(fast), _params(full)
    # the same optimum to 1e-6 relative (translations against 1 mm, the rest against its size)
    assert np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-3)) < 1e-6
    for c in ("cam0", "cam1"):
        s_fast, s_full = fast.cameras[c].sigma, full.cameras[c].sigma
        assert all(np.isfinite(s_fast[k]) and abs(s_fast[k] - s_full[k]) <= 1e-6 * s_full[k] for k in s_full)
