"""Turntable geometry from observed board poses: the rotation axis and each step's angle.

The board rides on the platter, so between two poses the board moves by a rotation about the
turntable axis: ``T_rig_board_j = T_rel @ T_rig_board_i`` with ``T_rel`` = rotation R about the
axis by the step angle, and translation ``(I − R) c`` for any point c of the axis (seed 002 §5
validates a calibration with this motion; here from the board poses of a calibration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DegenerateInputError
from .geometry import invert_T, rvec_from_rotation


@dataclass
class TurntableAxis:
    """The axis in the rig frame: unit ``direction`` (3,), ``point`` (3,) (the axis point nearest
    the boards' centroid), per-pose ``angles_rad`` relative to the first pose (signed about
    ``direction``), and the RMS of the fit residuals (``rms_rot_rad``, ``rms_m``)."""

    direction: np.ndarray
    point: np.ndarray
    angles_rad: np.ndarray
    rms_rot_rad: float
    rms_m: float


def fit_turntable_axis(T_rig_board: list[np.ndarray], commanded_rad: np.ndarray | None = None) -> TurntableAxis:
    """Fit the axis of a turntable from board poses (4, 4) in the rig frame.

    The direction is the mean rotation axis of the relative motions to the first pose (signed so
    that the commanded angles, when given, turn positively about it); the point solves
    ``(I − R_k) c = t_k`` over all motions in least squares. Raises DegenerateInputError when the
    poses do not turn (all angles below 0.5°).
    """
    if len(T_rig_board) < 2:
        raise DegenerateInputError("the turntable axis needs at least two board poses")
    T0inv = invert_T(T_rig_board[0])
    rels = [T @ T0inv for T in T_rig_board[1:]]
    rvecs = np.array([rvec_from_rotation(T[:3, :3]) for T in rels])
    angles = np.linalg.norm(rvecs, axis=1)
    if np.all(angles < np.radians(0.5)):
        raise DegenerateInputError("the board poses do not turn: capture a sweep of the turntable")
    # orient every relative axis with the largest one, then average weighted by angle
    ref = rvecs[np.argmax(angles)]
    signs = np.where(rvecs @ ref >= 0, 1.0, -1.0)
    direction = (rvecs * signs[:, None]).sum(axis=0)
    direction /= np.linalg.norm(direction)
    signed = np.r_[0.0, rvecs @ direction]
    if commanded_rad is not None:
        c = np.asarray(commanded_rad, dtype=float)
        dc = c - c[0]
        if np.dot(signed, dc) < 0:
            direction, signed = -direction, -signed
    A = np.concatenate([np.eye(3) - T[:3, :3] for T in rels])
    b = np.concatenate([T[:3, 3] for T in rels])
    point, *_ = np.linalg.lstsq(A, b, rcond=None)
    centroid = np.mean([T[:3, 3] for T in T_rig_board], axis=0)
    point = point + direction * np.dot(centroid - point, direction)
    res_m = A @ point - b
    perp = rvecs - np.outer(rvecs @ direction, direction)
    return TurntableAxis(
        direction=direction,
        point=point,
        angles_rad=signed,
        rms_rot_rad=float(np.sqrt(np.mean(np.sum(perp**2, axis=1)))),
        rms_m=float(np.sqrt(np.mean(res_m**2))),
    )


def axis_angle_error_rad(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two axis directions (3,), ignoring their sign."""
    c = abs(float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))))
    return float(np.arccos(min(1.0, c)))


def axis_distance_m(point_a: np.ndarray, dir_a: np.ndarray, point_b: np.ndarray) -> float:
    """Distance from ``point_b`` (3,) to the line through ``point_a`` along ``dir_a``."""
    d = np.asarray(dir_a, dtype=float) / np.linalg.norm(dir_a)
    v = np.asarray(point_b, dtype=float) - np.asarray(point_a, dtype=float)
    return float(np.linalg.norm(v - d * np.dot(v, d)))


# --- circle fits of grid-point trajectories (seed 002 §5, Table 4) ------------------------


@dataclass
class CircleFit:
    """A least-squares circle in 3-D fitted to one grid point's positions (N, 3), metres.

    ``centre`` (3,), unit ``normal`` (3,) of the circle's plane, ``radius``; ``distances`` (N,)
    the 3-D distance of each position to the circle (the residual of the fit), split into
    ``out_of_plane`` (N,) (signed, along the normal) and ``radial`` (N,) (in-plane distance to the
    centre minus the radius); ``angles_rad`` (N,) each position's angle about the normal
    (right-handed), unwrapped from the first.
    """

    centre: np.ndarray
    normal: np.ndarray
    radius: float
    distances: np.ndarray
    out_of_plane: np.ndarray
    radial: np.ndarray
    angles_rad: np.ndarray

    @property
    def rms_m(self) -> float:
        """RMS 3-D distance of the positions to the circle (metres)."""
        return float(np.sqrt(np.mean(self.distances**2)))

    @property
    def planarity_rms_m(self) -> float:
        """RMS distance of the positions to the circle's plane (metres)."""
        return float(np.sqrt(np.mean(self.out_of_plane**2)))


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) completing ``normal`` to a right-handed orthonormal frame."""
    helper = np.eye(3)[int(np.argmin(np.abs(normal)))]
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _circle_residuals(points: np.ndarray, centre: np.ndarray, normal: np.ndarray, radius: float):
    d = points - centre
    h = d @ normal
    in_plane = d - np.outer(h, normal)
    rho = np.linalg.norm(in_plane, axis=1)
    return h, rho - radius, in_plane


def fit_circle_3d(points: np.ndarray, *, iterations: int = 20) -> CircleFit:
    """Least-squares circle through 3-D positions ``points`` (N ≥ 3, 3), metres.

    Start: the plane of least squares (the smallest singular vector of the centred points) and
    Kåsa's algebraic circle in that plane, ``x² + y² + D x + E y + F = 0`` solved linearly. Then
    Gauss–Newton on the geometric distance ``d_i² = h_i² + (ρ_i − r)²`` (``h`` height above the
    plane, ``ρ`` in-plane distance to the centre) over centre (3), normal (2 tilts) and radius,
    which is the least-squares circle fit of seed 002 §5. Raises DegenerateInputError when the
    positions are fewer than three, not finite, or collinear (the stage did not turn).
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 3:
        raise DegenerateInputError(f"a circle fit needs at least 3 positions (N, 3); got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise DegenerateInputError("circle fit: the positions contain NaN or infinity")
    mean = P.mean(axis=0)
    _, s, Vt = np.linalg.svd(P - mean)
    if s[1] <= 1e-9 * max(s[0], 1e-300) or s[0] <= 1e-12:
        raise DegenerateInputError(
            "circle fit: the positions lie on a line or a point; the turntable must turn between poses"
        )
    normal = Vt[2]
    e1, e2 = Vt[0], Vt[1]
    x, y = (P - mean) @ e1, (P - mean) @ e2
    A = np.column_stack([x, y, np.ones_like(x)])
    (D, E, F), *_ = np.linalg.lstsq(A, -(x**2 + y**2), rcond=None)
    cx, cy = -D / 2, -E / 2
    radius = float(np.sqrt(max(cx**2 + cy**2 - F, 1e-30)))
    centre = mean + cx * e1 + cy * e2

    # Gauss–Newton on (centre, normal tilt a, b, radius): normal(a, b) ∝ n0 + a u + b w
    for _ in range(iterations):
        u, w = _plane_basis(normal)
        h, radial, in_plane = _circle_residuals(P, centre, normal, radius)
        rho = np.maximum(np.linalg.norm(in_plane, axis=1), 1e-300)
        er = in_plane / rho[:, None]  # in-plane radial unit vectors
        d = P - centre
        # d h / d centre = −n; d h / d a = d·u (first order in the tilt); d ρ / d centre = −er;
        # d ρ / d a = −h (d·u... projected) ≈ −h (er·u); d ρ / d r: −1
        Jh = np.column_stack([-np.tile(normal, (len(P), 1)), d @ u, d @ w, np.zeros(len(P))])
        Jr = np.column_stack([-er, -h * (er @ u), -h * (er @ w), -np.ones(len(P))])
        J = np.vstack([Jh, Jr])
        r = np.concatenate([h, radial])
        step, *_ = np.linalg.lstsq(J, -r, rcond=None)
        centre = centre + step[:3]
        normal = normal + step[3] * u + step[4] * w
        normal /= np.linalg.norm(normal)
        radius += float(step[5])
        if np.linalg.norm(step) < 1e-13 * max(1.0, radius):
            break
    h, radial, in_plane = _circle_residuals(P, centre, normal, radius)
    e1, e2 = _plane_basis(normal)
    ang = np.unwrap(np.arctan2(in_plane @ e2, in_plane @ e1))
    return CircleFit(
        centre=centre, normal=normal, radius=float(radius), distances=np.sqrt(h**2 + radial**2),
        out_of_plane=h, radial=radial, angles_rad=ang - ang[0],
    )


def scene_size_m(points: np.ndarray) -> float:
    """Largest pairwise distance between the points (N, 3) — seed 002's "overall size of the
    scene" (Table 3 caption) to which Table 4's circle-fit RMS is relative."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if P.shape[0] > 8:
        from scipy.spatial import ConvexHull, QhullError

        try:
            P = P[ConvexHull(P).vertices]
        except QhullError:  # flat or degenerate sets: fall back to all points
            pass
    best = 0.0
    for i in range(0, P.shape[0], 512):  # blocks keep memory bounded for large sets
        d = np.linalg.norm(P[i:i + 512, None, :] - P[None, :, :], axis=2)
        best = max(best, float(d.max()))
    return best


@dataclass
class TurntableValidation:
    """How well a sequence of board poses matches a turntable's motion.

    ``trajectories`` (N_poses, M, 3): every grid point in the rig frame at every pose (metres);
    ``circles``: the circle fit of each grid point (M); ``axis`` the pose-based fit of
    :func:`fit_turntable_axis` (the reported axis); ``circle_axis_direction`` (3,) the mean circle
    normal (weighted by radius², signed like ``axis.direction``) and ``circle_axis_point`` (3,) the
    mean of the circle centres moved along the axis next to the boards — an independent check.
    ``circle_rms_m`` the RMS of every circle-fit distance and
    ``circle_rms_percent`` that RMS in % of ``scene_size_m`` (seed 002 Table 4);
    ``planarity_rms_m`` the RMS distance of the positions to their circle's plane,
    ``normal_spread_rad`` the RMS angle between the circles' normals and their mean,
    ``centre_line_rms_m`` the RMS distance of the circle centres to the axis line.
    Angles in radians: ``commanded_rad`` (N_poses,),
    ``measured_rad`` (N_poses,) the turn about the axis from the first pose, ``step_commanded_rad``,
    ``step_measured_rad`` and ``step_error_rad`` = measured − commanded (N_poses − 1,);
    ``overtravel_rad`` the mean error in the direction of each move (a stage that goes too far
    has a positive over-travel); ``scale_error`` the relative error of the slope of measured
    against commanded angle (0.01 = turns 1 % too far).
    """

    axis: TurntableAxis
    trajectories: np.ndarray
    circles: list[CircleFit]
    circle_axis_direction: np.ndarray
    circle_axis_point: np.ndarray
    circle_rms_m: float
    scene_size_m: float
    planarity_rms_m: float
    normal_spread_rad: float
    centre_line_rms_m: float
    commanded_rad: np.ndarray
    measured_rad: np.ndarray
    step_commanded_rad: np.ndarray
    step_measured_rad: np.ndarray
    step_error_rad: np.ndarray
    overtravel_rad: float
    scale_error: float

    @property
    def circle_rms_percent(self) -> float:
        return 100.0 * self.circle_rms_m / self.scene_size_m

    @property
    def step_error_max_abs_rad(self) -> float:
        """The largest |measured − commanded| turn of one step (radians)."""
        return float(np.max(np.abs(self.step_error_rad)))

    @property
    def axis_agreement_rad(self) -> float:
        """Angle between the pose-based axis and the mean circle normal (radians)."""
        return axis_angle_error_rad(self.axis.direction, self.circle_axis_direction)

    def to_dict(self) -> dict:
        """Plain figures (lists and floats) for YAML, JSON and printouts, which people read: lengths
        in metres, angles in degrees (each key names its unit)."""
        return {
            "axis_rig": self.axis.direction.tolist(),
            "point_on_axis_rig": self.axis.point.tolist(),
            "circle_axis_rig": self.circle_axis_direction.tolist(),
            "circle_point_on_axis_rig": self.circle_axis_point.tolist(),
            "axis_agreement_deg": float(np.degrees(self.axis_agreement_rad)),
            "circle_rms_m": self.circle_rms_m,
            "circle_rms_percent": self.circle_rms_percent,
            "circle_max_m": float(max(c.distances.max() for c in self.circles)),
            "scene_size_m": self.scene_size_m,
            "planarity_rms_m": self.planarity_rms_m,
            "normal_spread_deg": float(np.degrees(self.normal_spread_rad)),
            "centre_line_rms_m": self.centre_line_rms_m,
            "radius_range_m": [float(min(c.radius for c in self.circles)),
                               float(max(c.radius for c in self.circles))],
            "poses": int(len(self.commanded_rad)),
            "grid_points": int(len(self.circles)),
            "commanded_deg": np.degrees(self.commanded_rad).tolist(),
            "measured_deg": np.degrees(self.measured_rad).tolist(),
            "step_commanded_deg": np.degrees(self.step_commanded_rad).tolist(),
            "step_measured_deg": np.degrees(self.step_measured_rad).tolist(),
            "step_error_deg": np.degrees(self.step_error_rad).tolist(),
            "step_error_mean_deg": float(np.degrees(np.mean(self.step_error_rad))),
            "step_error_max_abs_deg": float(np.degrees(self.step_error_max_abs_rad)),
            "overtravel_deg": float(np.degrees(self.overtravel_rad)),
            "scale_error": self.scale_error,
        }


def _line_fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares 3-D line through points (N, 3): (point (3,), unit direction (3,), distances (N,))."""
    mean = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - mean)
    d = Vt[0]
    v = points - mean
    perp = v - np.outer(v @ d, d)
    return mean, d, np.linalg.norm(perp, axis=1)


def validate_turntable(
    T_rig_board: list[np.ndarray], p_board: np.ndarray, commanded_rad: np.ndarray
) -> TurntableValidation:
    """Validate a turntable sweep from board poses (N ≥ 3 of (4, 4)), the target's grid points
    ``p_board`` (M, 3) in metres and the commanded stage angles (N,) in radians.

    Every grid point's trajectory ``T_rig_board_k p_m`` is fitted with a 3-D circle
    (:func:`fit_circle_3d`, seed 002 §5); the axis is the mean circle normal through the
    centres; the turn of each step is the angle of the relative rotation
    ``R_{k+1} R_kᵀ`` about that axis, compared with the commanded step.
    """
    Ts = [np.asarray(T, dtype=float) for T in T_rig_board]
    c = np.asarray(commanded_rad, dtype=float).reshape(-1)
    if len(Ts) < 3:
        raise DegenerateInputError(f"turntable validation needs at least 3 poses; got {len(Ts)}")
    if c.shape[0] != len(Ts):
        raise DegenerateInputError(f"{len(Ts)} board poses but {c.shape[0]} commanded angles; they must pair up")
    if not np.all(np.isfinite(c)):
        raise DegenerateInputError("the commanded angles contain NaN or infinity")
    P = np.asarray(p_board, dtype=float).reshape(-1, 3)
    if P.shape[0] < 1:
        raise DegenerateInputError("turntable validation needs the target's grid points")
    axis = fit_turntable_axis(Ts, c)
    traj = np.stack([P @ T[:3, :3].T + T[:3, 3] for T in Ts])  # (N, M, 3)
    circles = [fit_circle_3d(traj[:, m]) for m in range(P.shape[0])]
    normals = np.array([ci.normal for ci in circles])
    normals *= np.where(normals @ axis.direction >= 0, 1.0, -1.0)[:, None]
    weights = np.array([ci.radius for ci in circles]) ** 2  # small circles fix their normal poorly
    direction = (normals * weights[:, None]).sum(axis=0)
    direction /= np.linalg.norm(direction)
    spread = np.arccos(np.clip(normals @ direction, -1.0, 1.0))
    centres = np.array([ci.centre for ci in circles])
    # the axis passes through every centre along ``direction``: its point is the centres' mean
    point = centres.mean(axis=0)
    v = centres - point
    centre_dist = np.linalg.norm(v - np.outer(v @ direction, direction), axis=1)
    # the axis point nearest the boards' centroid, as fit_turntable_axis reports it
    centroid = traj.reshape(-1, 3).mean(axis=0)
    point = point + direction * float(np.dot(centroid - point, direction))

    # each step's turn about the pose-based axis (rotations fix the direction better than the
    # circles, whose normals carry the positions' noise divided by their radius)
    steps = np.array([
        float(rvec_from_rotation(Ts[k + 1][:3, :3] @ Ts[k][:3, :3].T) @ axis.direction) for k in range(len(Ts) - 1)
    ])
    step_meas = steps
    measured = np.r_[0.0, np.cumsum(step_meas)]
    step_cmd = np.diff(c)
    step_err = step_meas - step_cmd
    moving = np.abs(step_cmd) > 0
    overtravel = float(np.mean(np.sign(step_cmd[moving]) * step_err[moving])) if moving.any() else 0.0
    dc = c - c[0]
    slope = float(np.polyfit(dc, measured, 1)[0]) if np.ptp(dc) > 0 else float("nan")
    all_d = np.concatenate([ci.distances for ci in circles])
    all_h = np.concatenate([ci.out_of_plane for ci in circles])
    return TurntableValidation(
        axis=axis,
        trajectories=traj,
        circles=circles,
        circle_axis_direction=direction,
        circle_axis_point=point,
        circle_rms_m=float(np.sqrt(np.mean(all_d**2))),
        scene_size_m=scene_size_m(traj.reshape(-1, 3)),
        planarity_rms_m=float(np.sqrt(np.mean(all_h**2))),
        normal_spread_rad=float(np.sqrt(np.mean(spread**2))),
        centre_line_rms_m=float(np.sqrt(np.mean(centre_dist**2))),
        commanded_rad=c,
        measured_rad=measured,
        step_commanded_rad=step_cmd,
        step_measured_rad=step_meas,
        step_error_rad=step_err,
        overtravel_rad=overtravel,
        scale_error=slope - 1.0,
    )


# --- linear stages -------------------------------------------------------------------------


@dataclass
class LinearStageValidation:
    """How well board poses match a straight single-axis translation.

    ``direction`` (3,) unit direction of travel in the rig frame (signed with the commanded
    moves); ``straightness_rms_m`` / ``straightness_max_m`` the RMS / largest distance of every
    grid point's positions to its least-squares line; ``rotation_max_rad`` the largest rotation
    of the board relative to the first pose (a carriage should not turn); ``commanded_m`` (N,),
    ``measured_m`` (N,) travel from the first pose along ``direction``; ``step_commanded_m``,
    ``step_measured_m``, ``step_error_m`` (N − 1,); ``scale_error`` relative slope error.
    """

    direction: np.ndarray
    straightness_rms_m: float
    straightness_max_m: float
    rotation_max_rad: float
    commanded_m: np.ndarray
    measured_m: np.ndarray
    step_commanded_m: np.ndarray
    step_measured_m: np.ndarray
    step_error_m: np.ndarray
    scale_error: float

    def to_dict(self) -> dict:
        return {
            "direction_rig": self.direction.tolist(),
            "straightness_rms_m": self.straightness_rms_m,
            "straightness_max_m": self.straightness_max_m,
            "rotation_max_deg": float(np.degrees(self.rotation_max_rad)),
            "commanded_m": self.commanded_m.tolist(),
            "measured_m": self.measured_m.tolist(),
            "step_error_m": self.step_error_m.tolist(),
            "step_error_max_abs_m": float(np.max(np.abs(self.step_error_m))),
            "step_error_mean_m": float(np.mean(self.step_error_m)),
            "scale_error": self.scale_error,
        }


def validate_linear_stage(
    T_rig_board: list[np.ndarray], p_board: np.ndarray, commanded_m: np.ndarray
) -> LinearStageValidation:
    """Straightness and step length of a linear stage from board poses (N ≥ 3 of (4, 4)), grid
    points ``p_board`` (M, 3) and the commanded positions along the axis (N,) in metres.

    Each grid point's positions are fitted with a 3-D line (principal direction of the centred
    positions); travel is measured along the mean direction.
    """
    Ts = [np.asarray(T, dtype=float) for T in T_rig_board]
    c = np.asarray(commanded_m, dtype=float).reshape(-1)
    if len(Ts) < 3 or c.shape[0] != len(Ts):
        raise DegenerateInputError(
            f"linear-stage validation needs at least 3 poses paired with commanded positions; "
            f"got {len(Ts)} poses and {c.shape[0]} positions"
        )
    if np.ptp(c) <= 0:
        raise DegenerateInputError("the commanded positions do not move; capture a sweep of the stage")
    P = np.asarray(p_board, dtype=float).reshape(-1, 3)
    traj = np.stack([P @ T[:3, :3].T + T[:3, 3] for T in Ts])
    dists, dirs = [], []
    for m in range(P.shape[0]):
        _, d, dist = _line_fit(traj[:, m])
        dirs.append(d * (1.0 if np.dot(traj[-1, m] - traj[0, m], d) * (c[-1] - c[0]) >= 0 else -1.0))
        dists.append(dist)
    direction = np.mean(dirs, axis=0)
    direction /= np.linalg.norm(direction)
    origin = traj.mean(axis=1)  # (N, 3) centroid of the grid at each pose
    measured = (origin - origin[0]) @ direction
    rot = [rotation_angle_between(Ts[0], T) for T in Ts[1:]]
    d_all = np.concatenate(dists)
    step_cmd = np.diff(c)
    step_meas = np.diff(measured)
    slope = float(np.polyfit(c - c[0], measured, 1)[0])
    return LinearStageValidation(
        direction=direction,
        straightness_rms_m=float(np.sqrt(np.mean(d_all**2))),
        straightness_max_m=float(d_all.max()),
        rotation_max_rad=float(max(rot)),
        commanded_m=c - c[0],
        measured_m=measured,
        step_commanded_m=step_cmd,
        step_measured_m=step_meas,
        step_error_m=step_meas - step_cmd,
        scale_error=slope - 1.0,
    )


def rotation_angle_between(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle (rad) of the rotation between two poses (4, 4)."""
    return float(np.linalg.norm(rvec_from_rotation(T_b[:3, :3] @ T_a[:3, :3].T)))
