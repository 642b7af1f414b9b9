"""Absolute orientation with scale (seed 000 §10.5 task 7; Horn 1987, Umeyama 1991).

Given points a_i (N, 3) measured in one frame (a stereo rig's, possibly with unit baseline)
and the same points b_i (N, 3) in another frame (the world the user gives), find the
similarity b ≈ s R a + t minimising Σ |b_i − (s R a_i + t)|². With centroids ā, b̄, centred
points a'_i, b'_i, their variance σ_a² = Σ|a'_i|²/N and covariance Σ = Σ b'_i a'_iᵀ / N with
SVD U D Vᵀ (Umeyama eqs. 38–42):

    S = diag(1, 1, det(U) det(V)),   R = U S Vᵀ,   s = tr(D S) / σ_a²,   t = b̄ − s R ā       (A1)

S keeps R a proper rotation even for noisy, nearly planar points.

Task 7 for a calibrated rig (:func:`world_from_points`, :func:`world_from_view`): the user's world
frame given by known world coordinates of board corners at one marked board pose (the rig-frame
coordinates of those corners follow from the view's ``T_rig_board``), or by the board of a marked
view itself. The rig, already metric, is registered rigidly (``with_scale=False``); the
similarity's scale is reported beside it, since a scale other than 1 says that the board's and
the world's lengths disagree (a wrong square size or a wrong unit).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import DegenerateInputError, InputError
from .geometry import invert_T, make_T


@dataclass
class Similarity:
    """b = scale · R a + t: ``scale``, ``R`` (3, 3), ``t`` (3,), and the fit's ``rms`` (units of b)
    with the residuals ``residuals`` (N, 3)."""

    scale: float
    R: np.ndarray
    t: np.ndarray
    rms: float
    residuals: np.ndarray

    def T(self) -> np.ndarray:
        """The rigid part (4, 4), for points already scaled: b = T @ (scale · a)."""
        return make_T(self.R, self.t)

    def apply(self, a: np.ndarray) -> np.ndarray:
        """Map points a (N, 3) into the frame of b."""
        return self.scale * np.asarray(a, dtype=float) @ self.R.T + self.t


def absolute_orientation(a: np.ndarray, b: np.ndarray, *, with_scale: bool = True) -> Similarity:
    """Eq. (A1): the similarity (or, with ``with_scale=False``, the rigid motion) taking a to b.

    Raises DegenerateInputError for fewer than 3 points or points on one line.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise InputError(f"absolute orientation needs two (N, 3) point sets of one shape, got {a.shape}, {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError("absolute orientation: the points contain NaN or infinity")
    n = a.shape[0]
    if n < 3:
        raise DegenerateInputError(f"absolute orientation needs at least 3 points, got {n}")
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - ma, b - mb
    sv = np.linalg.svd(ac, compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-300):
        raise DegenerateInputError(
            "the points of the absolute orientation lie on one line; give at least 3 points not on a line"
        )
    var_a = float(np.sum(ac**2) / n)
    U, D, Vt = np.linalg.svd(bc.T @ ac / n)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R = U @ S @ Vt
    s = float(np.sum(D * np.diag(S)) / var_a) if with_scale else 1.0
    t = mb - s * R @ ma
    res = b - (s * a @ R.T + t)
    return Similarity(scale=s, R=R, t=t, rms=float(np.sqrt(np.mean(np.sum(res**2, axis=1)))), residuals=res)


@dataclass
class WorldFrame:
    """A user's world frame for a rig: ``T_world_rig`` (4, 4) maps rig points into the world
    (metres); ``source`` what gave it; ``points`` how many points were registered (0 for a view),
    ``rms_m`` their residual RMS (metres) and ``scale`` the similarity's scale (world / rig);
    ``residuals_m`` (N, 3)."""

    T_world_rig: np.ndarray
    source: str
    points: int = 0
    rms_m: float = 0.0
    scale: float = 1.0
    residuals_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def T_world_cam(self, T_rig_cam: np.ndarray) -> np.ndarray:
        """A camera's pose in the world (4, 4) from its ``T_rig_cam``."""
        return self.T_world_rig @ np.asarray(T_rig_cam, dtype=float)


def world_from_view(T_rig_board: np.ndarray, view: str) -> WorldFrame:
    """The board of a marked view as the world: ``T_world_rig = T_rig_board⁻¹`` (exact)."""
    return WorldFrame(invert_T(np.asarray(T_rig_board, dtype=float)), f"the board of view {view}")


def world_from_points(
    T_rig_board: np.ndarray, board_ids: np.ndarray, p_board: np.ndarray, world: dict[int, np.ndarray], view: str
) -> WorldFrame:
    """The world frame from known world coordinates ``world`` {corner id: (3,) metres} of board
    corners (``board_ids`` (M,), ``p_board`` (M, 3) the target's) at the marked view's pose
    ``T_rig_board``: eq. (A1) without scale from the rig coordinates of those corners to the world
    ones, with the scale of eq. (A1) reported. InputError for an id the target lacks."""
    index = {int(i): k for k, i in enumerate(np.asarray(board_ids).reshape(-1))}
    unknown = sorted(i for i in world if i not in index)
    if unknown:
        raise InputError(f"corner id {unknown[0]} is not on the target (ids 0..{len(index) - 1}); "
                         "give the world points of the target's corners by their ids")
    ids = sorted(world)
    T = np.asarray(T_rig_board, dtype=float)
    a = np.asarray(p_board, dtype=float)[[index[i] for i in ids]] @ T[:3, :3].T + T[:3, 3]
    b = np.array([np.asarray(world[i], dtype=float).reshape(3) for i in ids])
    rigid = absolute_orientation(a, b, with_scale=False)
    similar = absolute_orientation(a, b, with_scale=True)
    return WorldFrame(rigid.T(), f"{len(ids)} world points on the board of view {view}", len(ids), rigid.rms,
                      similar.scale, rigid.residuals)
