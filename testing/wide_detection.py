"""Chessboard views rendered through a 200° fisheye, and how well each detector finds their corners.

The lens is a circular-fisheye Kannala–Brandt camera (640 x 640, the 100° rays on a circle of
0.94 x half the image side, the field stop there) and the board a 10x7 chessboard of 30 mm
squares spanning 50° of the view, facing the camera from ``angle_deg`` off the optical axis,
tilted and rolled a little. Frames come from ``drivers/sim/render.py`` with optical blur
:data:`BLUR_PX` and read noise :data:`READ_NOISE`; the truth of a corner is the lens's
projection of the board point at the view's pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rigcal.calib.detect import detect
from rigcal.calib.geometry import make_T, rotation_from_rvec, transform_points
from rigcal.calib.models.kannala_brandt import KannalaBrandt
from rigcal.calib.targets import ChessboardTarget, load_target
from rigcal.drivers.sim.generic_cameras import FieldStop
from rigcal.drivers.sim.render import RayTable, render

TARGET = "chessboard:10x7:0.030"
SIZE = (640, 640)
FOV_DEG = 200.0
#: the Kannala–Brandt shape of the lens (the focal length follows from the field of view)
SHAPE = (0.021, -0.0043, 0.0011, -0.00012)
BOARD_SPAN_DEG = 50.0
BLUR_PX = 0.6
READ_NOISE = 2.0
DETECTORS = ("auto", "sb", "classic")


def lens() -> KannalaBrandt:
    """The 200° lens: the ray at 100° off axis lands 0.94 x 320 px from the principal point."""
    k = np.array(SHAPE)
    th = np.radians(FOV_DEG / 2)
    theta_d = th * (1 + k[0] * th**2 + k[1] * th**4 + k[2] * th**6 + k[3] * th**8)
    f = 0.94 * 0.5 * min(SIZE) / theta_d
    return KannalaBrandt(SIZE, np.array([f, 1.0015 * f, (SIZE[0] - 1) / 2 + 3.2, (SIZE[1] - 1) / 2 - 2.1, *k]))


def board_pose(target: ChessboardTarget, angle_deg: float, azimuth_deg: float, tilt: tuple[float, float],
               roll: float) -> np.ndarray:
    """T_cam_board (4, 4): the board centre ``angle_deg`` off the axis towards ``azimuth_deg``,
    at the distance where it spans BOARD_SPAN_DEG, facing the camera, then turned by the
    rotation vector (tilt_x, tilt_y, roll) (radians) in its own frame."""
    w, h = target.size_m()
    distance = 0.5 * max(w, h) / np.tan(np.radians(BOARD_SPAN_DEG / 2))
    a, b = np.radians(angle_deg), np.radians(azimuth_deg)
    z = np.array([np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), np.cos(a)])
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ rotation_from_rvec(np.array([tilt[0], tilt[1], roll]))
    return make_T(R, distance * z - R @ np.array([w / 2, h / 2, 0.0]))


@dataclass
class WideView:
    """One rendered frame (H, W) uint8, its pose T_cam_board (4, 4) and its angle off axis (degrees)."""

    image: np.ndarray
    T_cam_board: np.ndarray
    angle_deg: float


def render_views(angles_deg: tuple[float, ...], seed: int = 3) -> tuple[KannalaBrandt, ChessboardTarget,
                                                                           list[WideView]]:
    """(lens, target, views): one view per angle, azimuths spread round the axis."""
    model = lens()
    target = load_target(TARGET)
    assert isinstance(target, ChessboardTarget)
    rays = RayTable.for_model(FieldStop(model, np.radians(FOV_DEG / 2)), supersample=2, method="unproject")
    texture = target.texture(px_per_m=6000.0)
    rng = np.random.default_rng(seed)
    views = []
    for i, angle in enumerate(angles_deg):
        T = board_pose(target, angle, 137.5 * i, tuple(rng.uniform(-0.3, 0.3, 2)), float(rng.uniform(-0.5, 0.5)))
        image = render(rays, T, texture, blur_sigma_px=BLUR_PX, noise_sigma=READ_NOISE, rng=rng)
        views.append(WideView(image, T, float(angle)))
    return model, target, views


@dataclass
class DetectorFigures:
    """How one detector did on the views: corners found / visible, errors against the truth (px),
    the corners its grid check rejected, and its detection time (s) over all views."""

    method: str
    found: int
    visible: int
    errors: np.ndarray
    rejected: int
    seconds: float

    @property
    def recall(self) -> float:
        return self.found / self.visible

    @property
    def median_px(self) -> float:
        return float(np.median(self.errors)) if self.errors.size else float("nan")

    @property
    def p95_px(self) -> float:
        return float(np.percentile(self.errors, 95)) if self.errors.size else float("nan")


def detector_figures(model: KannalaBrandt, target: ChessboardTarget, views: list[WideView],
                     method: str) -> DetectorFigures:
    """Run ``detect(method=...)`` on every view and compare with the truth projection."""
    _, P = target.corners()
    found = visible = rejected = 0
    errors = []
    seconds = 0.0
    w, h = model.image_size
    for v in views:
        truth = model.project(transform_points(v.T_cam_board, P))
        inside = np.all(np.isfinite(truth), axis=1) & (truth[:, 0] >= 0) & (truth[:, 0] <= w - 1) \
            & (truth[:, 1] >= 0) & (truth[:, 1] <= h - 1)
        visible += int(inside.sum())
        t0 = time.perf_counter()
        d = detect(target, v.image, method=method)
        seconds += time.perf_counter() - t0
        found += len(d)
        rejected += int(d.rejected.size)
        if len(d):
            errors.append(np.linalg.norm(d.q - model.project(transform_points(v.T_cam_board, d.p_board)), axis=1))
    return DetectorFigures(method, found, visible, np.concatenate(errors) if errors else np.zeros(0), rejected,
                           seconds)
