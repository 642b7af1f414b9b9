"""Bundle adjustment of cameras and board poses (seed 000 §10.4 generalised to many views and cameras).

One rigid rig of cameras ``cam0 … camN`` (``rig`` is the first camera's frame) sees a planar or
3-D target in views ``v``. The unknowns are each camera's model parameters (those left free),
the camera-to-rig transforms (the first camera's is the identity) and one board pose
``T_rig_board`` per view. Residuals are ``project(T_cam_rig T_rig_board p_board) − q`` in pixels.
The Jacobian is analytic (model Jacobians chained with the pose Jacobians of
``calib/geometry.py``), computed for all views of a camera at once.

Two solvers reach the same optimum by the same Levenberg–Marquardt step control:

- ``solver="schur"`` (default): the corners of each camera are stacked view by view into a
  padded (views, corners) box, and the normal equations are formed in blocks — intrinsics and
  rig transforms dense, board poses as 6×6 blocks — and the poses eliminated by a batched
  Schur complement (:func:`rigcal.calib.schur.solve_least_squares_schur`). The covariance of
  the intrinsics and rig transforms is the inverse of the reduced system at the optimum.
- ``solver="sparse"``: the previous path, one scipy.sparse Jacobian of every corner and a
  general sparse LU of the normal equations (:func:`rigcal.calib.lsq.solve_least_squares`);
  kept to check the structured one against it.

Outlier rejection (``outliers="reject"``) re-solves after removing every corner whose residual
norm exceeds ``k`` robust standard deviations, until the set of outliers no longer changes. A
view left with fewer than :data:`MIN_VIEW_CORNERS` corners by a rejection round no longer fixes
its pose: it is left out (its observations' residuals NaN, no corner of it an inlier), named with
the reason in :attr:`BundleResult.skipped_views`, and the rest solved again from where the
solve stood, never fatal to the run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from .errors import DegenerateInputError, InputError
from .geometry import (
    T_from_rvec_tvec,
    invert_T,
    left_jacobians_so3,
    rotations_from_rvecs,
    rvec_tvec_from_T,
    skew,
    transform_points_jacobians,
)
from .lsq import LeastSquaresResult, solve_least_squares
from .models.base import CameraModel
from .models.pinhole import PinholeOpenCV
from .schur import Linearization, ResidualFamily, SchurLayout, solve_least_squares_schur
from .trace import NULL_TRACE, Trace

__all__ = [
    "BoardObservation",
    "BundleResult",
    "IntrinsicsParameterization",
    "LeastSquaresResult",
    "bundle_adjust",
    "solve_least_squares",
]


@dataclass
class BoardObservation:
    """Corners of view ``view`` seen by ``camera``: ids (N,), pixels q (N, 2), board points (N, 3) in metres."""

    camera: str
    view: int
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray

    def __post_init__(self) -> None:
        self.ids = np.asarray(self.ids, dtype=int).reshape(-1)
        self.q = np.asarray(self.q, dtype=float).reshape(-1, 2)
        self.p_board = np.asarray(self.p_board, dtype=float).reshape(-1, 3)
        n = self.ids.shape[0]
        if self.q.shape[0] != n or self.p_board.shape[0] != n:
            raise InputError(
                f"observation {self.camera}/view {self.view}: {n} ids, {self.q.shape[0]} pixels and "
                f"{self.p_board.shape[0]} board points must be as many"
            )
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.p_board))):
            raise InputError(f"observation {self.camera}/view {self.view} contains NaN or infinity")


@dataclass
class IntrinsicsParameterization:
    """Maps the free intrinsic vector z (F,) of one camera to its full parameters: ``base + A @ z``.

    ``free`` lists the parameters that move; ``ties`` maps a parameter to ``(source, ratio)``
    so that it stays ``ratio ×`` the source (OpenCV's CALIB_FIX_ASPECT_RATIO is ``fy: (fx, fy/fx)``).
    """

    model: CameraModel
    free: Sequence[str]
    ties: dict[str, tuple[str, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = list(self.model.param_names)
        for n in list(self.free) + list(self.ties):
            if n not in names:
                raise InputError(f"{self.model.name} has no parameter {n!r}; it has {', '.join(names)}")
        self.free = [n for n in names if n in self.free and n not in self.ties]
        A = np.zeros((len(names), len(self.free)))
        for j, n in enumerate(self.free):
            A[names.index(n), j] = 1.0
        for n, (src, ratio) in self.ties.items():
            if src not in self.free:
                raise InputError(f"{n} is tied to {src}, which is not free")
            A[names.index(n), self.free.index(src)] = ratio
        self.A = A
        base = self.model.params.copy()
        base -= A @ self.z0()
        self.base = base

    def z0(self) -> np.ndarray:
        names = list(self.model.param_names)
        return np.array([self.model.params[names.index(n)] for n in self.free])

    def params(self, z: np.ndarray) -> np.ndarray:
        return self.base + self.A @ z


@dataclass
class BundleResult:
    """The optimum of :func:`bundle_adjust`.

    ``sigma[cam][param]`` one standard deviation of each free parameter; ``residuals[i]`` (N_i, 2)
    px for ``observations[i]`` (outliers included, flagged in ``inlier_masks[i]``); ``rms_px`` per
    camera and ``view_rms_px[(cam, view)]`` over inliers; ``outliers`` as (camera, view, id, |r| px).
    """

    models: dict[str, CameraModel]
    T_rig_cam: dict[str, np.ndarray]
    T_rig_board: dict[int, np.ndarray]
    sigma: dict[str, dict[str, float]]
    sigma_rig: dict[str, np.ndarray]
    residuals: list[np.ndarray]
    inlier_masks: list[np.ndarray]
    rms_px: dict[str, float]
    view_rms_px: dict[tuple[str, int], float]
    view_points: dict[tuple[str, int], int]
    rms_total_px: float
    outliers: list[tuple[str, int, int, float]]
    lsq: LeastSquaresResult
    rounds: int
    #: views left out by outlier rejection (fewer than MIN_VIEW_CORNERS corners kept): view -> reason
    skipped_views: dict[int, str] = field(default_factory=dict)


#: the fewest corners a view must keep for its six pose unknowns to be fixed (4 board points in
#: general position, 8 equations)
MIN_VIEW_CORNERS = 4


class _Layout:
    """Column layout of the unknowns: intrinsics per camera, rig transforms, view poses."""

    def __init__(self, cams: list[str], params: dict[str, IntrinsicsParameterization],
                 optimize_rig: bool, views: list[int]) -> None:
        self.cams = cams
        col = 0
        self.intr: dict[str, slice] = {}
        for c in cams:
            f = len(params[c].free)
            self.intr[c] = slice(col, col + f)
            col += f
        self.rig: dict[str, slice] = {}
        if optimize_rig:
            for c in cams[1:]:
                self.rig[c] = slice(col, col + 6)
                col += 6
        self.view: dict[int, slice] = {}
        for v in views:
            self.view[v] = slice(col, col + 6)
            col += 6
        self.size = col


def _cross_rows(v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """v × a_k for each row k of a: v (N, 3), a (N, 2, 3) -> (N, 2, 3); equals −a_k [v]×, so that
    ``a (−[v]× J_l) = (v × a) J_l``."""
    out = np.empty_like(a)
    v0, v1, v2 = (v[:, None, i] for i in range(3))
    a0, a1, a2 = a[:, :, 0], a[:, :, 1], a[:, :, 2]
    out[:, :, 0] = v1 * a2 - v2 * a1
    out[:, :, 1] = v2 * a0 - v0 * a2
    out[:, :, 2] = v0 * a1 - v1 * a0
    return out


#: r @ _SKEW is [r]× (3, 3) flattened row by row, for many r (V, 3) in one product
_SKEW = np.zeros((3, 9))
_SKEW[2, 1], _SKEW[1, 2], _SKEW[2, 3] = -1.0, 1.0, 1.0
_SKEW[0, 5], _SKEW[1, 6], _SKEW[0, 7] = -1.0, -1.0, 1.0


def _rotations_and_left_jacobians(rv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations R (V, 3, 3) and left Jacobians J_l (V, 3, 3) of rotation vectors rv (V, 3), together.

    With θ = |r|, K = [r]× and K² = r rᵀ − θ² I:

        R   = I + (sin θ / θ) K + ((1 − cos θ) / θ²) K²        (Rodrigues)
        J_l = I + ((1 − cos θ) / θ²) K + ((θ − sin θ) / θ³) K²

    with 1 − cos θ = 2 sin²(θ/2) (no cancellation) and the series 1 − θ²/6 + θ⁴/120,
    ½ − θ²/24 + θ⁴/720, ⅙ − θ²/120 + θ⁴/5040 below θ = 10⁻² (truncation < 10⁻¹⁵ relative):
    the values of :func:`~rigcal.calib.geometry.rotations_from_rvecs` and
    :func:`~rigcal.calib.geometry.left_jacobians_so3` to rounding, in a dozen array operations.
    """
    t2 = np.einsum("ij,ij->i", rv, rv)
    th = np.sqrt(t2)
    small = th < 1e-2
    if small.any():
        safe = np.where(small, 1.0, th)
        s, h = np.sin(safe), np.sin(0.5 * safe) / safe
        t4 = t2 * t2
        a = np.where(small, 1.0 - t2 / 6.0 + t4 / 120.0, s / safe)
        b = np.where(small, 0.5 - t2 / 24.0 + t4 / 720.0, 2.0 * h * h)
        c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0, (safe - s) / (safe * t2 + small))
    else:
        s, h = np.sin(th), np.sin(0.5 * th) / th
        a, b, c = s / th, 2.0 * h * h, (th - s) / (th * t2)
    K = (rv @ _SKEW).reshape(-1, 3, 3)
    rr = rv[:, :, None] * rv[:, None, :]
    R = a[:, None, None] * K + b[:, None, None] * rr
    Jl = b[:, None, None] * K + c[:, None, None] * rr
    d = np.arange(3)
    R[:, d, d] += (1.0 - b * t2)[:, None]
    Jl[:, d, d] += (1.0 - c * t2)[:, None]
    return R, Jl


class _Boxes:
    """The corners of each camera stacked observation by observation into a padded box.

    Camera c's O_c observations of up to L_c corners give board points ``p`` (O_c, L_c, 3),
    pixels ``q`` (O_c, L_c, 2) and ``valid`` (O_c, L_c); padding repeats an observation's first
    corner (so that it projects like a real one) and is never active. With every view's pose
    ``T_rig_board = (R_v, t_v)`` and the camera's ``T_cam_rig = (R_c, t_c)``:

        p_rig = R_v p + t_v,   p_cam = R_c p_rig + t_c,   r = project(p_cam) − q,

        ∂r/∂(rv_v, t_v) = Jp R_c [−[R_v p]× J_l(rv_v), I],   ∂r/∂(rv_c, t_c) = Jp [−[R_c p_rig]× J_l(rv_c), I],

    with Jp = ∂project/∂p_cam (2, 3) and J_l the left Jacobian of SO(3); the row products
    ``−a [v]×`` are evaluated as cross products ``v × a``.
    """

    def __init__(self, observations: list[BoardObservation], cams: list[str], view_pos: dict[int, int],
                 layout: _Layout, pz: dict[str, IntrinsicsParameterization],
                 T_cam_rig0: dict[str, np.ndarray]) -> None:
        self.cams, self.layout, self.T_cam_rig0, self.ref = cams, layout, T_cam_rig0, cams[0]
        self._at: np.ndarray | None = None  # the x of the cached points
        self._cache: dict[int, tuple] = {}
        self.sizes = [o.ids.size for o in observations]
        self.v0 = min((s.start for s in layout.view.values()), default=layout.size)
        self.index: list[list[int]] = []
        self.views: list[np.ndarray] = []
        self.p: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.valid: list[np.ndarray] = []
        for c in cams:
            idx = [i for i, o in enumerate(observations) if o.camera == c]
            O, L = len(idx), max((self.sizes[i] for i in idx), default=0)
            p, q, valid = np.zeros((O, L, 3)), np.zeros((O, L, 2)), np.zeros((O, L), dtype=bool)
            for k, i in enumerate(idx):
                o, n = observations[i], self.sizes[i]
                p[k, :n], q[k, :n], valid[k, :n] = o.p_board, o.q, True
                if 0 < n < L:
                    p[k, n:], q[k, n:] = o.p_board[0], o.q[0]
            self.index.append(idx)
            self.views.append(np.array([view_pos[observations[i].view] for i in idx], dtype=int))
            self.p.append(p)
            self.q.append(q)
            self.valid.append(valid)
        # the free-intrinsics map of each camera, skipped when it is the identity; ``used`` the
        # parameters it reads (None: all), ``A_used`` its rows of them (None: the identity)
        self.A: dict[str, np.ndarray | None] = {}
        self.used: dict[str, np.ndarray | None] = {}
        self.A_used: dict[str, np.ndarray | None] = {}
        for c in cams:
            A = pz[c].A
            self.A[c] = None if A.shape[0] == A.shape[1] and np.array_equal(A, np.eye(A.shape[0])) else A
            used = np.flatnonzero(np.any(A != 0, axis=1))
            self.used[c] = used if used.size < A.shape[0] else None
            Au = A[used]
            self.A_used[c] = None if Au.shape[0] == Au.shape[1] and np.array_equal(Au, np.eye(Au.shape[0])) else Au

    def families(self, masks: list[np.ndarray]) -> list[ResidualFamily]:
        """One family per camera: its global columns (free intrinsics, then its rig transform)."""
        layout = self.layout
        out = []
        for ci, c in enumerate(self.cams):
            active = self.valid[ci].copy()
            for k, i in enumerate(self.index[ci]):
                active[k, : self.sizes[i]] &= masks[i]
            cols = np.arange(layout.intr[c].start, layout.intr[c].stop)
            if c in layout.rig:
                cols = np.r_[cols, np.arange(layout.rig[c].start, layout.rig[c].stop)]
            out.append(ResidualFamily(cols=cols, blocks=self.views[ci], active=active))
        return out

    def _points(self, x: np.ndarray, ci: int):
        """p_rig's rotated part R_v p (O, L, 3), p_cam (O, L, 3), R_c (or None), R_c p_rig, poses (O, 6),
        J_l of the poses (O, 3, 3), J_l of the rig rotation (3, 3) or None.

        Kept for the last ``x``: the solver linearizes at the point whose residuals it has just
        evaluated, which then costs no second transformation of the points.
        """
        if self._at is None or not np.array_equal(self._at, x):
            self._at, self._cache = x.copy(), {}
        if ci in self._cache:
            return self._cache[ci]
        c = self.cams[ci]
        pose = x[self.v0:].reshape(-1, 6)[self.views[ci]]
        Rv, Jv = _rotations_and_left_jacobians(pose[:, :3])
        Rp = np.matmul(self.p[ci], Rv.transpose(0, 2, 1))
        p_rig = Rp + pose[:, None, 3:]
        if c == self.ref:
            out = Rp, p_rig, None, None, pose, Jv, None
        elif c not in self.layout.rig:
            Tcr = self.T_cam_rig0[c]
            Rcp = p_rig @ Tcr[:3, :3].T
            out = Rp, Rcp + Tcr[:3, 3], Tcr[:3, :3], Rcp, pose, Jv, None
        else:
            rs = x[self.layout.rig[c]]
            Rc, Jc = _rotations_and_left_jacobians(rs[None, :3])
            Rcp = p_rig @ Rc[0].T
            out = Rp, Rcp + rs[3:], Rc[0], Rcp, pose, Jv, Jc[0]
        self._cache[ci] = out
        return out

    def residuals(self, x: np.ndarray, models: dict[str, CameraModel]) -> list[np.ndarray]:
        """Residuals r (O_c, L_c, 2) px of every camera's box."""
        out = []
        for ci, c in enumerate(self.cams):
            O, L = self.valid[ci].shape
            p_cam = self._points(x, ci)[1]
            out.append(models[c].project(p_cam.reshape(-1, 3)).reshape(O, L, 2) - self.q[ci])
        return out

    def linearize(self, x: np.ndarray, models: dict[str, CameraModel]) -> list[Linearization]:
        """Residuals and Jacobians of every camera's box (see the class text for the chain rule)."""
        layout = self.layout
        out = []
        for ci, c in enumerate(self.cams):
            O, L = self.valid[ci].shape
            Rp, p_cam, Rc, Rcp, pose, Jl, Jl_rig = self._points(x, ci)
            A = self.A[c]
            if self.used[c] is not None and isinstance(models[c], PinholeOpenCV):
                # only the columns of the parameters that move (or are tied to one that does)
                q, Jp, Jk = models[c].project_jacobians(p_cam.reshape(-1, 3), self.used[c])
                A = self.A_used[c]
            else:
                q, Jp, Jk = models[c].project_jacobians(p_cam.reshape(-1, 3))
            r = q.reshape(O, L, 2) - self.q[ci]
            # d q / d p_rig (O L, 2, 3); products with one 3×3 matrix go observation by
            # observation, (2L, 3) @ (3, 3), not as O L tiny (2, 3) @ (3, 3) products
            JpM = Jp if Rc is None else (Jp.reshape(O, 2 * L, 3) @ Rc).reshape(O * L, 2, 3)
            F = Jk.shape[2] if A is None else A.shape[1]
            Gf = F + (6 if c in layout.rig else 0)
            J = np.empty((O * L, 2, Gf + 6))  # [free intrinsics, rig rv, rig t, view rv, view t]
            if A is None:
                J[:, :, :F] = Jk
            else:
                J[:, :, :F] = (Jk.reshape(O, 2 * L, -1) @ A).reshape(O * L, 2, F)
            if c in layout.rig:
                Cr = _cross_rows(Rcp.reshape(-1, 3), Jp).reshape(O, 2 * L, 3)
                J[:, :, F:F + 3] = (Cr @ Jl_rig).reshape(O * L, 2, 3)
                J[:, :, F + 3:Gf] = Jp
            C = _cross_rows(Rp.reshape(-1, 3), JpM).reshape(O, 2 * L, 3)
            J[:, :, Gf:Gf + 3] = np.matmul(C, Jl).reshape(O * L, 2, 3)
            J[:, :, Gf + 3:] = JpM
            out.append(Linearization(r=r, J=J.reshape(O, L, 2, Gf + 6)))
        return out

    def flat(self, rs: list[np.ndarray]) -> np.ndarray:
        """The boxes' residuals back in observation order, padding dropped: (2N,)."""
        parts: list[np.ndarray] = [np.zeros((0, 2))] * len(self.sizes)
        for ci in range(len(self.cams)):
            for k, i in enumerate(self.index[ci]):
                parts[i] = rs[ci][k, : self.sizes[i]]
        return np.concatenate(parts).reshape(-1) if parts else np.zeros(0)


def bundle_adjust(
    models: dict[str, CameraModel],
    T_rig_cam: dict[str, np.ndarray],
    T_rig_board: dict[int, np.ndarray],
    observations: list[BoardObservation],
    *,
    free: dict[str, Sequence[str]] | None = None,
    ties: dict[str, dict[str, tuple[str, float]]] | None = None,
    optimize_rig: bool = True,
    outliers: str = "keep",
    outlier_k: float = 4.0,
    loss: str = "linear",
    loss_scale_px: float = 1.0,
    max_iterations: int = 200,
    solver: str = "schur",
    ftol: float = 1e-15,
    covariance: bool = True,
    trace: Trace = NULL_TRACE,
) -> BundleResult:
    """Refine models, camera-to-rig transforms and board poses jointly.

    ``models`` / ``T_rig_cam`` (4, 4) per camera name, the first camera being the rig frame;
    ``T_rig_board`` (4, 4) per view; ``free[cam]`` the parameters that move (default all);
    ``ties[cam]`` parameters tied to others (see :class:`IntrinsicsParameterization`);
    ``outliers``: ``keep`` (plain least squares, as OpenCV) or ``reject`` (a view that keeps
    fewer than :data:`MIN_VIEW_CORNERS` corners is left out and named in ``skipped_views``); ``solver``:
    ``schur`` (poses eliminated block by block) or ``sparse`` (the general sparse solver, slower,
    same optimum; see the module text); ``ftol``: the relative cost drop below which an iteration
    ends the solve (the default iterates to rounding; a start for a later joint bundle needs
    less); ``covariance=False`` skips σ and the covariance (``sigma`` is NaN then), for a result
    that is only a start.
    """
    if outliers not in ("keep", "reject"):
        raise InputError(f"outliers must be 'keep' or 'reject', got {outliers!r}")
    if solver not in ("schur", "sparse"):
        raise InputError(f"solver must be 'schur' or 'sparse', got {solver!r}")
    cams = list(models)
    if not cams:
        raise InputError("bundle_adjust needs at least one camera")
    for o in observations:
        if o.camera not in models:
            raise InputError(f"observation names camera {o.camera!r}, which is not in the rig {cams}")
        if o.view not in T_rig_board:
            raise InputError(f"observation names view {o.view}, which has no initial pose")
    views = sorted({o.view for o in observations})
    pz = {
        c: IntrinsicsParameterization(
            models[c], (free or {}).get(c, models[c].param_names), (ties or {}).get(c, {})
        )
        for c in cams
    }
    layout = _Layout(cams, pz, optimize_rig and len(cams) > 1, views)
    ref = cams[0]
    T_cam_rig0 = {c: invert_T(T_rig_cam[c]) for c in cams}

    view_pos = {v: i for i, v in enumerate(views)}
    view_cols = np.array([layout.view[v].start for v in views], dtype=int)
    x0 = np.zeros(layout.size)
    for c in cams:
        x0[layout.intr[c]] = pz[c].z0()
    for c, s in layout.rig.items():
        rv, tv = rvec_tvec_from_T(T_cam_rig0[c])
        x0[s] = np.r_[rv, tv]
    if views:  # every pose at once: (rvec, tvec) of T_rig_board, rvec's angle in [0, π]
        T0 = np.array([np.asarray(T_rig_board[v], dtype=float) for v in views])
        rv0 = Rotation.from_matrix(T0[:, :3, :3]).as_rotvec().reshape(-1, 3)
        x0[view_cols[:, None] + np.arange(6)] = np.concatenate([rv0, T0[:, :3, 3]], axis=1)

    masks = [np.ones(o.ids.shape[0], dtype=bool) for o in observations]

    def unpack_models(x: np.ndarray) -> dict[str, CameraModel]:
        return {c: models[c].with_params(pz[c].params(x[layout.intr[c]])) for c in cams}

    # every corner of every observation, flattened in observation order (residual row order)
    P_all = np.concatenate([o.p_board for o in observations]) if observations else np.zeros((0, 3))
    q_all = np.concatenate([o.q for o in observations]) if observations else np.zeros((0, 2))
    cam_of_pt = np.concatenate([np.full(o.ids.size, cams.index(o.camera)) for o in observations])
    view_of_pt = np.concatenate([np.full(o.ids.size, view_pos[o.view]) for o in observations])
    eye3 = np.eye(3)

    def build(x: np.ndarray, active: list[np.ndarray]):
        """Residuals (2M,) of the active corners and their sparse Jacobian (2M, unknowns)."""
        cur = unpack_models(x)
        act = np.concatenate(active)
        row_of = np.cumsum(act) - 1
        n_act = int(act.sum())
        pose = x[view_cols[:, None] + np.arange(6)]  # (V, 6)
        Rv = rotations_from_rvecs(pose[:, :3])
        Jl = left_jacobians_so3(pose[:, :3])
        res = np.empty((n_act, 2))
        rows_i, cols_i, vals = [], [], []
        for ci, c in enumerate(cams):
            sel = np.flatnonzero(act & (cam_of_pt == ci))
            n = sel.size
            if n == 0:
                continue
            vp = view_of_pt[sel]
            Rp = np.einsum("nij,nj->ni", Rv[vp], P_all[sel])
            p_rig = Rp + pose[vp, 3:]
            Jv = np.concatenate([-skew(Rp) @ Jl[vp], np.broadcast_to(eye3, (n, 3, 3))], axis=2)  # (n,3,6)
            Jrig = None
            if c == ref:
                p_cam, Jview = p_rig, Jv
            elif c not in layout.rig:
                Tcr = T_cam_rig0[c]
                p_cam = p_rig @ Tcr[:3, :3].T + Tcr[:3, 3]
                Jview = Tcr[:3, :3] @ Jv
            else:
                rs = x[layout.rig[c]]
                p_cam, Jc_r, Rc = transform_points_jacobians(rs[:3], rs[3:], p_rig)
                Jrig = np.concatenate([Jc_r, np.broadcast_to(eye3, (n, 3, 3))], axis=2)
                Jview = Rc @ Jv
            q, Jp, Jk = cur[c].project_jacobians(p_cam)
            r = row_of[sel]
            res[r] = q - q_all[sel]
            rows2 = 2 * r[:, None] + np.arange(2)  # (n, 2)
            blocks = [(np.arange(layout.intr[c].start, layout.intr[c].stop)[None, :], Jk @ pz[c].A)]
            if Jrig is not None:
                blocks.append((np.arange(layout.rig[c].start, layout.rig[c].stop)[None, :], Jp @ Jrig))
            blocks.append((view_cols[vp][:, None] + np.arange(6), Jp @ Jview))
            for cols, B in blocks:  # cols (1 or n, k); B (n, 2, k)
                k = B.shape[2]
                if k == 0:
                    continue
                rows_i.append(np.broadcast_to(rows2[:, :, None], (n, 2, k)).ravel())
                cols_i.append(np.broadcast_to(cols[:, None, :], (n, 2, k)).ravel())
                vals.append(B.ravel())
        J = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows_i), np.concatenate(cols_i))),
            shape=(2 * n_act, layout.size),
        )
        return res.ravel(), J

    obs_cam = np.array([cams.index(o.camera) for o in observations], dtype=int)
    obs_view = np.array([view_pos[o.view] for o in observations], dtype=int)

    def check_views(active: list[np.ndarray]) -> None:
        kept = np.array([int(m.sum()) for m in active], dtype=float)
        per_cam = np.bincount(obs_cam, kept, minlength=len(cams))
        per_view = np.bincount(obs_view, kept, minlength=len(views))
        for c, n in zip(cams, per_cam.astype(int)):
            if n < 4:
                raise DegenerateInputError(f"camera {c} has {n} usable corners; it needs views of the board")
        for v, n in zip(views, per_view.astype(int)):
            if n < 4:
                raise DegenerateInputError(
                    f"view {v} keeps {n} corners after outlier rejection; drop the view or recapture it"
                )

    # covariance only for intrinsics and rig (cheap); views are many and rarely wanted
    cov_idx = np.arange(layout.view[views[0]].start) if views else True
    x = x0
    rounds = 0
    outlier_list: list[tuple[str, int, int, float]] = []
    trace.stage("bundle/start", cameras=cams, views=len(views), points=sum(o.ids.size for o in observations))
    boxes = _Boxes(observations, cams, view_pos, layout, pz, T_cam_rig0) if solver == "schur" else None

    def residuals_all(x: np.ndarray) -> np.ndarray:
        """Residuals (2N,) of every corner, outliers included, in observation order."""
        if boxes is None:
            return build(x, [np.ones_like(m) for m in masks])[0]
        return boxes.flat(boxes.residuals(x, unpack_models(x)))

    while True:
        rounds += 1
        if rounds > 1:
            kept = np.bincount(obs_view, [int(m.sum()) for m in masks], minlength=len(views)).astype(int)
            seen = np.bincount(obs_view, [m.size for m in masks], minlength=len(views)).astype(int)
            low = {views[i]: (int(kept[i]), int(seen[i])) for i in np.flatnonzero(kept < MIN_VIEW_CORNERS)}
            if low and len(low) < len(views):
                return _without_views(low, x, unpack_models, layout, cams, T_rig_cam, view_cols, view_pos,
                                      observations, rounds - 1, trace, dict(
                                          free=free, ties=ties, optimize_rig=optimize_rig, outliers=outliers,
                                          outlier_k=outlier_k, loss=loss, loss_scale_px=loss_scale_px,
                                          max_iterations=max_iterations, solver=solver, ftol=ftol,
                                          covariance=covariance))
        check_views(masks)
        if boxes is None:
            result = solve_least_squares(
                lambda xx: build(xx, masks), x, loss=loss, f_scale=loss_scale_px,
                max_iterations=max_iterations, covariance=cov_idx if covariance else False, ftol=ftol,
                trace=trace,
                trace_name=f"bundle/round{rounds}",
            )
        else:
            fams = boxes.families(masks)
            G = layout.view[views[0]].start if views else layout.size
            result = solve_least_squares_schur(
                lambda xx: boxes.residuals(xx, unpack_models(xx)),
                lambda xx: boxes.linearize(xx, unpack_models(xx)),
                x, SchurLayout(G, len(views), 6, fams), loss=loss, f_scale=loss_scale_px,
                max_iterations=max_iterations, ftol=ftol, covariance=covariance, trace=trace,
                trace_name=f"bundle/round{rounds}",
            )
        x = result.x
        if outliers == "keep" or rounds >= 20:
            break
        # robust scale: per-coordinate sigma from the current inliers
        r_all = residuals_all(x)
        norms = np.linalg.norm(r_all.reshape(-1, 2), axis=1)
        inl = np.concatenate(masks)
        sigma1 = np.sqrt(np.mean(norms[inl] ** 2) / 2.0)
        new_inl = norms <= outlier_k * sigma1
        if np.array_equal(new_inl, inl):
            break
        start = 0
        for i, o in enumerate(observations):
            n = o.ids.shape[0]
            masks[i] = new_inl[start:start + n].copy()
            start += n

    final_models = unpack_models(x)
    T_rig_cam_out = {ref: np.eye(4)}
    for c in cams[1:]:
        if c in layout.rig:
            s = layout.rig[c]
            T_rig_cam_out[c] = invert_T(T_from_rvec_tvec(x[s][:3], x[s][3:]))
        else:
            T_rig_cam_out[c] = np.asarray(T_rig_cam[c], dtype=float).copy()
    pose_out = x[view_cols[:, None] + np.arange(6)] if views else np.zeros((0, 6))
    R_out = rotations_from_rvecs(pose_out[:, :3])
    T_rig_board_out = {}
    for i, v in enumerate(views):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R_out[i], pose_out[i, 3:]
        T_rig_board_out[v] = T

    residuals, rms, view_rms, view_points = [], {}, {}, {}
    sq = {c: [0.0, 0] for c in cams}
    all_r = residuals_all(x)
    start = 0
    for o, m in zip(observations, masks):
        n = o.ids.shape[0]
        rr = all_r[start:start + 2 * n].reshape(n, 2)
        start += 2 * n
        residuals.append(rr)
        e2 = np.sum(rr[m] ** 2, axis=1)
        sq[o.camera][0] += float(e2.sum())
        sq[o.camera][1] += int(m.sum())
        view_rms[(o.camera, o.view)] = float(np.sqrt(e2.mean())) if e2.size else float("nan")
        view_points[(o.camera, o.view)] = int(m.sum())
        for cid, e in zip(o.ids[~m], np.linalg.norm(rr[~m], axis=1)):
            outlier_list.append((o.camera, o.view, int(cid), float(e)))
        trace.stage("bundle/residuals", camera=o.camera, view=o.view, q=o.q, residuals=rr, inliers=m)
    for c in cams:
        rms[c] = float(np.sqrt(sq[c][0] / max(sq[c][1], 1)))
    total = float(np.sqrt(sum(v[0] for v in sq.values()) / max(sum(v[1] for v in sq.values()), 1)))

    sigma = {c: {n: float(result.sigma[layout.intr[c].start + j]) for j, n in enumerate(pz[c].free)} for c in cams}
    for c in cams:  # tied parameters: sigma of the source scaled by the ratio
        for n, (src, ratio) in pz[c].ties.items():
            sigma[c][n] = abs(ratio) * sigma[c][src]
    sigma_rig = {c: result.sigma[s] for c, s in layout.rig.items()}
    trace.stage("bundle/done", rms_px=total, iterations=result.iterations, rounds=rounds,
                outliers=len(outlier_list))
    return BundleResult(
        models=final_models, T_rig_cam=T_rig_cam_out, T_rig_board=T_rig_board_out, sigma=sigma,
        sigma_rig=sigma_rig, residuals=residuals, inlier_masks=masks, rms_px=rms, view_rms_px=view_rms,
        view_points=view_points,
        rms_total_px=total, outliers=outlier_list, lsq=result, rounds=rounds,
    )


def _without_views(low: dict[int, tuple[int, int]], x: np.ndarray, unpack_models, layout: _Layout, cams: list[str],
                   T_rig_cam: dict[str, np.ndarray], view_cols: np.ndarray, view_pos: dict[int, int],
                   observations: list[BoardObservation], rounds_done: int, trace: Trace,
                   options: dict) -> BundleResult:
    """The bundle solved again without the views of ``low`` (view -> (corners kept, corners
    seen)), started from the solution ``x`` of the rounds so far; the result keeps one entry
    of ``residuals`` / ``inlier_masks`` per observation given (NaN / none for the views left out)."""
    models = unpack_models(x)
    T_out = {cams[0]: np.eye(4)}
    for c in cams[1:]:
        if c in layout.rig:
            s = layout.rig[c]
            T_out[c] = invert_T(T_from_rvec_tvec(x[s][:3], x[s][3:]))
        else:
            T_out[c] = np.asarray(T_rig_cam[c], dtype=float)
    poses = {v: T_from_rvec_tvec(x[view_cols[i]:view_cols[i] + 3], x[view_cols[i] + 3:view_cols[i] + 6])
             for v, i in view_pos.items() if v not in low}
    keep = [i for i, o in enumerate(observations) if o.view not in low]
    trace.stage("bundle/skipped_views", views=sorted(low))
    sub = bundle_adjust(models, T_out, poses, [observations[i] for i in keep], trace=trace, **options)
    residuals: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    it = iter(zip(sub.residuals, sub.inlier_masks))
    for o in observations:
        if o.view in low:
            residuals.append(np.full((o.ids.shape[0], 2), np.nan))
            masks.append(np.zeros(o.ids.shape[0], dtype=bool))
        else:
            r, m = next(it)
            residuals.append(r)
            masks.append(m)
    why = {v: f"{k} of its {n} corners left after outlier rejection, fewer than {MIN_VIEW_CORNERS}"
           for v, (k, n) in low.items()}
    sub.residuals, sub.inlier_masks = residuals, masks
    sub.skipped_views = {**why, **sub.skipped_views}
    sub.rounds += rounds_done
    return sub
