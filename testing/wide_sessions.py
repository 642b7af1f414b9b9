"""Wide-angle (200°) mono and stereo views for the tests and benches: exact corners with noise,
or rendered frames written to an image folder, with the truth they came from.

The lenses and scenes are ``drivers/sim/wide_lens.py``'s; the board is a 10x7 chessboard of
30 mm squares (9x6 inner corners, an odd row count, so no view is ambiguous under a 180° turn).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rigcal.calib.detect import Detection
from rigcal.calib.geometry import make_T, rotation_about_axis
from rigcal.calib.models.base import CameraModel
from rigcal.calib.targets import load_target
from rigcal.drivers.sim.render import RayTable, render
from rigcal.drivers.sim.wide_lens import (
    board_scene,
    camera_pose,
    exact_corners,
    stereo_pair,
    wide_lens,
    with_field_stop,
)

WIDE_TARGET = "chessboard:10x7:0.030"
#: what the renderer adds to a frame: optical blur (px) and read noise (grey levels)
BLUR_PX = 0.6
READ_NOISE = 2.0


@dataclass
class WideTruth:
    """The simulated rig: ``models[cam]``, ``T_rig_cam[cam]`` (4, 4) (cam0 is the rig frame),
    ``T_rig_board`` (4, 4) per view in view order, the lens's field of view (degrees)."""

    models: dict[str, CameraModel]
    T_rig_cam: dict[str, np.ndarray]
    T_rig_board: list[np.ndarray]
    fov_deg: float


def wide_rig(kind: str, n_views: int, *, stereo: bool = False, seed: int = 0, fov_deg: float = 200.0,
             rim: str = "circle", image_size: tuple[int, int] = (640, 640), reach: float = 0.9,
             whole: bool = False, shape: dict[str, float] | None = None) -> WideTruth:
    """A ``kind`` lens (or two, 12 cm apart) and ``n_views`` board poses spread over its image
    (``drivers/sim/wide_lens.py``: ``rim`` circular or full-frame, board centres out to ``reach``
    of the rim; ``whole``: each board moved inwards until the first camera sees all of it; ``shape``:
    lens shape terms other than the kind's usual ones, :func:`~rigcal.drivers.sim.wide_lens.wide_lens`)."""
    rng = np.random.default_rng(seed)
    models = {"cam0": wide_lens(kind, image_size, fov_deg, rim=rim, shape=shape)}
    T_rig_cam = {"cam0": np.eye(4)}
    if stereo:
        models["cam1"] = wide_lens(kind, image_size, fov_deg, rim=rim, centre_offset_px=(-2.4, 1.7), aspect=0.9991,
                                   shape=shape)
        T_rig_cam["cam1"] = stereo_pair()
    target = load_target(WIDE_TARGET)
    scene = board_scene(models["cam0"], target.size_m(), n_views, rng, fov_deg=fov_deg, reach=reach,
                        whole=target.corners()[1] if whole else None)
    return WideTruth(models, T_rig_cam, scene.T_cam_board, fov_deg)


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


def write_wide_images(folder: Path, kind: str = "kannala-brandt", n_views: int = 20, *, stereo: bool = False,
                      seed: int = 0, foreign_view: bool = False, fov_deg: float = 200.0, rim: str = "circle",
                      reach: float = 0.95, shape: dict[str, float] | None = None,
                      image_size: tuple[int, int] = (640, 640)) -> WideTruth:
    """Render ``n_views`` frames per camera into ``folder`` (``view07.png``; stereo ``left07.png``
    and ``right07.png``) and return the truth. Board centres reach ``reach`` of the rim, each board
    moved inwards until the first camera sees all of it (the chessboard detector needs the whole
    board), so that boards line the rim and their corners reach past 90°. ``foreign_view``: one
    more frame, ``view99.png`` (``left99``/``right99``), of the board filling the frame of a 35°
    pinhole camera — another camera's frame in the folder, which no wide lens explains."""
    from rigcal.calib.models.pinhole import PinholeOpenCV

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    truth = wide_rig(kind, n_views, stereo=stereo, seed=seed, fov_deg=fov_deg, rim=rim, reach=reach, whole=True,
                     shape=shape, image_size=image_size)
    target = load_target(WIDE_TARGET)
    texture = target.texture(px_per_m=3000.0)
    rng = np.random.default_rng(20_000 + seed)
    names = {"cam0": "left", "cam1": "right"} if stereo else {"cam0": "view"}
    for cam, model in truth.models.items():
        rays = RayTable.for_model(with_field_stop(model, fov_deg), supersample=2, method="unproject")
        for k, T in enumerate(truth.T_rig_board):
            img = render(rays, camera_pose(truth.T_rig_cam[cam], T), texture, blur_sigma_px=BLUR_PX,
                         noise_sigma=READ_NOISE, rng=rng)
            cv2.imwrite(str(folder / f"{names[cam]}{k:02d}.png"), img)
    if foreign_view:
        w, h = truth.models["cam0"].image_size
        pinhole = PinholeOpenCV.from_values((w, h), dict(fx=1.6 * w, fy=1.6 * w, cx=(w - 1) / 2, cy=(h - 1) / 2,
                                                         k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0))
        rays = RayTable.for_model(pinhole, supersample=2)
        bw, bh = target.size_m()
        T = make_T(rotation_about_axis(np.array([0.0, 1.0, 0.0]), np.radians(20.0)), np.zeros(3))
        T[:3, 3] = -T[:3, :3] @ np.array([0.5 * bw, 0.5 * bh, 0.0]) + np.array([0.01, -0.005, 0.62])
        img = render(rays, T, texture, blur_sigma_px=BLUR_PX, noise_sigma=READ_NOISE, rng=rng)
        for name in names.values():
            cv2.imwrite(str(folder / f"{name}99.png"), img)
    return truth
