"""Choosing the camera model (seed 002 §3.3): central or non-central, and axial.

The rule (:data:`RULE`): non-central when both the nested F test and the cross-validated
residuals say so, central otherwise; the rank gap is shown beside them.

- Nested-model test: the non-central model contains the central one; its residual drop is
  compared with what its extra parameters (two per ray, less the centre) would remove from
  pure noise (an F statistic): the report's own comparison of the two bundle residuals
  (Table 3), made independent of how many rays there are.
- Cross-validated residuals: with the grid poses of each calibration fixed, every pixel seen by
  three or more grids predicts each of its grid points from the others — through the optical
  centre and the others' centroid (central) or the line through the others (non-central) —
  and the held-out point's distance to that ray is the prediction error. A non-central model
  always fits better; it predicts better only when the camera is non-central beyond what the
  points of a pixel can pin down.
- Rank analysis of the non-central tensors (§3.1): data from a central camera leave more than
  one (near) null vector of the stacked system of Table 2; ``rank_gap`` = s[-2] / s[-1] is
  large for a non-central camera and near 1 for a central one. Without a noise model it only
  says when to try the non-central linear start too.
- Rank analysis of the rays: in Plücker coordinates (d, m = o × d), a line (e, n) meets ray i
  iff e·m_i + n·d_i = 0, linear in (e, n). Rays through one point leave a 3-dimensional null
  space, rays meeting one line (axial cameras) a 1-dimensional one, general rays none. The
  distances of the rays to the best point and to the best line decide central / axial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calibrate import GenericCalibration
from .linear_noncentral import _points_on, design_matrix
from .matches import GridMatches, Observations, to_global
from .rays import closest_point_to_lines


def _held_out(obs: Observations, X: np.ndarray, centre: np.ndarray | None, min_points: int) -> np.ndarray:
    """Held-out distances for every observation at pixels with ``min_points`` or more points."""
    order = np.argsort(obs.pixel, kind="stable")
    pix = obs.pixel[order]
    Xs = X[order]
    starts = np.flatnonzero(np.r_[True, pix[1:] != pix[:-1]])
    ends = np.r_[starts[1:], pix.size]
    out = []
    for s, e in zip(starts, ends):
        n = e - s
        if n < min_points:
            continue
        P = Xs[s:e]
        for i in range(n):
            rest = np.delete(P, i, axis=0)
            c = rest.mean(axis=0)
            if centre is not None:
                d = c - centre
                o = centre
            else:
                _, _, vt = np.linalg.svd(rest - c)
                d = vt[0]
                o = c
            d = d / np.linalg.norm(d)
            v = P[i] - o
            out.append(np.linalg.norm(v - (v @ d) * d))
    return np.asarray(out)


def cross_validated_rms(matches: GridMatches, cal: GenericCalibration, *, min_points: int = 3) -> float:
    """RMS (m) of the leave-one-out prediction errors of ``cal`` (central or not) at every pixel
    seen by ``min_points`` or more of its posed grids."""
    names = [g.name for g in matches.grids]
    idx = {n: i for i, n in enumerate(names)}
    poses = {idx[n]: T for n, T in cal.poses.items()}
    obs = Observations.from_matches(matches)
    obs = obs.select(np.isin(obs.grid, list(poses)))
    X = to_global(obs, poses)
    e = _held_out(obs, X, cal.centre, min_points)
    return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")


def tensor_rank_gap(matches: GridMatches, triple: tuple[int, int, int]) -> tuple[float, np.ndarray]:
    """(s[-2] / s[-1], the four smallest singular values / the largest) of the non-central tensor
    system of Table 2 on the pixels the three grids share."""
    Q, P, S = _points_on(matches, triple)
    allp = np.concatenate([Q, P, S])
    sigma = float(np.sqrt(np.mean(np.sum((allp - allp.mean(0)) ** 2, axis=1)))) or 1.0
    D = design_matrix(*((X - X.mean(0)) / sigma for X in (Q, P, S)))
    s = np.linalg.svd(D, compute_uv=False)
    return float(s[-2] / max(s[-1], 1e-300)), s[-4:] / s[0]


def plucker_fit(origins: np.ndarray, directions: np.ndarray,
                weights: np.ndarray | None = None) -> dict[str, float | np.ndarray]:
    """The point and the line closest to all rays, and their (weighted) RMS distances (m).

    The line comes from the smallest singular vector of the Plücker incidence system.
    ``weights`` (N,) per ray, e.g. how many grid points beyond two determine it (a line through
    two points is the least certain).
    """
    ok = np.all(np.isfinite(origins), axis=1) & np.all(np.isfinite(directions), axis=1)
    w = np.ones(origins.shape[0]) if weights is None else np.asarray(weights, float)
    ok &= w > 0
    o, d, w = origins[ok], directions[ok] / np.linalg.norm(directions[ok], axis=1, keepdims=True), w[ok]
    w = w / w.sum()
    p = closest_point_to_lines(o, d, w)
    v = p - o
    point_rms = float(np.sqrt(np.sum(w * np.sum((v - np.einsum("ij,ij->i", v, d)[:, None] * d) ** 2, axis=1))))
    shift = (w[:, None] * o).sum(axis=0)  # conditioning: moments about the rays' mean origin
    m = np.cross(o - shift, d)
    A = np.concatenate([m, d], axis=1) * np.sqrt(w)[:, None]
    _, s, vt = np.linalg.svd(A, full_matrices=False)
    e, n = vt[-1, :3], vt[-1, 3:]
    e_norm = np.linalg.norm(e)
    if e_norm < 1e-12:
        line_rms = float("inf")
        point_on = shift
        e = np.array([0.0, 0.0, 1.0])
    else:
        n = n / e_norm
        e = e / e_norm
        point_on = np.cross(e, n) + shift
        ed = np.cross(e, d)
        dist = np.abs(np.einsum("ij,ij->i", point_on - o, ed)) / np.maximum(np.linalg.norm(ed, axis=1), 1e-12)
        line_rms = float(np.sqrt(np.sum(w * dist**2)))
    return {"point": p, "point_rms_m": point_rms, "axis_point": point_on, "axis_direction": e,
            "line_rms_m": line_rms, "singular_values": s / s[0]}




def _distances(matches: GridMatches, cal: GenericCalibration, obs: Observations) -> np.ndarray:
    names = [g.name for g in matches.grids]
    idx = {n: i for i, n in enumerate(names)}
    poses = {idx[n]: T for n, T in cal.poses.items()}
    X = to_global(obs, poses)
    o = cal.origins[obs.pixel]
    d = cal.directions[obs.pixel]
    v = X - o
    return np.linalg.norm(v - np.einsum("ij,ij->i", v, d)[:, None] * d, axis=1)


def nested_f_test(matches: GridMatches, central: GenericCalibration, noncentral: GenericCalibration,
                  *, min_points: int = 3) -> dict[str, float]:
    """F statistic of the non-central model against the central one it contains.

    On the observations at pixels with ``min_points`` or more grids (where both models have a
    ray of their own), with residual sums SS_c, SS_n (m², two components per point) and
    parameter counts K_c = 2 R + 3 + 6 (G - 1), K_n = 4 R + 6 (G - 1):

        F = ((SS_c - SS_n) / (K_n - K_c)) / (SS_n / (2 N - K_n))

    is near 1 when the extra freedom only fits noise (central camera) and large when the rays
    really miss a common centre; ``p`` is its upper tail probability.
    """
    from scipy.stats import f as f_dist

    names = [g.name for g in matches.grids]
    idx = {n: i for i, n in enumerate(names)}
    posed = [idx[n] for n in noncentral.poses if n in central.poses]
    obs = Observations.from_matches(matches)
    obs = obs.select(np.isin(obs.grid, posed))
    ok = np.all(np.isfinite(central.directions[obs.pixel]), axis=1)
    ok &= np.all(np.isfinite(noncentral.directions[obs.pixel]), axis=1)
    obs = obs.select(ok)
    cnt = np.bincount(obs.pixel, minlength=matches.lattice.size)
    obs = obs.select(cnt[obs.pixel] >= min_points)
    R = int(np.unique(obs.pixel).size)
    N = len(obs)
    G = len(posed)
    ss_c = float(np.sum(_distances(matches, central, obs) ** 2))
    ss_n = float(np.sum(_distances(matches, noncentral, obs) ** 2))
    Kc, Kn = 2 * R + 3 + 6 * (G - 1), 4 * R + 6 * (G - 1)
    df1, df2 = Kn - Kc, 2 * N - Kn
    if df1 <= 0 or df2 <= 0 or ss_n <= 0:
        return {"F": float("nan"), "p": float("nan"), "df1": float(df1), "df2": float(df2)}
    F = ((ss_c - ss_n) / df1) / (ss_n / df2)
    return {"F": float(F), "p": float(f_dist.sf(F, df1, df2)), "df1": float(df1), "df2": float(df2)}


def _ray_weights(matches: GridMatches, cal: GenericCalibration) -> np.ndarray:
    """Per lattice pixel: posed grid points seen there beyond two (0 for lines through two)."""
    cnt = np.zeros(matches.lattice.size)
    for g in matches.grids:
        if g.name in cal.poses:
            cnt[g.pixel] += 1
    return np.maximum(cnt - 2, 0)


@dataclass
class ModelChoice:
    """What :func:`select_model` decided and the figures it looked at."""

    model: str  # "central" | "non-central"
    axial: bool
    F: float
    rank_gap: float
    cv_central_m: float
    cv_noncentral_m: float
    point_rms_m: float
    line_rms_m: float

    def as_dict(self) -> dict[str, float | str | bool]:
        return {"model": self.model, "axial": self.axial, "F": self.F, "rank_gap": self.rank_gap,
                "cv_central_m": self.cv_central_m,
                "cv_noncentral_m": self.cv_noncentral_m, "point_rms_m": self.point_rms_m,
                "line_rms_m": self.line_rms_m, "rule": RULE}


#: the nested F test's evidence of a non-central camera: the residual drop this many times what
#: noise gives. F is only roughly F-distributed here (the residuals are unweighted and the noise
#: differs from point to point), so its quantiles (1.2-1.3 at p = 0.001 for these degrees of
#: freedom) are not used; central simulated cameras give 0.8-2 at 0.1 px of noise
F_THRESHOLD = 3.0
#: the tensor rank gap (s[-2] / s[-1]) above which the non-central linear start of §3.1 is also
#: tried; it has no noise model, so it is a figure shown, never a vote (central cameras give
#: 1-1.6 at 0.1 px of noise, the three-camera rig 8-16)
RANK_GAP_THRESHOLD = 3.0
#: rays are axial when the best line is this much closer to them than the best point
AXIAL_RATIO = 0.2

#: the decision rule, as the calibration states it
RULE = ("non-central when the F test finds the central model's residual beyond noise (F > "
        f"{F_THRESHOLD:g}) and the non-central rays predict held-out grid points better; central otherwise")


def votes(F: float, cv_central_m: float, cv_noncentral_m: float) -> dict[str, bool]:
    """The criteria that decide (criterion -> says non-central): the nested F test, and the
    cross-validated prediction error when both are finite. The rank gap does not vote."""
    out: dict[str, bool] = {}
    if np.isfinite(F):
        out["F test"] = bool(F > F_THRESHOLD)
    if np.isfinite(cv_central_m) and np.isfinite(cv_noncentral_m):
        out["cross-validation"] = bool(cv_noncentral_m < cv_central_m)
    return out


def select_model(matches: GridMatches, central: GenericCalibration | None,
                 noncentral: GenericCalibration, rank_gap: float = float("nan")) -> ModelChoice:
    """Central or non-central by :data:`RULE` (non-central when there is no central calibration).

    Both criteria must say non-central: the F test says whether the camera is measurably
    non-central, the held-out error whether the non-central rays, fitted to the few points of
    each pixel, predict better than the central ones — what a calibration is used for (seed 002
    §5: a lower residual with worse predictions is overfitting). A camera measurably non-central
    whose non-central rays predict worse stays central, and :func:`votes` shows the disagreement.
    Axial by the Plücker analysis of the non-central rays."""
    if central is None:
        F, cv_c = float("inf"), float("inf")
    else:
        F = nested_f_test(matches, central, noncentral)["F"]
        cv_c = cross_validated_rms(matches, central)
    cv_n = cross_validated_rms(matches, noncentral)
    v = votes(F, cv_c, cv_n)
    choice = "non-central" if (central is None or (v and all(v.values()))) else "central"
    fit = plucker_fit(*noncentral.rays_in_camera(), weights=_ray_weights(matches, noncentral))
    axial = choice == "non-central" and fit["line_rms_m"] < AXIAL_RATIO * fit["point_rms_m"]
    return ModelChoice(choice, bool(axial), float(F), float(rank_gap), cv_c, cv_n, float(fit["point_rms_m"]),
                       float(fit["line_rms_m"]))
