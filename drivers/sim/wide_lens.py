"""Simulated wide-angle lenses of 190–220° and board scenes around them, corners past 90°.

A lens here is a calib camera model (Kannala–Brandt, Mei's unified ``omnidir``, double sphere,
EUCM) whose image circle — the rays up to half the field of view — fills ``RIM_FRACTION`` of the
shorter image side, wrapped in a :class:`~rigcal.drivers.sim.generic_cameras.FieldStop` at that
angle so that the renderer (``drivers/sim/render.py``) draws the dark surround of a circular
fisheye. Scenes place a board at directions from the optical axis out to past 90°, facing the
camera, tilted, at a distance where it spans ``BOARD_SPAN_DEG``. Corners come either exactly
(the lens's projection plus Gaussian noise: :func:`exact_corners`) or from rendered frames
written to an image folder (:func:`write_wide_frames`). The board is a 10x7 chessboard of 30 mm
squares (9x6 inner corners, an odd row count, so no view is ambiguous under a 180° turn).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rigcal.calib.geometry import invert_T, make_T, rotation_about_axis, transform_points
from rigcal.calib.models.base import CameraModel, model_class
from rigcal.calib.models.pinhole import PinholeOpenCV
from rigcal.calib.targets import load_target
from rigcal.drivers.sim.generic_cameras import FieldStop
from rigcal.drivers.sim.generic_scenes import _frame_facing
from rigcal.drivers.sim.render import RayTable, render

#: the image circle's radius as a fraction of half the shorter image side
RIM_FRACTION = 0.94
#: the board's angular size seen from the camera (across its longer side)
BOARD_SPAN_DEG = 50.0
#: the lens kinds and their shape terms (the focal length is set from the field of view)
SHAPES: dict[str, dict[str, float]] = {
    "kannala-brandt": {"k1": 0.021, "k2": -0.0043, "k3": 0.0011, "k4": -0.00012},
    "omnidir": {"xi": 1.6, "k1": -0.1, "k2": 0.02, "p1": 2e-4, "p2": -1.5e-4},
    "double-sphere": {"xi": -0.18, "alpha": 0.59},
    "eucm": {"alpha": 0.63, "beta": 1.04},
}


def wide_lens(kind: str, image_size: tuple[int, int] = (640, 640), fov_deg: float = 200.0, *,
              rim: str = "circle", centre_offset_px: tuple[float, float] = (3.2, -2.1),
              aspect: float = 1.0015, shape: dict[str, float] | None = None) -> CameraModel:
    """A ``kind`` lens (a name of :data:`SHAPES`) whose rays at ``fov_deg``/2 from the axis land on
    the image circle (``rim="circle"``: a circular fisheye, the circle :data:`RIM_FRACTION` of half
    the shorter side) or on the image corners (``rim="diagonal"``: a full-frame fisheye); principal
    point ``centre_offset_px`` from the image centre, fy = aspect fx; ``shape`` replaces some of
    the kind's shape terms (e.g. ``{"k4": 0.0}``)."""
    if kind not in SHAPES:
        raise ValueError(f"wide lenses are {', '.join(SHAPES)}, not {kind!r}")
    if rim not in ("circle", "diagonal"):
        raise ValueError(f"rim is 'circle' or 'diagonal', not {rim!r}")
    w, h = image_size
    cls = model_class(kind)
    values = {n: 0.0 for n in cls.example().param_names}
    values.update(SHAPES[kind], **(shape or {}))
    values.update(fx=1.0, fy=1.0, cx=0.0, cy=0.0)
    unit = cls.from_values(image_size, values)
    half = np.radians(fov_deg / 2.0)
    r = float(unit.project(np.array([[np.sin(half), 0.0, np.cos(half)]]))[0, 0])
    if not np.isfinite(r) or r <= 0:
        raise ValueError(f"a {kind} lens of shape {SHAPES[kind]} does not reach {fov_deg}°")
    radius_px = RIM_FRACTION * 0.5 * min(w, h) if rim == "circle" else 0.5 * np.hypot(w, h)
    f = radius_px / r
    values.update(fx=f, fy=aspect * f, cx=(w - 1) / 2.0 + centre_offset_px[0], cy=(h - 1) / 2.0 + centre_offset_px[1])
    return cls.from_values(image_size, values)


def with_field_stop(model: CameraModel, fov_deg: float) -> FieldStop:
    """``model`` as a ray provider whose rays end at ``fov_deg``/2 from the axis."""
    return FieldStop(model, np.radians(fov_deg / 2.0))


@dataclass(frozen=True)
class WideScene:
    """Board poses ``T_cam_board`` (4, 4 each, in the first camera's frame) and the off-axis angle
    (radians) of each board's centre."""

    T_cam_board: list[np.ndarray]
    off_axis_rad: np.ndarray


def board_scene(model: CameraModel, board_size_m: tuple[float, float], n_views: int, rng: np.random.Generator, *,
                fov_deg: float = 200.0, reach: float = 0.9, max_tilt_deg: float = 35.0,
                whole: np.ndarray | None = None) -> WideScene:
    """``n_views`` board poses whose centres are seen at pixels spread evenly over the image (a
    sunflower pattern over the disk out to ``reach`` of the rim, clipped to the image): each board
    faces the camera, tilted up to ``max_tilt_deg``, at the distance where it spans
    :data:`BOARD_SPAN_DEG`. With the image circle's rim at ``fov_deg``/2, centres near the rim are
    ~90° off axis and their corners beyond. ``whole`` (N, 3): board points that must all be seen
    (:func:`visible`): a board that would cross the image's or the lens's rim is moved towards
    the image centre in steps of 4 % until they are, as a person holds a board for a detector
    that needs all of it."""
    bw, bh = board_size_m
    dist = 0.5 * max(bw, bh) / np.tan(np.radians(BOARD_SPAN_DEG) / 2.0)
    w, h = model.image_size
    c = np.array([model.param("cx"), model.param("cy")])
    # the rim: the radius (px) of the ray at fov/2, as far as the image reaches
    half = np.radians(fov_deg / 2.0)
    rim = float(np.linalg.norm(model.project(np.array([[np.sin(half), 0.0, np.cos(half)]]))[0] - c))
    rim = min(rim, float(np.hypot(w, h)) / 2.0)
    k = np.arange(n_views) + 0.5
    r = reach * rim * np.sqrt(k / n_views)
    phi = k * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(0.0, 2 * np.pi)
    px = c + np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1) + rng.normal(0.0, 0.01 * rim, (n_views, 2))
    px = np.clip(px, 0.08 * np.array([w, h]), 0.92 * np.array([w, h]))
    Ts, angles = [], []
    for pk in px:
        # the printed face looks back at the camera: the board's z axis points away from it
        tilt = np.radians(rng.uniform(10.0, max_tilt_deg))
        tilt_az, spin = rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi)
        scale = dist * rng.uniform(0.9, 1.15)
        for step in range(25):
            _, d = model.unproject((c + (pk - c) * (1.0 - 0.04 * step))[None, :])
            dk = d[0] / np.linalg.norm(d[0])
            R = _frame_facing(-dk, tilt, tilt_az, spin)
            T = make_T(R, scale * dk - R @ np.array([0.5 * bw, 0.5 * bh, 0.0]))
            if whole is None or visible(model, T, whole, fov_deg).all():
                break
        Ts.append(T)
        angles.append(float(np.arccos(np.clip(dk[2], -1.0, 1.0))))
    return WideScene(Ts, np.array(angles))


def stereo_pair(baseline_m: float = 0.12, toe_in_deg: float = 4.0) -> np.ndarray:
    """T_rig_cam (4, 4) of the second camera of a wide stereo head: ``baseline_m`` along x,
    turned by ``toe_in_deg`` about y and a little about the other axes."""
    R = rotation_about_axis(np.array([0.0, 1.0, 0.0]), np.radians(-toe_in_deg)) @ rotation_about_axis(
        np.array([1.0, 0.0, 0.0]), np.radians(0.7))
    return make_T(R, np.array([baseline_m, 0.004, -0.002]))


def visible(model: CameraModel, T_cam_board: np.ndarray, p_board: np.ndarray, fov_deg: float,
            margin_px: float = 4.0) -> np.ndarray:
    """Mask (N,) of the board points a camera sees: inside half the field of view, on the
    board's printed face (the board's z axis away from the camera), projected inside the image."""
    p = transform_points(T_cam_board, p_board)
    rays = p / np.linalg.norm(p, axis=1, keepdims=True)
    inside = np.arccos(np.clip(rays[:, 2], -1.0, 1.0)) < np.radians(fov_deg / 2.0)
    # printed face: the ray meets the board with d_z > 0 in the board frame
    n_cam = T_cam_board[:3, 2]
    facing = rays @ n_cam > 0.05
    q = model.project(p)
    w, h = model.image_size
    ok = np.all(np.isfinite(q), axis=1)
    with np.errstate(invalid="ignore"):
        ok &= (q[:, 0] > margin_px) & (q[:, 0] < w - 1 - margin_px)
        ok &= (q[:, 1] > margin_px) & (q[:, 1] < h - 1 - margin_px)
    return inside & facing & ok


def exact_corners(model: CameraModel, T_cam_board: np.ndarray, p_board: np.ndarray, fov_deg: float,
                  noise_px: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(mask (N,) of the visible points, pixels (M, 2) of those) with N(0, noise_px²) per coordinate."""
    ok = visible(model, T_cam_board, p_board, fov_deg)
    q = model.project(transform_points(T_cam_board, p_board[ok]))
    return ok, q + rng.normal(0.0, noise_px, q.shape)


def camera_pose(T_rig_cam: np.ndarray, T_rig_board: np.ndarray) -> np.ndarray:
    """T_cam_board of a camera at ``T_rig_cam`` for a board at ``T_rig_board``."""
    return invert_T(T_rig_cam) @ T_rig_board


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


def write_wide_frames(folder: Path, kind: str = "kannala-brandt", n_views: int = 20, *, stereo: bool = False,
                      seed: int = 0, foreign_view: bool = False, fov_deg: float = 200.0, rim: str = "circle",
                      reach: float = 0.95, shape: dict[str, float] | None = None,
                      image_size: tuple[int, int] = (640, 640)) -> WideTruth:
    """Render ``n_views`` frames per camera into ``folder`` (``view07.png``; stereo ``left07.png``
    and ``right07.png``) and return the truth. Board centres reach ``reach`` of the rim, each board
    moved inwards until the first camera sees all of it (the chessboard detector needs the whole
    board), so that boards line the rim and their corners reach past 90°. ``foreign_view``: one
    more frame, ``view99.png`` (``left99``/``right99``), of the board filling the frame of a 35°
    pinhole camera — another camera's frame in the folder, which no wide lens explains."""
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
