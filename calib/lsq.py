"""Sparse nonlinear least squares (Levenberg–Marquardt on the normal equations).

Every refinement in rigcal goes through :func:`solve_least_squares`: Tsai's refinements
(seed 000 §10.2, eq. 10.34), the nonlinear method of seed 000 §10.4, the generic bundle
adjustments of seed 002 §2.3, and the board bundle adjustment (``calib/bundle.py``) when asked
for ``solver="sparse"``. The caller gives residuals and an analytic Jacobian (dense or
scipy.sparse); this module gives the step control, robust weighting, convergence test and the
parameter covariance at the optimum. The board bundle's default, ``calib/schur.py``, reproduces
this step control on the arrow-shaped normal equations of intrinsics and board poses, with the
losses of :func:`loss_weights` and :func:`loss_cost`.

The covariance is the Gauss–Newton one, ``s² (JᵀJ)⁻¹`` with ``s² = Σ r² / (M − K)`` (the
residual variance estimated from the fit), as OpenCV and Bouguet's toolbox report it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import Cancelled, DegenerateInputError, SolverError
from .trace import NULL_TRACE, Trace

ResidualFunction = Callable[[np.ndarray], tuple[np.ndarray, "sp.spmatrix | np.ndarray"]]

LOSSES = ("linear", "huber", "cauchy")


@dataclass
class LeastSquaresResult:
    """The optimum: ``x`` (K,), ``residuals`` (M,) and ``jacobian`` (M, K) there (None from the
    structured solver of ``calib/schur.py``, which never assembles it), ``cost`` = ½Σr²
    (unweighted), ``covariance`` (K, K) of the free parameters (None when not asked for),
    ``sigma`` (K,) its square-rooted diagonal, and how the iteration went."""

    x: np.ndarray
    cost: float
    residuals: np.ndarray
    jacobian: sp.csr_matrix | None
    sigma: np.ndarray
    covariance: np.ndarray | None
    iterations: int
    converged: bool
    message: str
    cost_history: list[float] = field(default_factory=list)
    residual_variance: float = float("nan")


def loss_weights(e: np.ndarray, loss: str) -> np.ndarray:
    """IRLS weights ρ'(e²) (N,) of groups whose residual norms, divided by the loss scale, are e (N,):
    1 (linear), min(1, 1/e) (huber), 1/(1 + e²) (cauchy)."""
    if loss == "linear":
        return np.ones_like(e)
    if loss == "huber":
        return np.where(e <= 1.0, 1.0, 1.0 / np.maximum(e, 1e-300))
    return 1.0 / (1.0 + e * e)  # cauchy


def loss_cost(sq: np.ndarray, loss: str, f_scale: float) -> float:
    """½ f² Σ ρ(sq / f²) over groups of squared residual norms ``sq`` (N,) px²: ρ(s) = s (linear),
    s for s ≤ 1 else 2√s − 1 (huber), log(1 + s) (cauchy)."""
    if loss == "linear":
        return 0.5 * float(sq.sum())
    e2 = sq / f_scale**2
    rho = np.where(e2 <= 1, e2, 2 * np.sqrt(e2) - 1) if loss == "huber" else np.log1p(e2)
    return 0.5 * f_scale**2 * float(rho.sum())


def damping_after_success(lam: float, actual: float, predicted: float) -> float:
    """Nielsen's update of the Levenberg–Marquardt damping ``lam`` after an accepted step that
    lowered the cost by ``actual`` where the quadratic model predicted ``predicted``.

    The gain ratio ρ = actual / predicted is capped at 2: any ρ ≥ 1 gives the factor 1/3, and a
    predicted decrease that rounding made ≤ 0 would otherwise overflow the cube."""
    rho = min(actual / max(predicted, 1e-300), 2.0)
    return lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)


def _robust_weights(r: np.ndarray, loss: str, f_scale: float, group: int) -> np.ndarray:
    """IRLS weights (M,) for the loss on residual groups of ``group`` rows (a corner's u, v)."""
    if loss == "linear":
        return np.ones_like(r)
    e = np.sqrt(np.add.reduceat(r * r, np.arange(0, r.size, group))) / f_scale
    return np.repeat(np.sqrt(loss_weights(e, loss)), group)


def block_jacobian(blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]], shape: tuple[int, int]) -> sp.csr_matrix:
    """A sparse Jacobian (M, K) from dense blocks: each ``(rows (N, r), cols (N, c), values
    (N, r, c))`` puts ``values[n]`` at rows ``rows[n]`` and columns ``cols[n]`` (sums overlaps)."""
    rr, cc, vv = [], [], []
    for rows, cols, vals in blocks:
        n, r, c = vals.shape
        rr.append(np.broadcast_to(rows[:, :, None], (n, r, c)).reshape(-1))
        cc.append(np.broadcast_to(cols[:, None, :], (n, r, c)).reshape(-1))
        vv.append(vals.reshape(-1))
    return sp.csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=shape)


def _as_csr(J: sp.spmatrix | np.ndarray) -> sp.csr_matrix:
    return J.tocsr() if sp.issparse(J) else sp.csr_matrix(np.asarray(J, dtype=float))


def _solve(H: sp.csc_matrix, g: np.ndarray) -> np.ndarray | None:
    try:
        lu = spla.splu(H)
    except RuntimeError:  # exactly singular
        return None
    d = lu.solve(g)
    return d if np.all(np.isfinite(d)) else None


def solve_least_squares(
    fun: ResidualFunction,
    x0: np.ndarray,
    *,
    loss: str = "linear",
    f_scale: float = 1.0,
    residual_group: int = 2,
    max_iterations: int = 200,
    ftol: float = 1e-15,
    xtol: float = 1e-12,
    covariance: bool | np.ndarray = True,
    trace: Trace = NULL_TRACE,
    trace_name: str = "lsq",
) -> LeastSquaresResult:
    """Minimise ½Σρ(r(x)²) by Levenberg–Marquardt with Marquardt's diagonal scaling.

    ``fun(x) -> (r (M,), J (M, K))``; ``loss`` one of ``linear | huber | cauchy`` applied to
    groups of ``residual_group`` rows (the two coordinates of a corner) scaled by ``f_scale`` (px);
    ``covariance``: True for the full (K, K), False for none, or an index array of the
    parameters whose covariance block is wanted (cheaper for large problems; ``sigma`` is then
    NaN elsewhere). Raises SolverError when no step reduces the cost from a non-finite start,
    DegenerateInputError when the normal equations are singular at the optimum (the data do
    not determine the parameters), Cancelled when ``trace.cancelled()``.
    """
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    x = np.asarray(x0, dtype=float).copy()
    r, J = fun(x)
    J = _as_csr(J)
    if not np.all(np.isfinite(r)):
        raise SolverError(f"{trace_name}: the residuals are not finite at the starting point")
    M, K = J.shape
    if M < K:
        raise DegenerateInputError(
            f"{trace_name}: {M} residuals cannot determine {K} parameters; add views or points"
        )

    def weighted_cost(r: np.ndarray) -> float:
        if loss == "linear":
            return 0.5 * float(r @ r)
        return loss_cost(np.add.reduceat(r * r, np.arange(0, r.size, residual_group)), loss, f_scale)

    cost = weighted_cost(r)
    history = [0.5 * float(r @ r)]
    lam = None
    nu = 2.0
    converged = False
    message = "iteration limit reached"
    it = 0
    for it in range(1, max_iterations + 1):
        if trace.cancelled():
            raise Cancelled(f"{trace_name}: cancelled after {it - 1} iterations")
        w = _robust_weights(r, loss, f_scale, residual_group)
        Jw = sp.diags(w) @ J
        rw = w * r
        H = (Jw.T @ Jw).tocsc()
        g = Jw.T @ rw
        diag = H.diagonal().copy()
        diag[diag <= 0] = 1.0
        # Marquardt's scaling, applied to the matrix itself so that the factorisation works on
        # a unit-diagonal system (far better conditioned when parameters differ in magnitude)
        dscale = np.sqrt(diag)
        Dinv = sp.diags(1.0 / dscale)
        Hs = (Dinv @ H @ Dinv).tocsc()
        gs = g / dscale
        if lam is None:
            lam = 1e-3
        accepted = False
        while not accepted:
            A = (Hs + sp.diags(np.full(K, lam))).tocsc()
            y = _solve(A, -gs)
            d = None if y is None else y / dscale
            if d is None:
                lam *= nu
                nu *= 2
                if lam > 1e16:
                    break
                continue
            x_new = x + d
            r_new, J_new = fun(x_new)
            cost_new = weighted_cost(r_new) if np.all(np.isfinite(r_new)) else np.inf
            if cost_new < cost:
                lam = damping_after_success(lam, cost - cost_new, -(g @ d) - 0.5 * d @ (H @ d))
                nu = 2.0
                accepted = True
            else:
                lam *= nu
                nu *= 2
                if lam > 1e16:
                    break
        if not accepted:
            converged = True
            message = "no step reduces the cost further"
            break
        rel_drop = (cost - cost_new) / max(cost, 1e-300)
        step_small = np.linalg.norm(d) <= xtol * (np.linalg.norm(x) + xtol)
        x, r, J, cost = x_new, r_new, _as_csr(J_new), cost_new
        history.append(0.5 * float(r @ r))
        trace.scalar(f"{trace_name}/cost", history[-1], it)
        if rel_drop < ftol or step_small:
            converged = True
            message = "converged"
            break

    dof = max(M - K, 1)
    s2 = float(r @ r) / dof
    sigma = np.full(K, np.nan)
    cov = None
    if covariance is not False:
        H = (J.T @ J).tocsc()
        # Jacobi scaling: parameters of very different magnitudes (f in px, k6) otherwise
        # make the factorisation lose the small variances
        dscale = np.sqrt(np.maximum(H.diagonal(), 1e-300))
        Dinv = sp.diags(1.0 / dscale)
        H = (Dinv @ H @ Dinv).tocsc()
        try:
            lu = spla.splu(H)
        except RuntimeError:
            raise DegenerateInputError(
                f"{trace_name}: the data do not determine every parameter (singular normal "
                "equations); capture views with more varied board orientations"
            ) from None
        idx = np.arange(K) if covariance is True else np.asarray(covariance, dtype=int)
        E = np.zeros((K, idx.size))
        E[idx, np.arange(idx.size)] = 1.0
        block = lu.solve(E)[idx, :] / np.outer(dscale[idx], dscale[idx]) * s2
        if not np.all(np.isfinite(block)):
            raise DegenerateInputError(
                f"{trace_name}: the parameter covariance is not finite; the views do not "
                "determine every parameter"
            )
        cov = block
        sigma[idx] = np.sqrt(np.maximum(np.diag(block), 0.0))
    return LeastSquaresResult(
        x=x,
        cost=0.5 * float(r @ r),
        residuals=r,
        jacobian=J,
        sigma=sigma,
        covariance=cov,
        iterations=it,
        converged=converged,
        message=message,
        cost_history=history,
        residual_variance=s2,
    )
