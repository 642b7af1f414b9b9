"""Shared inputs of the stereo and hand-eye tests: the simulated rig's exact corners, and the
detections of the OpenCV stereo sample (13 pairs, 9x6 corners, 30 mm squares)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from rigcal.calib.geometry import invert_T, make_T, rotation_from_rvec, transform_points
from rigcal.drivers.sim.world import turntable_stereo_world

NOISE_PX = 0.2


@dataclass
class Det:
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])


class SimRig:
    """The simulated stereo head of ``rigcal demo`` and exact, noisy corner observations of it."""

    def __init__(self, model: str = "pinhole") -> None:
        self.world = turntable_stereo_world(model)
        self.ids, self.P = self.world.target.corners()
        self.centre = np.r_[self.P[:, :2].mean(axis=0), 0.0]
        self.sizes = {c: m.image_size for c, (m, _) in self.world.cameras.items()}

    def truth_T_c1_c0(self) -> np.ndarray:
        (_, T0), (_, T1) = self.world.cameras.values()
        return invert_T(T1) @ T0

    def free_poses(self, rng: np.random.Generator, n: int, tilt: float = 0.8) -> list[np.ndarray]:
        """``n`` board poses T_rig_board in front of the head, tilted up to ``tilt`` rad about x and y."""
        out = []
        for _ in range(n):
            R = rotation_from_rvec([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-0.3, 0.3)])
            c = np.r_[rng.uniform(-0.05, 0.15), rng.uniform(-0.08, 0.08), rng.uniform(0.4, 0.7)]
            out.append(make_T(R, c - R @ self.centre))
        return out

    def observe(self, T_rig_boards, rng, *, offset: int = 0, noise: float = NOISE_PX, dets=None):
        """Corners of each pose in each camera (inside the image), with Gaussian pixel noise."""
        dets = dets if dets is not None else {c: {} for c in self.world.cameras}
        for v, Trb in enumerate(T_rig_boards):
            for cam, (model, Trc) in self.world.cameras.items():
                q = model.project(transform_points(invert_T(Trc) @ Trb, self.P))
                w, h = model.image_size
                ok = np.all(np.isfinite(q), axis=1) & (q[:, 0] > 0) & (q[:, 0] < w - 1) & (q[:, 1] > 0) & (
                    q[:, 1] < h - 1)
                if ok.sum() >= 6:
                    dets[cam][v + offset] = Det(self.ids[ok], q[ok] + rng.normal(0.0, noise, (int(ok.sum()), 2)),
                                                self.P[ok])
        return dets


@pytest.fixture(scope="session")
def sim_rig() -> SimRig:
    return SimRig("pinhole")


@pytest.fixture(scope="session")
def sim_fisheye_rig() -> SimRig:
    return SimRig("fisheye")


@pytest.fixture(scope="session")
def chessboard(shared_data: Path):
    """(detections, sizes) of the OpenCV stereo sample with the classic detector."""
    from rigcal.app.capture.detections import detect_views, find_images
    from rigcal.calib.targets import load_target

    folder = shared_data / "opencv_stereo_chessboard_9x6"
    views = find_images(str(folder), "left*.jpg", "right*.jpg")
    return detect_views(load_target("chessboard:10x7:0.030"), views, method="classic") + (folder,)
