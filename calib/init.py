"""Closed-form starting points for the bundle: Zhang's intrinsics from homographies, board poses.

Zhang, "A flexible new technique for camera calibration", PAMI 2000, §3.1: every view of a
plane gives a homography H = λ K [r1 r2 t]; the two constraints h1ᵀ B h2 = 0 and
h1ᵀ B h1 = h2ᵀ B h2 on B = K⁻ᵀ K⁻¹ are linear in B. Here skew is zero (B12 = 0), which is what
every rigcal model assumes, so two views of different orientation suffice.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from .errors import DegenerateInputError
from .geometry import make_T
from .models.base import CameraModel


def homography(p_xy: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Homography (3, 3) mapping board (x, y) (N, 2) to image points (N, 2), normalised DLT."""
    p_xy = np.asarray(p_xy, dtype=float)
    q = np.asarray(q, dtype=float)
    if p_xy.shape[0] < 4:
        raise DegenerateInputError(f"a homography needs at least 4 points, got {p_xy.shape[0]}")
    H, _ = cv2.findHomography(p_xy, q, 0)
    if H is None or not np.all(np.isfinite(H)):
        raise DegenerateInputError("the board points of a view are collinear; no homography")
    return H


def homographies(p_xy: Sequence[np.ndarray], q: Sequence[np.ndarray]) -> np.ndarray:
    """Homographies (V, 3, 3), board (x, y) -> pixels, of V planar views at once, by normalised DLT.

    ``p_xy[v]`` (N_v, 2) board coordinates (metres) and ``q[v]`` (N_v, 2) pixels; the views may
    have different numbers of corners. Each view's points are moved to their centroid and scaled
    to a mean distance of √2 (Hartley's normalisation), the 2N_v equations

        [x  y  1  0  0  0  −u x  −u y  −u] h = 0,   [0  0  0  x  y  1  −v x  −v y  −v] h = 0

    stacked into A_v, and h the eigenvector of A_vᵀ A_v (9, 9) of least eigenvalue, all views in
    one batched eigendecomposition; H is scaled to unit Frobenius norm with H₃₃ ≥ 0. This is the
    algebraic estimate of Zhang 2000 eq. (2), s m̃ = H M̃, without the per-view nonlinear
    refinement of ``cv2.findHomography``. Raises DegenerateInputError for a view with fewer than
    4 corners or collinear corners.
    """
    V = len(p_xy)
    if V == 0:
        return np.zeros((0, 3, 3))
    n = np.array([len(p) for p in p_xy])
    if np.any(n < 4):
        raise DegenerateInputError(f"a homography needs at least 4 points, got {int(n.min())}")
    L = int(n.max())
    P = np.zeros((V, L, 2))
    Q = np.zeros((V, L, 2))
    for k, (p, qq) in enumerate(zip(p_xy, q)):
        P[k, : n[k]], Q[k, : n[k]] = p, qq
    valid = np.arange(L)[None, :] < n[:, None]  # (V, L); padding weighs nothing

    def normalise(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = X.sum(axis=1) / n[:, None]
        d = np.where(valid, np.hypot(X[..., 0] - c[:, None, 0], X[..., 1] - c[:, None, 1]), 0.0)
        s = np.sqrt(2.0) * n / np.maximum(d.sum(axis=1), 1e-300)
        return (X - c[:, None]) * s[:, None, None], c, s

    Pn, cp, sp = normalise(P)
    Qn, cq, sq = normalise(Q)
    x, y, u, v = Pn[..., 0], Pn[..., 1], Qn[..., 0], Qn[..., 1]
    A = np.zeros((V, L, 2, 9))
    A[:, :, 0, 0], A[:, :, 0, 1], A[:, :, 0, 2] = x, y, 1.0
    A[:, :, 1, 3], A[:, :, 1, 4], A[:, :, 1, 5] = x, y, 1.0
    A[:, :, 0, 6], A[:, :, 0, 7], A[:, :, 0, 8] = -u * x, -u * y, -u
    A[:, :, 1, 6], A[:, :, 1, 7], A[:, :, 1, 8] = -v * x, -v * y, -v
    A[~valid] = 0.0
    A = A.reshape(V, 2 * L, 9)
    ev, E = np.linalg.eigh(np.matmul(A.transpose(0, 2, 1), A))
    # collinear corners leave a second null vector: the two least eigenvalues both vanish
    if np.any(~(ev[:, 1] > 1e-12 * ev[:, -1])):
        raise DegenerateInputError("the board points of a view are collinear; no homography")
    Hn = E[:, :, 0].reshape(V, 3, 3)
    Tp = np.zeros((V, 3, 3))
    Tp[:, 0, 0] = Tp[:, 1, 1] = sp
    Tp[:, :2, 2] = -cp * sp[:, None]
    Tp[:, 2, 2] = 1.0
    Tq_inv = np.zeros((V, 3, 3))
    Tq_inv[:, 0, 0] = Tq_inv[:, 1, 1] = 1.0 / sq
    Tq_inv[:, :2, 2] = cq
    Tq_inv[:, 2, 2] = 1.0
    H = Tq_inv @ Hn @ Tp
    H /= np.linalg.norm(H, axis=(1, 2))[:, None, None] * np.where(H[:, 2, 2] < 0, -1.0, 1.0)[:, None, None]
    if not np.all(np.isfinite(H)):
        raise DegenerateInputError("the board points of a view are collinear; no homography")
    return H


def _v_rows(Hn: np.ndarray) -> np.ndarray:
    """Zhang's constraints (eqs. 3, 4 as v_12ᵀ b = 0, (v_11 − v_22)ᵀ b = 0, eq. 8) of V homographies
    (V, 3, 3): rows (2V, 5) on b = [B11 B22 B13 B23 B33], B12 = 0 (zero skew), with
    v_ij = [h_i1 h_j1, h_i2 h_j2, h_i3 h_j1 + h_i1 h_j3, h_i3 h_j2 + h_i2 h_j3, h_i3 h_j3] (eq. 7)."""

    def v(hi: np.ndarray, hj: np.ndarray) -> np.ndarray:
        return np.stack([
            hi[:, 0] * hj[:, 0],
            hi[:, 1] * hj[:, 1],
            hi[:, 2] * hj[:, 0] + hi[:, 0] * hj[:, 2],
            hi[:, 2] * hj[:, 1] + hi[:, 1] * hj[:, 2],
            hi[:, 2] * hj[:, 2],
        ], axis=1)

    h1, h2 = Hn[:, :, 0], Hn[:, :, 1]
    return np.stack([v(h1, h2), v(h1, h1) - v(h2, h2)], axis=1).reshape(-1, 5)


def intrinsics_from_homographies(
    Hs: Sequence[np.ndarray] | np.ndarray, image_size: tuple[int, int]
) -> np.ndarray:
    """Zhang's closed-form K (3, 3), zero skew, from view homographies (V, 3, 3) (board xy -> pixels).

    The homographies are first moved to an image-centred, unit-scale frame so that the linear
    system V b = 0 (Zhang 2000 eq. 9, rows of :func:`_v_rows`) is well conditioned; b is its
    least right singular vector and K follows as in Zhang's Appendix B with γ = 0. Raises
    DegenerateInputError when the views do not determine K (fewer than two orientations of the
    board, or all boards parallel to the image).
    """
    w, h = image_size
    s = 2.0 / (w + h)
    N = np.array([[s, 0, -s * (w - 1) / 2], [0, s, -s * (h - 1) / 2], [0, 0, 1.0]])
    H = np.asarray(Hs, dtype=float).reshape(-1, 3, 3)
    Hn = N @ H
    Hn /= np.linalg.norm(Hn[:, :, :2], axis=(1, 2))[:, None, None]
    V = _v_rows(Hn)
    _, sv, Vt = np.linalg.svd(V, full_matrices=V.shape[0] < 5)  # Vt (5, 5) either way
    if V.shape[0] < 4 or sv[-2] < 1e-9 * sv[0]:
        raise DegenerateInputError(
            "the views do not determine the focal length: capture the board at several clearly "
            "different tilts (not all parallel to the image)"
        )
    b11, b22, b13, b23, b33 = Vt[-1]
    if b11 < 0:
        b11, b22, b13, b23, b33 = -b11, -b22, -b13, -b23, -b33
    lam = b33 - b13 * b13 / b11 - b23 * b23 / b22 if b11 > 0 and b22 > 0 else -1.0
    if lam > 0:
        Kn = np.array([[np.sqrt(lam / b11), 0, -b13 / b11], [0, np.sqrt(lam / b22), -b23 / b22], [0, 0, 1.0]])
    else:
        # the homographies of a lens far from a pinhole (a fisheye's) admit no positive focal length
        # with the centre free; the start is then the one the centre fixed allows, and the bundle's
        # fit (with the verdict's fit check) says how far the lens is from a pinhole
        Kn = _intrinsics_with_centre_fixed(V)
    return np.linalg.solve(N, Kn)


def _intrinsics_with_centre_fixed(V: np.ndarray) -> np.ndarray:
    """K (3, 3) in the normalised frame of :func:`intrinsics_from_homographies` with the principal
    point at the image centre (its origin), as OpenCV's ``initCameraMatrix2D`` starts: with
    b = (1/fx², 1/fy², 0, 0, 1) the rows of ``V`` (Zhang's eq. 9) give ``V[:, :2] (1/fx², 1/fy²) =
    −V[:, 4]``, solved by least squares. When that gives no positive focal length (a lens whose
    corners reach past 90° gives homographies of no camera at all), each view's own square-pixel
    focal length (fx = fy, its two rows alone) is taken and the median of the positive ones kept.
    DegenerateInputError when no view gives one."""
    beta, *_ = np.linalg.lstsq(V[:, :2], -V[:, 4], rcond=None)
    if not np.all(beta > 0):
        a = (V[:, 0] + V[:, 1]).reshape(-1, 2)
        c = V[:, 4].reshape(-1, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            per_view = -np.sum(a * c, axis=1) / np.sum(a * a, axis=1)
        per_view = per_view[np.isfinite(per_view) & (per_view > 0)]
        beta = np.full(2, np.median(per_view) if per_view.size else -1.0)
    if not np.all(beta > 0):
        raise DegenerateInputError(
            "the views are inconsistent with a pinhole camera (no view gives a positive focal length, even "
            "with the principal point at the image centre): check the target description, capture the board at several "
            "clearly different tilts, or calibrate a wide lens with --model auto or a wide model (fisheye, "
            "omnidir, double-sphere, eucm)"
        )
    return np.array([[1.0 / np.sqrt(beta[0]), 0, 0], [0, 1.0 / np.sqrt(beta[1]), 0], [0, 0, 1.0]])


def poses_from_homographies(H: np.ndarray, K: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
    """T_cam_board (V, 4, 4) of V planar views from their homographies (V, 3, 3) and K (3, 3).

    Zhang 2000 §3.1: with H = [h1 h2 h3] = λ⁻¹ K [r1 r2 t] (eq. 2), r1 = λ K⁻¹h1, r2 = λ K⁻¹h2,
    r3 = r1 × r2, t = λ K⁻¹h3; here λ = 2 / (‖K⁻¹h1‖ + ‖K⁻¹h2‖), signed so that the board is in
    front (t_z > 0), and [r1 r2 r3] is replaced by the nearest rotation U diag(1, 1, det UVᵀ) Vᵀ
    (Zhang's Appendix C), all views at once. ``z`` (V,) or scalar: the board points' constant
    z (metres) when the homography maps their (x, y); the translation is corrected by −z r3.
    """
    H = np.asarray(H, dtype=float).reshape(-1, 3, 3)
    G = np.linalg.solve(np.asarray(K, dtype=float), H.transpose(1, 0, 2).reshape(3, -1))
    G = G.reshape(3, -1, 3).transpose(1, 0, 2)  # (V, 3, 3): K⁻¹ H
    lam = 2.0 / (np.linalg.norm(G[:, :, 0], axis=1) + np.linalg.norm(G[:, :, 1], axis=1))
    lam = np.where(G[:, 2, 2] * lam < 0, -lam, lam)
    r1, r2 = G[:, :, 0] * lam[:, None], G[:, :, 1] * lam[:, None]
    R = np.stack([r1, r2, np.cross(r1, r2)], axis=2)
    U, _, Vt = np.linalg.svd(R)
    d = np.linalg.det(U @ Vt)
    U[:, :, 2] *= d[:, None]
    R = U @ Vt
    T = np.zeros((H.shape[0], 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = G[:, :, 2] * lam[:, None] - R[:, :, 2] * np.asarray(z, dtype=float).reshape(-1, 1)
    T[:, 3, 3] = 1.0
    return T


def pose_from_rays(model: CameraModel, q: np.ndarray, p_board: np.ndarray) -> np.ndarray:
    """T_cam_board (4, 4) of one view from its corners, through ``model``'s back-projection.

    Central models only: the rays are turned into normalised coordinates (x/z, y/z) and the pose
    solved as a perspective problem with K = I (homography decomposition for a planar board,
    EPnP otherwise), which is exact up to noise for any central model.
    """
    _, d = model.unproject(q)
    ok = d[:, 2] > 1e-3
    if ok.sum() < 4:
        raise DegenerateInputError("fewer than 4 corners in front of the camera; cannot start the pose")
    xn = d[ok, :2] / d[ok, 2:3]
    P = np.asarray(p_board, dtype=float)[ok]
    if np.ptp(P[:, 2]) < 1e-9 * max(np.ptp(P[:, :2]), 1e-12):
        H = homography(P[:, :2], xn)
        h1, h2, h3 = H[:, 0], H[:, 1], H[:, 2]
        lam = 2.0 / (np.linalg.norm(h1) + np.linalg.norm(h2))
        if h3[2] * lam < 0:
            lam = -lam
        r1, r2, t = h1 * lam, h2 * lam, h3 * lam
        R = np.column_stack([r1, r2, np.cross(r1, r2)])
        U, _, Vt = np.linalg.svd(R)
        R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
        t = t - R @ np.r_[0.0, 0.0, P[0, 2]]
        return make_T(R, t)
    ok_pnp, rvec, tvec = cv2.solvePnP(
        P.astype(np.float64), xn.astype(np.float64), np.eye(3), None, flags=cv2.SOLVEPNP_EPNP
    )
    if not ok_pnp:
        raise DegenerateInputError("the pose of a view could not be started (PnP failed)")
    return make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(3))


def mean_transform(Ts: list[np.ndarray]) -> np.ndarray:
    """Chordal mean of rigid transforms: rotation projected from the mean matrix, mean translation."""
    R = np.mean([T[:3, :3] for T in Ts], axis=0)
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return make_T(R, np.mean([T[:3, 3] for T in Ts], axis=0))


def scan_focal_length(
    model: CameraModel, dets: list, candidates: int = 24, max_views: int = 8
) -> CameraModel:
    """The model with fx = fy set to the candidate focal length whose per-view poses reproject best.

    For lenses where Zhang's closed form is biased or fails (fisheye: the homographies of strongly
    distorted corners are not those of a pinhole), the principal point is put at the image centre,
    the distortion at zero, and f scanned geometrically over 0.1–2 image widths; each candidate
    poses up to ``max_views`` views by :func:`pose_from_rays` and is scored by the median
    reprojection error. ``dets``: objects with ``q`` (N, 2) and ``p_board`` (N, 3).
    """
    from .geometry import transform_points

    w, h = model.image_size
    names = list(model.param_names)
    base = np.zeros(len(names))
    base[names.index("cx")], base[names.index("cy")] = (w - 1) / 2.0, (h - 1) / 2.0
    views = sorted(dets, key=lambda d: -len(d.q))[:max_views]
    best, best_cost = None, np.inf
    for f in np.geomspace(0.1 * w, 2.0 * w, candidates):
        p = base.copy()
        p[names.index("fx")] = p[names.index("fy")] = f
        m = model.with_params(p)
        errs = []
        for d in views:
            try:
                T = pose_from_rays(m, d.q, d.p_board)
            except DegenerateInputError:
                errs.append(np.inf)
                continue
            q = m.project(transform_points(T, d.p_board))
            e = np.linalg.norm(q - d.q, axis=1)
            errs.append(float(np.median(np.where(np.isfinite(e), e, 1e6))))
        cost = float(np.median(errs))
        if cost < best_cost:
            best, best_cost = m, cost
    if best is None or not np.isfinite(best_cost):
        raise DegenerateInputError("no focal length poses the views: check the target description and the model")
    return best
