"""The simulated rig: cameras with exact models and poses, a turntable, the board on its platter.

Frames (``T_a_b`` maps points of b into a; ``rig`` is ``cam0``):

- ``T_rig_cam``: each camera in the rig;
- ``T_rig_stage``: the turntable base; the platter turns about the stage z axis;
- ``T_stage_tool(A)``: rotation about z by the TRUE angle A (degrees at the stage, radians here);
- ``T_tool_board``: the board mounted on the platter (offset from the axis and tilted);
- ``T_stage_tilt(B)``: a two-axis rig only (:class:`TiltCradle`): the plate under the turntable,
  hinged about a horizontal line, tipped by the TRUE angle B; the identity at B = 0.

So ``T_rig_board(A, B) = T_rig_stage @ T_stage_tilt(B) @ T_stage_tool(A) @ T_tool_board``, and
``T_rig_board(A) = T_rig_stage @ T_stage_tool(A) @ T_tool_board`` on a turntable alone (or at
B = 0). :meth:`SimWorld.truth_dict` writes every one of them, with the cameras' models, in the
``calibration.yaml`` shape.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rigcal.calib.geometry import invert_T, make_T, rotation_about_axis, rotation_from_rvec
from rigcal.calib.io.yamlsafe import plain_data
from rigcal.calib.models.base import CameraModel

from ..errors import DeviceSpecError
from .render import RayTable, board_hits, render
from .turntable import SimClock, SimTurntable

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class RenderOptions:
    """How frames are rendered (see :func:`rigcal.drivers.sim.render.render`).

    ``supersample`` sub-pixel rays per pixel side; ``texture_px_per_m`` resolution of the board
    texture (texels per metre; finer than a sub-pixel's footprint); ``margin_m`` white border
    around the pattern; the rest as in ``render``.
    """

    supersample: int = 2
    blur_sigma_px: float = 0.5
    noise_sigma: float = 1.0
    #: Paper at 224 of 255: bright, with head-room, as a technician sets a calibration exposure.
    exposure: float = 0.88
    vignetting: float = 0.15
    background: float = 96.0
    texture_px_per_m: float = 6000.0
    margin_m: float = 0.010


def T_stage_tool(A_deg: float) -> np.ndarray:
    """The platter at angle A (degrees): rotation about the stage z axis, (4, 4)."""
    return make_T(rotation_about_axis(np.array([0.0, 0.0, 1.0]), math.radians(A_deg)), np.zeros(3))


@dataclass(frozen=True)
class TiltCradle:
    """The plate the turntable stands on, hinged about a horizontal line and tipped by axis B.

    ``axis_stage`` (3,) the hinge's direction and ``pivot_stage`` (3,) a point of it (metres), both
    in the turntable's base frame at B = 0 (z up along the turntable axis, y away from the
    cameras); a positive B turns about ``axis_stage`` by the right-hand rule.
    """

    axis_stage: tuple[float, float, float] = (1.0, 0.0, 0.0)
    pivot_stage: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        u = np.asarray(self.axis_stage, float)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) == 0:
            raise DeviceSpecError(f"tilt cradle: axis_stage must be a non-zero 3-vector, got {self.axis_stage!r}")
        if abs(u[2]) > 1e-9 * np.linalg.norm(u):
            raise DeviceSpecError(f"tilt cradle: the hinge must be horizontal (no stage z), got {self.axis_stage!r}")

    def T_stage_tilt(self, B_deg: float) -> np.ndarray:
        """The turntable's base tipped by B degrees, in its frame at B = 0 (4, 4): rotation by B
        about the hinge line, ``x -> R (x - c) + c``."""
        u = np.asarray(self.axis_stage, float)
        R = rotation_about_axis(u / np.linalg.norm(u), math.radians(B_deg))
        c = np.asarray(self.pivot_stage, float)
        return make_T(R, c - R @ c)


@dataclass
class SimWorld:
    """Everything a simulated capture needs, and its exact truth.

    ``target``: an object with ``texture(px_per_m, margin_m) -> BoardTexture``;
    ``cameras``: name -> (model, T_rig_cam (4, 4)), the first is the rig frame; ``stage``: the
    turntable (its TRUE angle poses the board); ``sweep_range_deg``: (start, stop, step) over
    which the whole board stays visible in every camera; ``seed`` seeds the frames' noise;
    ``tilt``: the cradle under the turntable (the stage then has axis B too), None for a
    turntable alone; ``tilt_poses_deg``: (A, B) pairs that bring the board to the image edges
    and corners the sweep leaves out (see :func:`turntable_stereo_world`).
    """

    target: Any
    cameras: dict[str, tuple[CameraModel, np.ndarray]]
    T_rig_stage: np.ndarray
    T_tool_board: np.ndarray
    stage: SimTurntable
    render_options: RenderOptions = field(default_factory=RenderOptions)
    seed: int = 0
    sweep_range_deg: tuple[float, float, float] = (-50.0, 50.0, 10.0)
    target_spec: str = ""
    #: How the world was built (model, seed, ...), so a spec can tell whether it matches.
    params: dict[str, Any] = field(default_factory=dict)
    tilt: TiltCradle | None = None
    tilt_poses_deg: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if not self.cameras:
            raise DeviceSpecError("a simulated world needs at least one camera")
        for name, (model, T) in self.cameras.items():
            T = np.asarray(T, float)
            if T.shape != (4, 4):
                raise DeviceSpecError(f"camera {name}: T_rig_cam must be 4x4, got {T.shape}")
            self.cameras[name] = (model, T)
        self.T_rig_stage = np.asarray(self.T_rig_stage, float)
        self.T_tool_board = np.asarray(self.T_tool_board, float)
        if (self.tilt is not None) != ("B" in self.stage.axes):
            raise DeviceSpecError("a tilt cradle needs a stage with axis B, and a stage with axis B a tilt cradle")
        self.rng = np.random.default_rng(self.seed)
        self._lock = threading.Lock()
        self._rays: dict[tuple[str, int], RayTable] = {}
        self._texture: Any = None

    # --- geometry -------------------------------------------------------------------
    @property
    def clock(self) -> SimClock:
        return self.stage.clock

    def camera_names(self) -> list[str]:
        return list(self.cameras)

    def true_angle_deg(self) -> float:
        return float(self.stage.true_position()["A"])

    def true_tilt_deg(self) -> float:
        """The cradle's TRUE angle B (degrees); 0 on a turntable alone."""
        return float(self.stage.true_position()["B"]) if self.tilt is not None else 0.0

    def T_rig_board(self, A_deg: float | None = None, B_deg: float | None = None) -> np.ndarray:
        """The board in the rig frame (4, 4) at platter angle A and cradle angle B, degrees (each
        by default the stage's TRUE angle; B is 0 on a turntable alone)."""
        A = self.true_angle_deg() if A_deg is None else float(A_deg)
        B = self.true_tilt_deg() if B_deg is None else float(B_deg)
        if self.tilt is None:
            if B != 0.0:
                raise DeviceSpecError(f"B={B:g} deg: this simulated rig has no tilt cradle (a turntable alone)")
            return self.T_rig_stage @ T_stage_tool(A) @ self.T_tool_board
        return self.T_rig_stage @ self.tilt.T_stage_tilt(B) @ T_stage_tool(A) @ self.T_tool_board

    def T_cam_board(self, camera: str, A_deg: float | None = None, B_deg: float | None = None) -> np.ndarray:
        """The board in camera ``camera``'s frame (4, 4)."""
        return invert_T(self.camera_entry(camera)[1]) @ self.T_rig_board(A_deg, B_deg)

    def board_extent_m(self) -> tuple[float, float, float, float]:
        """The plate's corners in the board frame: (x_min, y_min, x_max, y_max) metres."""
        tex = self.texture()
        h, w = np.asarray(tex.image).shape[:2]
        ox, oy = np.asarray(tex.origin_px, float)
        ppm = float(tex.px_per_m)
        return ((-0.5 - ox) / ppm, (-0.5 - oy) / ppm, (w - 0.5 - ox) / ppm, (h - 0.5 - oy) / ppm)

    def plate_corners_board(self) -> np.ndarray:
        """The plate's four corners (4, 3) in the board frame, metres."""
        x0, y0, x1, y1 = self.board_extent_m()
        return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])

    def visibility(self, camera: str, A_deg: float, margin_px: float = 10.0, *,
                   B_deg: float | None = None) -> tuple[bool, float]:
        """(whole plate inside the image by ``margin_px``, obliquity in degrees) at angles A, B.

        Obliquity: angle between the board normal and the line of sight to the board centre.
        """
        model, _ = self.camera_entry(camera)
        T = self.T_cam_board(camera, A_deg, B_deg)
        p = self.plate_corners_board() @ T[:3, :3].T + T[:3, 3]
        centre = p.mean(axis=0)
        normal = T[:3, 2]  # board z points into the board, away from a camera that sees it
        cos_obl = float(centre @ normal / np.linalg.norm(centre))
        obliquity = math.degrees(math.acos(np.clip(cos_obl, -1.0, 1.0)))
        if np.any(p[:, 2] <= 0) or cos_obl <= 0:
            return False, obliquity
        # Sample the plate's edges, not only its corners: distortion bends them.
        s = np.linspace(0.0, 1.0, 21)[:, None]
        edges = np.concatenate([p[i] + s * (p[(i + 1) % 4] - p[i]) for i in range(4)])
        q = model.project(edges)
        w, h = model.image_size
        inside = (
            np.all(np.isfinite(q))
            and np.all(q[:, 0] >= margin_px - 0.5)
            and np.all(q[:, 0] <= w - 0.5 - margin_px)
            and np.all(q[:, 1] >= margin_px - 0.5)
            and np.all(q[:, 1] <= h - 0.5 - margin_px)
        )
        return bool(inside), obliquity

    def sweep_angles_deg(self) -> np.ndarray:
        """The recommended platter angles: start..stop inclusive by step (degrees)."""
        a, b, s = self.sweep_range_deg
        n = int(round((b - a) / s))
        return a + s * np.arange(n + 1)

    # --- rendering --------------------------------------------------------------------
    def texture(self) -> Any:
        """The board texture (built once)."""
        with self._lock:
            if self._texture is None:
                ro = self.render_options
                self._texture = self.target.texture(ro.texture_px_per_m, ro.margin_m)
            return self._texture

    def ray_table(self, camera: str, supersample: int | None = None) -> RayTable:
        """The camera's sub-pixel rays (computed once per camera and supersampling)."""
        s = self.render_options.supersample if supersample is None else int(supersample)
        key = (camera, s)
        with self._lock:
            hit = self._rays.get(key)
        if hit is None:
            hit = RayTable.for_model(self.camera_entry(camera)[0], s)
            with self._lock:
                self._rays[key] = hit
        return hit

    def render(
        self,
        camera: str,
        *,
        A_deg: float | None = None,
        B_deg: float | None = None,
        gain: float = 1.0,
        options: RenderOptions | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Camera ``camera``'s image (H, W) uint8 of the board at angles A, B (default: TRUE ones).

        ``gain`` multiplies the options' exposure (camera exposure time and gain controls);
        noise comes from ``rng`` (default: the world's own Generator, seeded by ``seed``).
        """
        ro = options or self.render_options
        return render(
            self.ray_table(camera, ro.supersample),
            self.T_cam_board(camera, A_deg, B_deg),
            self.texture(),
            blur_sigma_px=ro.blur_sigma_px,
            noise_sigma=ro.noise_sigma,
            exposure=ro.exposure * gain,
            vignetting=ro.vignetting,
            background=ro.background,
            rng=self.rng if rng is None else rng,
        )

    def board_map(self, camera: str, A_deg: float | None = None, B_deg: float | None = None) -> np.ndarray:
        """Exact board point seen by every pixel centre: (H, W, 2) metres, NaN off the plate.

        The dense pixel -> board matches that generic calibration (seed 002 §4) can take as
        truth instead of interpolating them from detected corners.
        """
        rays = self.ray_table(camera, 1)
        xy = board_hits(rays, self.T_cam_board(camera, A_deg, B_deg))[:, :, 0, :]
        x0, y0, x1, y1 = self.board_extent_m()
        with np.errstate(invalid="ignore"):
            off = ~((xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1))
        xy[off] = np.nan
        return xy

    def with_render_options(self, **changes: Any) -> RenderOptions:
        return replace(self.render_options, **changes)

    # --- truth ----------------------------------------------------------------------
    def truth_dict(self) -> dict[str, Any]:
        """The true rig in the ``calibration.yaml`` shape plus the true stage geometry and motions.

        Matrices are nested lists; angles of the stage in degrees, as the stage reports them.
        """
        cams: dict[str, Any] = {}
        for name, (model, T) in self.cameras.items():
            values = model.params_dict()
            entry: dict[str, Any] = {
                "model": model.name,
                "image_size": [int(v) for v in model.image_size],
                "intrinsics": {n: values[n] for n in model.intrinsic_names},
                "distortion": {n: values[n] for n in model.distortion_names},
                "T_rig_cam": np.asarray(T, float).tolist(),
            }
            opts = model.options()
            if opts:
                entry["options"] = plain_data(opts)
            cams[name] = entry
        out: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "method": "truth", "cameras": cams}
        names = list(self.cameras)
        if len(names) >= 2:
            t0 = self.cameras[names[0]][1][:3, 3]
            t1 = self.cameras[names[1]][1][:3, 3]
            out["rig"] = {"baseline_m": float(np.linalg.norm(t1 - t0))}
        if self.target_spec:
            out["target"] = self.target_spec
        history = list(self.stage.history)
        out["stage"] = {
            "device": self.stage.name,
            "axis": "A",
            "unit": "deg",
            "T_rig_stage": self.T_rig_stage.tolist(),
            "T_tool_board": self.T_tool_board.tolist(),
            "axis_rig": self.T_rig_stage[:3, 2].tolist(),
            "point_on_axis_rig": self.T_rig_stage[:3, 3].tolist(),
            "step_error_deg": float(self.stage.step_error["A"]),
            "commanded_positions": [float(m.commanded["A"]) for m in history if "A" in m.commanded],
            "true_positions": [float(m.true["A"]) for m in history if "A" in m.true],
            "current_true_deg": self.true_angle_deg(),
        }
        if self.tilt is not None:
            R, t = self.T_rig_stage[:3, :3], self.T_rig_stage[:3, 3]
            out["stage"]["tilt"] = {
                "axis": "B",
                "unit": "deg",
                "note": "T_rig_board(A, B) = T_rig_stage @ T_stage_tilt(B) @ T_stage_tool(A) @ T_tool_board; "
                        "axis_rig and point_on_axis_rig above are the turntable's at B = 0",
                "axis_stage": [float(v) for v in self.tilt.axis_stage],
                "pivot_stage": [float(v) for v in self.tilt.pivot_stage],
                "axis_rig": (R @ np.asarray(self.tilt.axis_stage, float)).tolist(),
                "point_on_axis_rig": (R @ np.asarray(self.tilt.pivot_stage, float) + t).tolist(),
                "step_error_deg": float(self.stage.step_error["B"]),
                "commanded_positions": [float(m.commanded["B"]) for m in history if "B" in m.commanded],
                "true_positions": [float(m.true["B"]) for m in history if "B" in m.true],
                "current_true_deg": self.true_tilt_deg(),
            }
        return out

    def camera_entry(self, camera: str) -> tuple[CameraModel, np.ndarray]:
        try:
            return self.cameras[camera]
        except KeyError:
            raise DeviceSpecError(
                f"no simulated camera {camera!r}; the world has {', '.join(self.cameras)}"
            ) from None



# --- the standard world ----------------------------------------------------------------

DEFAULT_TARGET = "charuco:11x8:0.030:0.022:DICT_5X5_100"

#: Per model kind: how far the turntable axis stands in front of the rig (m), how high the
#: board's centre stands above the platter (m; the platter is 0.25 m below the optical axes,
#: and a board tilted back looks lower than its centre), and the sweep (start, stop, step) deg.
_LAYOUT = {
    "pinhole": {"distance_m": 0.65, "height_m": 0.27, "sweep": (-50.0, 50.0, 10.0)},
    "fisheye": {"distance_m": 0.30, "height_m": 0.30, "sweep": (-40.0, 40.0, 10.0)},
}

#: The two-axis rig (``tilt=True``), per model kind. The board stands ``board_offset_m`` (x across,
#: y away from the cameras) from the turntable axis, in front of it, so that turning the platter
#: carries it across the view; the turntable stands on a cradle hinged across the view (stage x)
#: through ``hinge_m`` (stage frame: at the platter's level, in front of the axis), so that B lifts
#: and lowers the board and leans it to and from the cameras. ``sweep`` is the platter's sweep at
#: B = 0, ``poses`` the (A, B) pairs (degrees; every A one of the sweep's) that bring the board to
#: the image edges and corners the sweep leaves out: chosen by projecting the board's corners with
#: the true rig (a corner counts when the squares around it are inside the image, as the detector
#: needs their markers) and counting them in the 10 x 10 image cells as the capture's coverage
#: does (``app/capture/coverage.py``), each pose adding the most cells still empty in either camera.
_TILT_LAYOUT = {
    "pinhole": {"board_offset_m": (0.015, -0.25), "height_m": 0.22, "hinge_m": (0.0, -0.40, 0.0),
                "limits_deg": (-50.0, 50.0), "sweep": (-40.0, 40.0, 20.0),
                "poses": ((-40.0, 30.0), (-20.0, 20.0), (-20.0, -35.0), (-20.0, 30.0), (0.0, -45.0), (0.0, 20.0),
                          (20.0, 20.0), (20.0, -30.0))},
}


def _camera_models(kind: str, image_size: tuple[int, int]) -> tuple[CameraModel, CameraModel]:
    """Realistic intrinsics for the two cameras of kind ``pinhole`` or ``fisheye``."""
    w, h = image_size
    s = w / 1280.0  # keep the field of view when the image size changes
    if kind == "pinhole":
        from rigcal.calib.models.pinhole import PinholeOpenCV

        def make(fx, fy, dcx, dcy, k1, k2, p1, p2, k3):
            return PinholeOpenCV.from_values(
                image_size,
                {"fx": fx * s, "fy": fy * s, "cx": (w - 1) / 2 + dcx * s, "cy": (h - 1) / 2 + dcy * s,
                 "k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3},
            )

        return (
            make(1050.3, 1049.1, 3.2, -1.3, -0.121, 0.052, 3.1e-4, -2.2e-4, -0.011),
            make(1046.8, 1046.0, -3.4, 3.9, -0.117, 0.047, -1.8e-4, 2.6e-4, -0.008),
        )
    if kind == "fisheye":
        from rigcal.calib.models.kannala_brandt import KannalaBrandt

        def make(f, dcx, dcy, k1, k2, k3, k4):
            return KannalaBrandt.from_values(
                image_size,
                {"fx": f * s, "fy": f * s * 1.0007, "cx": (w - 1) / 2 + dcx * s,
                 "cy": (h - 1) / 2 + dcy * s, "k1": k1, "k2": k2, "k3": k3, "k4": k4},
            )

        return (
            make(452.1, 2.4, -1.7, -0.0213, 0.0041, -0.0012, 0.00021),
            make(449.6, -2.9, 2.2, -0.0198, 0.0035, -0.0009, 0.00017),
        )
    raise DeviceSpecError(f"unknown simulated camera model {kind!r}; use 'pinhole' or 'fisheye'")


def turntable_stereo_world(
    model: str = "pinhole",
    seed: int = 0,
    image_size: tuple[int, int] = (1280, 800),
    *,
    target: Any = None,
    target_spec: str = DEFAULT_TARGET,
    tilt_deg: float = 25.0,
    roll_deg: float = 8.0,
    board_offset_m: tuple[float, float] | None = None,
    step_error_deg: float = 0.0,
    time_scale: float = 0.0,
    render_options: RenderOptions | None = None,
    tilt: bool = False,
) -> SimWorld:
    """A stereo head (baseline ~100 mm, cam1 toed in ~2 deg) before a turntable with a ChArUco board.

    ``model``: ``"pinhole"`` (pinhole-opencv, k1 k2 p1 p2 k3) or ``"fisheye"`` (kannala-brandt).
    The turntable axis is nearly vertical (rig -y, misaligned by about a degree, as a real one
    is), 0.65 m (fisheye: 0.30 m) in front of the cameras; its platter is 0.25 m below the
    optical axes and the board's centre stands 0.27 m (0.30 m) above it, offset ``board_offset_m`` (x across,
    y away from the cameras, metres; default (0.015, -0.025)) from the axis, tilted back ``tilt_deg`` and rolled
    ``roll_deg`` about its normal. ``seed`` seeds the frames' noise; ``time_scale`` the
    turntable's wall time per simulated second (0 = instantaneous moves).

    ``tilt``: the two-axis rig that reaches the image corners (pinhole only): the turntable on a
    tilt cradle (axis B, ±50°, hinged across the view at the platter's level 0.40 m in front of the
    turntable axis) and the board's centre 0.25 m in front of the axis and 0.22 m above the platter
    (default offset (0.015, -0.25));
    its sweep and tilt poses are ``sweep_range_deg`` and ``tilt_poses_deg``. At B = 0 the board
    moves as on a turntable alone.
    """
    if model not in _LAYOUT:
        raise DeviceSpecError(f"unknown simulated camera model {model!r}; use 'pinhole' or 'fisheye'")
    if tilt and model not in _TILT_LAYOUT:
        raise DeviceSpecError(f"the two-axis simulated rig has {', '.join(_TILT_LAYOUT)} cameras, not {model!r}")
    layout = _LAYOUT[model]
    tilt_layout = _TILT_LAYOUT[model] if tilt else None
    if board_offset_m is None:
        board_offset_m = tilt_layout["board_offset_m"] if tilt_layout else (0.015, -0.025)
    if target is None:
        from rigcal.calib.targets import load_target

        target = load_target(target_spec)
    m0, m1 = _camera_models(model, image_size)
    T_rig_cam0 = np.eye(4)
    T_rig_cam1 = make_T(rotation_from_rvec([0.0041, -0.0349, 0.0027]), [0.1002, 0.0007, -0.0011])

    # Stage: z up (rig -y), y away from the cameras (rig z), x = rig x; then a small misalignment.
    R_nominal = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    R_rig_stage = rotation_from_rvec([0.017, 0.0, -0.009]) @ R_nominal
    T_rig_stage = make_T(R_rig_stage, [0.05, 0.25, layout["distance_m"]])

    world = SimWorld(
        target=target,
        cameras={"cam0": (m0, T_rig_cam0), "cam1": (m1, T_rig_cam1)},
        T_rig_stage=T_rig_stage,
        T_tool_board=np.eye(4),
        stage=SimTurntable(step_error_deg=step_error_deg, time_scale=time_scale,
                           tilt_limits_deg=tilt_layout["limits_deg"] if tilt_layout else None),
        render_options=render_options or RenderOptions(),
        seed=seed,
        sweep_range_deg=(tilt_layout or layout)["sweep"],
        target_spec=target_spec,
        params={"model": model, "seed": seed, "image_size": tuple(image_size)} | ({"tilt": True} if tilt else {}),
        tilt=TiltCradle((1.0, 0.0, 0.0), tilt_layout["hinge_m"]) if tilt_layout else None,
        tilt_poses_deg=tilt_layout["poses"] if tilt_layout else (),
    )
    world.T_tool_board = board_on_platter(
        world.board_extent_m(), tilt_deg=tilt_deg, roll_deg=roll_deg,
        offset_m=board_offset_m, height_m=(tilt_layout or layout)["height_m"],
    )
    return world


def board_on_platter(
    extent_m: tuple[float, float, float, float],
    *,
    tilt_deg: float,
    roll_deg: float,
    offset_m: tuple[float, float],
    height_m: float,
) -> np.ndarray:
    """``T_tool_board`` (4, 4): the board upright on the platter, facing tool -y, then tilted.

    Upright: board x = tool x, board y (down) = tool -z, board z (into the board) = tool +y.
    Then rolled ``roll_deg`` about its normal and tilted back ``tilt_deg`` about its x axis
    (top away from the cameras), with its centre at (offset x, offset y, height) in the tool
    frame. ``extent_m``: the plate's (x_min, y_min, x_max, y_max) in the board frame.
    """
    R_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    R = (
        R_up
        @ rotation_about_axis(np.array([1.0, 0.0, 0.0]), -math.radians(tilt_deg))
        @ rotation_about_axis(np.array([0.0, 0.0, 1.0]), math.radians(roll_deg))
    )
    x0, y0, x1, y1 = extent_m
    centre_board = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    centre_tool = np.array([offset_m[0], offset_m[1], height_m])
    return make_T(R, centre_tool - R @ centre_board)
