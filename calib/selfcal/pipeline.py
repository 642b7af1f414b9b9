"""The complete self-calibration chain of seed 001, from left-right matches at rig positions.

1. F of the rig once, from the matches of all positions pooled (``fundamental.py``);
2. canonical projective cameras (eqs. 9–10) and an optimal projective reconstruction of every
   position (``projective.py``); a scene that is planar at every position is refused;
3. the projective motion between consecutive positions (linear, RANSAC, transfer-error
   refinement; ``motions.py``), then the projective bundle adjustment of every motion H_0j and
   every track's point (``projective_bundle.py``), and from it the normalised motion (eq. 11)
   between every pair of positions (or only consecutive ones), each typed by its singular values;
4. the plane at infinity from eq. 20 (``infinity.py``), then, optionally, the affine bundle
   adjustment of the plane, every position's affine motion and every point
   (``affine_bundle.py``: the maximum-likelihood plane, where eq. 20 is algebraic);
5. K of the left camera from the infinite homographies of eq. 22 (of the affine motions when
   refined), H_PE of eq. 15, the right camera's K′, R′, t′ (``metric.py``);
6. optionally the bundle adjustment over every position (``bundle.py``), and the scale from a
   known baseline or a known distance between two tracks.

Seed 001's chain exactly is ``SelfCalOptions.for_chain("paper")``: the n consecutive motions,
eq. 20 as written, the linear K of eq. 22, no bundle of any kind. Every addition to it (the
reweighting of eq. 20, the affine bundle, the projective bundle, the motions between all pairs of
positions, the rig's bundle) is an option of its own (:data:`ADDITIONS`); the default runs them
all (the ``full`` chain), and the result records which ran (``stats["chain"]``,
``stats["stages"]``). Planar motions in distinct planes (Corollary 1.2) are used as planar by the
consecutive motions alone: with all pairs, the compositions of planar moves are general motions.

The chain runs on image coordinates normalised per camera by a fixed similarity of the image
size (centre → 0, half the mean side → 1), and solves the frame-dependent algebraic steps (the
singular values of H − I, the pencils of planar motions, eq. 20) in the whitened frame of the
reconstructed points (``motions.frame_conditioner``): in the raw projective frame their scales
follow α, not the motion. K is brought back to pixels at the end (K = T⁻¹ K_n, still of the
P3/P4/P5 form). The reported F, motions, plane at infinity and H_PE are expressed in the pixel
frame (P = (I 0) in pixels).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import DegenerateInputError, InputError, ModelInputError
from ..trace import NULL_TRACE, Trace
from .affine_bundle import affine_bundle
from .bundle import (
    RigBundleResult,
    RigObservations,
    RigState,
    bundle_adjust_rig,
    reprojection_residuals,
    scale_solution,
)
from .fundamental import MIN_MATCHES, estimate_fundamental
from .infinity import plane_at_infinity
from .metric import (
    check_camera_model,
    euclidean_points,
    infinite_homography,
    intrinsics_from_homographies,
    right_camera,
    upgrade_homography,
)
from .motions import (
    MotionObservations,
    MotionType,
    ProjectiveMotion,
    classify_motion,
    estimate_projective_motion,
    frame_conditioner,
    normalise_motion,
)
from .projective import canonical_cameras, triangulate_optimal
from .projective_bundle import projective_bundle


@dataclass
class StereoView:
    """The matches of one rig position: track ``ids`` (N,) and their left/right pixels (N, 2)."""

    ids: np.ndarray
    q_left: np.ndarray
    q_right: np.ndarray

    def __post_init__(self) -> None:
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        self.q_left = np.asarray(self.q_left, dtype=float).reshape(-1, 2)
        self.q_right = np.asarray(self.q_right, dtype=float).reshape(-1, 2)
        n = self.ids.size
        if self.q_left.shape[0] != n or self.q_right.shape[0] != n:
            raise ModelInputError(
                f"a stereo view has {n} ids but {self.q_left.shape[0]} left and {self.q_right.shape[0]} "
                "right points; every id needs one left and one right pixel"
            )
        if np.unique(self.ids).size != n:
            raise ModelInputError("a stereo view repeats a track id; each track is seen once per position")


#: The additions to the paper's chain, each an option of :class:`SelfCalOptions` under its own
#: name (the field, then the name the calibration's record and printout use).
ADDITIONS: tuple[tuple[str, str], ...] = (
    ("reweight", "reweighting"),
    ("affine_bundle", "affine bundle"),
    ("projective_bundle", "projective bundle"),
    ("all_pairs", "all pairs"),
    ("bundle", "bundle"),
)
#: The named chains: ``paper`` is seed 001's method exactly (the n consecutive motions, eq. 20
#: as written, the linear K of eq. 22, no bundle of any kind); ``full`` adds every addition.
CHAINS: dict[str, dict[str, bool]] = {
    "paper": {field_name: False for field_name, _ in ADDITIONS},
    "full": {field_name: True for field_name, _ in ADDITIONS},
}


@dataclass
class SelfCalOptions:
    """The options of :func:`self_calibrate`.

    The stages (defaults: every one on, the ``full`` chain; ``SelfCalOptions.for_chain("paper")``
    turns them all off, which is seed 001's chain exactly: consecutive motions, eq. 20 as
    written, linear K of eq. 22):

    - ``reweight`` ("reweighting"): eq. 20 solved again with each motion's block weighted by its
      residual (``infinity.py``); off: eq. 20 as written;
    - ``affine_bundle`` ("affine bundle"): the maximum-likelihood plane at infinity, affine
      motions and points (``affine_bundle.py``) after eq. 20, and G∞ from its affine motions;
    - ``projective_bundle`` ("projective bundle"): every motion H_0j and every point refined
      jointly before eq. 20 (``projective_bundle.py``);
    - ``all_pairs`` ("all pairs"): the motions between every pair of positions in eqs. 20 and 22
      (compositions of the captured motions: planar motions compose into general ones); off:
      the n consecutive motions H_k,k+1 of eq. 20;
    - ``bundle`` ("bundle"): the bundle adjustment over every position (``bundle.py``).

    Not stages: ``camera_model`` p3 | p4 | p5; ``baseline_m`` or ``known_length`` = (track a,
    track b, metres) to fix the scale (else |t′| = 1); ``threshold_px`` the RANSAC inlier bound of
    F and of the motions; ``robust``: RANSAC and Huber losses (off for exact tracks); ``seed``
    for RANSAC.
    """

    camera_model: str = "p4"
    bundle: bool = True
    baseline_m: float | None = None
    known_length: tuple[int, int, float] | None = None
    threshold_px: float = 2.0
    robust: bool = True
    all_pairs: bool = True
    projective_bundle: bool = True
    affine_bundle: bool = True
    reweight: bool = True
    seed: int = 0

    @classmethod
    def for_chain(cls, chain: str, **options: Any) -> SelfCalOptions:
        """The options of a named chain (:data:`CHAINS`), with ``options`` on top (a stage named
        there overrides the chain's)."""
        if chain not in CHAINS:
            raise InputError(f"chain {chain!r}: use one of {', '.join(CHAINS)}")
        return cls(**{**CHAINS[chain], **options})

    @property
    def stages(self) -> list[str]:
        """The names of the additions to the paper's chain that these options run."""
        return [name for field_name, name in ADDITIONS if getattr(self, field_name)]

    @property
    def chain(self) -> str:
        """``paper``, ``full``, or ``paper + <addition> + …`` naming the additions that run."""
        for name, flags in CHAINS.items():
            if all(getattr(self, k) == v for k, v in flags.items()):
                return name
        return " + ".join(["paper", *self.stages])

    @property
    def pairs(self) -> str:
        """``all`` or ``consecutive``: the pairs of positions whose motions eqs. 20 and 22 use."""
        return "all" if self.all_pairs else "consecutive"


@dataclass
class SelfCalibration:
    """The self-calibrated rig (pixel units, metres after scaling).

    ``K_left``, ``K_right`` (3, 3); ``T_right_left`` (4, 4) maps left-camera points into the right
    camera (R′, t′ of eq. 6); ``T_left_world`` (P, 4, 4) the left camera at every position, world =
    left camera at position 0; ``points`` (T, 3) world points of ``track_ids`` (T,);
    ``linear`` the same rig before the rig's bundle adjustment (after the projective and affine
    bundles when they ran: the paper's linear chain only with ``for_chain("paper")``); ``F``
    (3, 3); ``motions`` the normalised projective motions of ``stats["pairs"]`` (pixel frame);
    ``plane_at_infinity`` (4,) and ``H_PE`` (4, 4) of eq. 15 in the pixel frame; ``scaled``: whether lengths are metric.
    """

    camera_model: str
    K_left: np.ndarray
    K_right: np.ndarray
    T_right_left: np.ndarray
    T_left_world: np.ndarray
    points: np.ndarray
    track_ids: np.ndarray
    linear: RigState
    F: np.ndarray
    motions: list[ProjectiveMotion]
    plane_at_infinity: np.ndarray
    H_PE: np.ndarray
    rms_left_px: float
    rms_right_px: float
    observations: int
    scaled: bool
    bundle: RigBundleResult | None = None
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.T_right_left[:3, 3]))


#: Smallest over second-smallest singular value of a position's whitened reconstruction below
#: which its points count as coplanar (a plane seen with 1 px noise: ~0.1; three faces: ~0.7).
PLANAR_SCENE_RATIO = 0.25


#: Observations whose bundle residual exceeds this many inlier thresholds are outliers.
REJECT_FACTOR = 3.0


def _drop_observations(state: RigState, obs: RigObservations, track_ids: np.ndarray,
                       keep: np.ndarray) -> tuple[RigState, RigObservations, np.ndarray]:
    """The rig and observations with only the rows ``keep`` (N,) bool, and without the tracks
    that no kept row sees any more (their points and ids removed, the rest re-indexed)."""
    seen = np.zeros(track_ids.size, dtype=bool)
    seen[obs.track[keep]] = True
    new_index = np.cumsum(seen) - 1
    o = RigObservations(new_index[obs.track[keep]], obs.position[keep], obs.q_left[keep], obs.q_right[keep])
    st = RigState(state.K_left, state.K_right, state.T_right_left, state.T_left_world, state.points[seen])
    return st, o, track_ids[seen]


def _flatness(M: np.ndarray, C: np.ndarray) -> float:
    """s₄/s₃ of the unit rows of M Cᵀ (N, 4): 0 for coplanar points, ~1 for a spread-out volume."""
    X = M @ C.T
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    s = np.linalg.svd(X, compute_uv=False)
    return float(s[3] / max(s[2], 1e-300)) if s.size >= 4 else 0.0


def image_normalisation(image_size: tuple[int, int]) -> np.ndarray:
    """T (3, 3): pixel → centre 0, half the mean image side 1 (pixel (0, 0) is a pixel centre)."""
    w, h = image_size
    s = (w + h) / 4.0
    return np.array([[1 / s, 0, -(w - 1) / 2 / s], [0, 1 / s, -(h - 1) / 2 / s], [0, 0, 1.0]])


def _apply(T: np.ndarray, q: np.ndarray) -> np.ndarray:
    return q @ T[:2, :2].T + T[:2, 2]


def _kabsch(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rigid T (4, 4) minimising Σ‖B − T A‖² for points (N, 3) (Arun/Horn, reflection-safe)."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((B - cb).T @ (A - ca))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T


def _check_views(views: Sequence[StereoView]) -> None:
    if len(views) < 2:
        raise DegenerateInputError(
            f"self-calibration needs the rig at 3 or more positions (2 or more motions); got {len(views)}"
        )
    total = sum(v.ids.size for v in views)
    if total < MIN_MATCHES:
        raise DegenerateInputError(
            f"only {total} left-right matches over all positions; at least {MIN_MATCHES} are needed for "
            "the rig's epipolar geometry: capture a scene with more features seen by both cameras"
        )


def _shared(a: StereoView, b: StereoView, ka: np.ndarray, kb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row indices into a and b of the tracks kept in both (masks ka, kb)."""
    ia = np.flatnonzero(ka)
    ib = np.flatnonzero(kb)
    _, xa, xb = np.intersect1d(a.ids[ia], b.ids[ib], assume_unique=True, return_indices=True)
    return ia[xa], ib[xb]


def self_calibrate(
    views: Sequence[StereoView],
    image_size_left: tuple[int, int],
    image_size_right: tuple[int, int],
    options: SelfCalOptions | None = None,
    *,
    trace: Trace = NULL_TRACE,
) -> SelfCalibration:
    """Self-calibrate a stereo rig from its matches at ≥ 3 positions (module docstring).

    Raises DegenerateInputError (fewer than 8 matches, motions that leave the plane at infinity or K
    undetermined: pure translations, one planar motion family, one rotation axis), SolverError
    when a stage gives no usable answer, InputError for bad options.
    """
    opt = options or SelfCalOptions()
    model = check_camera_model(opt.camera_model)
    if opt.baseline_m is not None and opt.known_length is not None:
        raise InputError("give either a known baseline or a known length, not both")
    _check_views(views)
    rng = np.random.default_rng(opt.seed)
    Tl = image_normalisation(image_size_left)
    Tr = image_normalisation(image_size_right)
    s_px = 1.0 / Tl[0, 0]

    # 1. epipolar geometry of the rig, pooled over positions
    ql_all = np.concatenate([v.q_left for v in views])
    qr_all = np.concatenate([v.q_right for v in views])
    trace.stage("selfcal/matches", positions=len(views), matches=int(ql_all.shape[0]))
    fres = estimate_fundamental(ql_all, qr_all, rng, threshold_px=opt.threshold_px, trace=trace)
    F = fres.F
    keep_all = fres.inliers
    splits = np.cumsum([v.ids.size for v in views])[:-1]
    keep = np.split(keep_all, splits)

    # 2. canonical cameras and projective reconstruction of every position (normalised frame)
    Fn = np.linalg.inv(Tr).T @ F @ np.linalg.inv(Tl)
    Fn /= np.linalg.norm(Fn)
    P, P2 = canonical_cameras(Fn)
    nl = [_apply(Tl, v.q_left) for v in views]
    nr = [_apply(Tr, v.q_right) for v in views]
    recon = [triangulate_optimal(Fn, P, P2, nl[k], nr[k]) for k in range(len(views))]
    C = frame_conditioner(np.concatenate(recon))
    flatness = [_flatness(r, C) for r in recon]
    if max(flatness) < PLANAR_SCENE_RATIO:
        raise DegenerateInputError(
            "the scene is planar at every position (its projective reconstruction lies in one plane: "
            f"flatness {max(flatness):.2g} < {PLANAR_SCENE_RATIO}), and a plane cannot be upgraded to "
            "metric by rigid motions; capture a scene of several planes (e.g. three ChArUco faces at "
            "right angles) or a textured 3-D scene"
        )
    trace.stage("selfcal/projective", P=P, P2=P2, positions=len(recon), flatness_min=float(min(flatness)))

    # 3. projective motions: consecutive positions first (linear, robust, refined by transfer
    # error), chained into H_0j; then, optionally, the projective bundle adjustment of every H_0j
    # and every track's point; then the motions between the pairs that eqs. 20 and 22 use
    n_pos = len(views)
    H0j = [np.eye(4)]
    for i in range(n_pos - 1):
        ia, ib = _shared(views[i], views[i + 1], keep[i], keep[i + 1])
        if ia.size < 5:
            raise DegenerateInputError(
                f"positions {i} and {i + 1} share only {ia.size} tracks; at least 5 are needed to relate "
                "their reconstructions: move the rig less between positions"
            )
        obs = MotionObservations(recon[i][ia], recon[i + 1][ib], nl[i][ia], nr[i][ia], nl[i + 1][ib], nr[i + 1][ib])
        m = estimate_projective_motion(
            P, P2, obs, rng if opt.robust else None, threshold=3 * opt.threshold_px / s_px, conditioner=C,
            trace=trace,
        )
        H0j.append(m.H @ H0j[-1])
        # a track that this motion does not explain is a mismatch at one of the two positions
        # (left-right, or in the chaining between them): drop it from both
        keep[i][ia[~m.inliers]] = False
        keep[i + 1][ib[~m.inliers]] = False
    track_ids = np.unique(np.concatenate([v.ids[kp] for v, kp in zip(views, keep, strict=True)]))
    o_track, o_pos, o_rows = [], [], []
    X0 = np.zeros((track_ids.size, 4))
    seen = np.zeros(track_ids.size, dtype=bool)
    for k, (v, kp) in enumerate(zip(views, keep, strict=True)):
        rows = np.flatnonzero(kp)
        t_idx = np.searchsorted(track_ids, v.ids[rows])
        first = ~seen[t_idx]
        X0[t_idx[first]] = recon[k][rows[first]] @ np.linalg.inv(H0j[k]).T
        seen[t_idx] = True
        o_track.append(t_idx)
        o_pos.append(np.full(rows.size, k))
        o_rows.append(rows)
    o_track_a = np.concatenate(o_track)
    o_pos_a = np.concatenate(o_pos)
    nl_obs = np.concatenate([nl[k][r] for k, r in enumerate(o_rows)])
    nr_obs = np.concatenate([nr[k][r] for k, r in enumerate(o_rows)])
    Xp = X0
    if opt.projective_bundle:
        Xp, Hp, _ = projective_bundle(P, P2, o_track_a, o_pos_a, nl_obs, nr_obs, X0, H0j,
                                      loss="huber" if opt.robust else "linear",
                                      f_scale=opt.threshold_px / s_px, trace=trace)
        H0j = list(Hp)
        # the reconstruction of every position, now consistent with the refined motions
        for k, (v, r) in enumerate(zip(views, o_rows, strict=True)):
            recon[k][r] = Xp[np.searchsorted(track_ids, v.ids[r])] @ H0j[k].T
    if opt.pairs == "all":
        pairs = [(i, j) for i in range(n_pos) for j in range(i + 1, n_pos)]
    else:
        pairs = [(k, k + 1) for k in range(n_pos - 1)]
    motions_n: list[ProjectiveMotion] = []
    for i, j in pairs:
        Hn = normalise_motion(H0j[j] @ np.linalg.inv(H0j[i]))
        kind, theta, sv = classify_motion(Hn, C)
        m = ProjectiveMotion(Hn, np.ones(0, dtype=bool), float("nan"), kind, theta, sv)
        motions_n.append(m)
        trace.stage(f"selfcal/motion/{i}-{j}", H=m.H, type=m.type.value, theta_rad=m.theta_rad, sv=m.sv)
    used_pairs = pairs

    # 4. plane at infinity (eq. 20), solved in the whitened frame of the reconstructed points
    # (eq. 20 is algebraic, so its answer depends on the frame; the raw one is scaled by α)
    rotating = [m for m in motions_n if m.type != MotionType.TRANSLATION]
    A_n, sv_inf = plane_at_infinity(motions_n, C, reweight=opt.reweight)
    A_eq20 = A_n
    if opt.affine_bundle:
        aff = affine_bundle(P2, o_track_a, o_pos_a, nl_obs, nr_obs, A_n, H0j, Xp,
                            loss="huber" if opt.robust else "linear", f_scale=opt.threshold_px / s_px, trace=trace)
        A_n = aff.A
        # 5. K from the infinite homographies (eq. 22): of the affine motions, or of eq. 22's formula
        G = [aff.infinite_homography(i, j) for (i, j), m in zip(pairs, motions_n, strict=True)
             if m.type != MotionType.TRANSLATION]
        H_AP = np.eye(4)
        H_AP[3, :3] = -A_n[:3]
        for k, (v, r) in enumerate(zip(views, o_rows, strict=True)):
            y = aff.y[np.searchsorted(track_ids, v.ids[r])] @ aff.M[k].T + aff.t[k]
            recon[k][r] = np.column_stack([y, np.ones(len(r))]) @ H_AP.T
    else:
        G = [infinite_homography(m.H, A_n) for m in rotating]
    Kn, sv_conic = intrinsics_from_homographies(G, model)
    trace.stage("selfcal/plane_at_infinity", A=A_n, A_eq20=A_eq20, sv=sv_inf, motions=len(rotating),
                nullity_ratio=float(sv_inf[3] / sv_inf[2]), refined=bool(opt.affine_bundle))
    H_PE_n = upgrade_homography(Kn, A_n)
    z = np.concatenate([(r @ H_PE_n.T)[:, 2] / (r @ H_PE_n.T)[:, 3] for r in recon])
    if np.median(z) < 0:  # chirality: the scene is in front of the left camera
        A_n = -A_n
        H_PE_n = upgrade_homography(Kn, A_n)
    K2n, R2, t2 = right_camera(P2, H_PE_n)
    K_left = np.linalg.inv(Tl) @ Kn
    K_right = np.linalg.inv(Tr) @ K2n
    K_left /= K_left[2, 2]
    K_right /= K_right[2, 2]
    trace.stage("selfcal/metric", K_left=K_left, K_right=K_right, model=model,
                alpha=float(K_left[0, 0]), k_alpha=float(K_left[1, 1]), u0=float(K_left[0, 2]),
                v0=float(K_left[1, 2]), alpha_right=float(K_right[0, 0]))

    # Euclidean structure of every position, poses by absolute orientation between positions
    eu = [euclidean_points(H_PE_n, r) for r in recon]
    T_lw = np.repeat(np.eye(4)[None], len(views), axis=0)
    for k in range(len(views) - 1):
        ia, ib = _shared(views[k], views[k + 1], keep[k], keep[k + 1])
        T_lw[k + 1] = _kabsch(eu[k][ia], eu[k + 1][ib]) @ T_lw[k]
    points = np.zeros((track_ids.size, 3))
    seen = np.zeros(track_ids.size, dtype=bool)
    o_ql, o_qr = [], []
    for k, (v, rows) in enumerate(zip(views, o_rows, strict=True)):
        t_idx = np.searchsorted(track_ids, v.ids[rows])
        first = ~seen[t_idx]
        Tinv = np.linalg.inv(T_lw[k])
        points[t_idx[first]] = eu[k][rows[first]] @ Tinv[:3, :3].T + Tinv[:3, 3]
        seen[t_idx] = True
        o_ql.append(v.q_left[rows])
        o_qr.append(v.q_right[rows])
    T_rl = np.eye(4)
    T_rl[:3, :3] = R2
    T_rl[:3, 3] = t2
    obs_all = RigObservations(o_track_a, o_pos_a, np.concatenate(o_ql),
                              np.concatenate(o_qr))
    linear = RigState(K_left, K_right, T_rl, T_lw, points)
    # one unit baseline before any metric scale, so that lengths are comparable between runs
    linear = scale_solution(linear, 1.0 / max(np.linalg.norm(t2), 1e-300))

    state = linear
    linear_rms = float(np.sqrt(np.mean(reprojection_residuals(linear, obs_all) ** 2) * 2))
    bres = None
    rejected = 0
    if opt.bundle:
        bres = bundle_adjust_rig(linear, obs_all, model, loss="huber" if opt.robust else "linear",
                                 f_scale_px=opt.threshold_px, trace=trace)
        state = bres.state
        if opt.robust:
            # a track that slipped at one position (a false left-right match the epipolar test
            # cannot see, a tracker jump) survives the Huber loss with a large residual: drop
            # those observations and solve again, so that they neither pull nor count in the RMS
            worst = np.abs(bres.residuals).max(axis=1)
            bad = worst > REJECT_FACTOR * opt.threshold_px
            if bad.any():
                rejected = int(bad.sum())
                state, obs_all, track_ids = _drop_observations(state, obs_all, track_ids, ~bad)
                bres = bundle_adjust_rig(state, obs_all, model, loss="huber", f_scale_px=opt.threshold_px,
                                         trace=trace)
                state = bres.state
    resid = reprojection_residuals(state, obs_all)
    scaled = False
    if opt.baseline_m is not None:
        state = scale_solution(state, scale_from_baseline(state, opt.baseline_m))
        scaled = True
    elif opt.known_length is not None:
        state = scale_solution(state, scale_from_length(state, track_ids, *opt.known_length))
        scaled = True

    # the reported projective quantities in the pixel frame: M_pix = diag(Tl⁻¹, 1) M_n
    D = np.eye(4)
    D[:3, :3] = np.linalg.inv(Tl)
    Dinv = np.linalg.inv(D)
    motions = [
        ProjectiveMotion(D @ m.H @ Dinv, m.inliers, m.rms * s_px, m.type, m.theta_rad, m.sv) for m in motions_n
    ]
    A_pix = np.concatenate([Tl.T @ A_n[:3], [A_n[3]]])
    H_PE = H_PE_n @ Dinv
    H_PE = H_PE / H_PE[3, 3] if abs(H_PE[3, 3]) > 0 else H_PE
    return SelfCalibration(
        camera_model=model,
        K_left=state.K_left,
        K_right=state.K_right,
        T_right_left=state.T_right_left,
        T_left_world=state.T_left_world,
        points=state.points,
        track_ids=track_ids,
        linear=linear,
        F=F,
        motions=motions,
        plane_at_infinity=A_pix / A_pix[3],
        H_PE=H_PE,
        rms_left_px=float(np.sqrt(np.mean(resid[:, :2] ** 2) * 2)),
        rms_right_px=float(np.sqrt(np.mean(resid[:, 2:] ** 2) * 2)),
        observations=int(obs_all.track.size),
        scaled=scaled,
        bundle=bres,
        stats={"pairs": used_pairs, "rejected_observations": rejected, "flatness": flatness,
               "linear_rms_px": linear_rms, "F_inliers": int(keep_all.sum()),
               "F_rms_px": fres.rms_px, "matches": int(keep_all.size),
               "chain": opt.chain, "stages": opt.stages,
               "sv_plane_at_infinity": sv_inf, "sv_conic": sv_conic, "A_eq20_normalised": A_eq20,
               # the normalised-frame quantities :func:`linear_intrinsics` starts from
               "G_normalised": G, "A_normalised": A_n, "P2_normalised": P2, "T_left": Tl, "T_right": Tr,
               # eq. 20's input: the motions in the normalised frame and the whitening of its solve
               "H_normalised": [m.H for m in motions_n], "conditioner": C},
    )


def linear_intrinsics(result: SelfCalibration, camera_model: str) -> tuple[np.ndarray, np.ndarray]:
    """The linear K, K′ (3, 3) of the same infinite homographies for another camera model (eq. 22
    on, without redoing the projective stages): what the sensitivity study compares."""
    model = check_camera_model(camera_model)
    st = result.stats
    Kn, _ = intrinsics_from_homographies(st["G_normalised"], model)
    K2n, _, _ = right_camera(st["P2_normalised"], upgrade_homography(Kn, st["A_normalised"]))
    K = np.linalg.inv(st["T_left"]) @ Kn
    K2 = np.linalg.inv(st["T_right"]) @ K2n
    return K / K[2, 2], K2 / K2[2, 2]


def scale_from_baseline(state: RigState, baseline_m: float) -> float:
    """Factor that makes |t′| the given baseline (metres > 0)."""
    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise InputError(f"the known baseline must be a positive length in metres, got {baseline_m}")
    return float(baseline_m / np.linalg.norm(state.T_right_left[:3, 3]))


def scale_from_length(state: RigState, track_ids: np.ndarray, a: int, b: int, length_m: float) -> float:
    """Factor that makes the distance between tracks ``a`` and ``b`` equal ``length_m`` metres."""
    if not (np.isfinite(length_m) and length_m > 0):
        raise InputError(f"the known length must be a positive distance in metres, got {length_m}")
    idx = {int(t): i for i, t in enumerate(track_ids)}
    missing = [t for t in (a, b) if int(t) not in idx]
    if missing:
        raise InputError(f"known length: track id(s) {missing} were not reconstructed; name two tracked points")
    d = float(np.linalg.norm(state.points[idx[int(a)]] - state.points[idx[int(b)]]))
    if d <= 0:
        raise InputError(f"known length: tracks {a} and {b} reconstruct at the same point")
    return length_m / d
