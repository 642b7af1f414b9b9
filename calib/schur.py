"""Levenberg–Marquardt for bundle-structured least squares: pose blocks removed by a Schur complement.

The unknowns are ``x = [a (G), b_0 (B), …, b_{V−1} (B)]``: G *global* parameters (camera
intrinsics, camera-to-rig transforms) and V small *blocks* (one board pose per view, B = 6).
Every residual group (one corner's u, v) depends on the global parameters of its family (one
camera) and on exactly one block. The normal equations then have the arrow shape

    H = JᵀJ = [ U   W  ]      U (G, G) dense, W (G, 6V), V = diag(V_0 … V_{V−1}), V_v (6, 6),
              [ Wᵀ  V  ]

and the damped step ``(H + λ D²) δ = −g`` (D² = diag H, Marquardt's scaling) is solved by
eliminating the blocks (Triggs et al., "Bundle Adjustment — A Modern Synthesis", §6.1):

    S = Ũ − Σ_v W̃_v Ṽ_v⁻¹ W̃_vᵀ,     S δa = −g_a + Σ_v W̃_v Ṽ_v⁻¹ g_b,v,
    δb_v = −Ṽ_v⁻¹ (g_b,v + W̃_vᵀ δa)

(tildes: damped), with the V inverses of the 6×6 blocks batched and S factored densely by
Cholesky. The step control is that of :func:`rigcal.calib.lsq.solve_least_squares` — the same
damping rule (Nielsen's gain-ratio update starting at λ = 10⁻³ on the unit-diagonal system),
the same acceptance test, the same robust losses and stopping criteria — so that both reach the
same optimum; only the linear algebra differs.

The covariance of the global parameters at the optimum is the inverse of the undamped reduced
system, ``Σ_aa = s² S⁻¹`` with ``s² = Σ r² / (M − K)``, which is the (a, a) block of
``s² (JᵀJ)⁻¹`` (the block-inverse formula), as the general solver reports it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .errors import Cancelled, DegenerateInputError, SolverError
from .lsq import LOSSES, LeastSquaresResult, damping_after_success, loss_cost, loss_weights
from .trace import NULL_TRACE, Trace


@dataclass
class ResidualFamily:
    """Residual groups that share their global columns (the views of one camera), padded to a box.

    ``cols`` (G_f,) the global columns the family depends on; ``blocks`` (O,) the block (view)
    of each of its O groups of up to L corners; ``active`` (O, L) which corners count (padding
    and rejected outliers are False).
    """

    cols: np.ndarray
    blocks: np.ndarray
    active: np.ndarray


@dataclass
class Linearization:
    """One family's residuals ``r`` (O, L, 2) px and Jacobian ``J`` (O, L, 2, G_f + B): columns
    ``x[cols]`` of the family first, then the B parameters of each group's block."""

    r: np.ndarray
    J: np.ndarray


@dataclass
class SchurLayout:
    """``n_global`` parameters first, then ``n_blocks`` blocks of ``block_size``; the families."""

    n_global: int
    n_blocks: int
    block_size: int
    families: Sequence[ResidualFamily]

    @property
    def size(self) -> int:
        return self.n_global + self.n_blocks * self.block_size


@dataclass
class _Normal:
    """The (weighted) normal equations in blocks: U (G, G), W (V, G, B), V (V, B, B), g_a (G,), g_b (V, B)."""

    U: np.ndarray
    W: np.ndarray
    V: np.ndarray
    ga: np.ndarray
    gb: np.ndarray


def _normal_equations(layout: SchurLayout, lins: Sequence[Linearization],
                      weights: Sequence[np.ndarray | None]) -> _Normal:
    """JᵀJ and Jᵀr in blocks, with the per-corner weights (O, L) (None: 1), inactive corners left out.

    Each group's rows [Ja Jb] (2L, G_f + B) give one small product [Ja Jb]ᵀ[Ja Jb] (a stack of
    O small matrix products: no large BLAS call, whose threads only contend on a busy machine);
    U is their sum, W and V their off-diagonal and block parts, scattered to the groups' views.
    """
    G, nb, B = layout.n_global, layout.n_blocks, layout.block_size
    U = np.zeros((G, G))
    W = np.zeros((nb, G, B))
    V = np.zeros((nb, B, B))
    ga = np.zeros(G)
    gb = np.zeros((nb, B))
    for fam, lin, w in zip(layout.families, lins, weights):
        O, L = fam.active.shape
        Gf = fam.cols.size
        every = bool(fam.active.all())
        unit = w is None
        J = lin.J if unit else lin.J * w[:, :, None, None]  # (O, L, 2, G_f + B)
        r = lin.r if unit else lin.r * w[:, :, None]
        if not every:  # inactive corners (padding, outliers; NaN behind the camera) weigh nothing
            if J is lin.J:
                J, r = J.copy(), r.copy()
            J[~fam.active] = 0.0
            r[~fam.active] = 0.0
        J = J.reshape(O, 2 * L, Gf + B)
        rw = r.reshape(O, 2 * L, 1)
        Jt = J.transpose(0, 2, 1)
        H = np.matmul(Jt, J)  # (O, G_f + B, G_f + B)
        g = np.matmul(Jt, rw)[:, :, 0]  # (O, G_f + B)
        unique = np.unique(fam.blocks).size == O
        if unique:
            V[fam.blocks] += H[:, Gf:, Gf:]
            gb[fam.blocks] += g[:, Gf:]
        else:
            np.add.at(V, fam.blocks, H[:, Gf:, Gf:])
            np.add.at(gb, fam.blocks, g[:, Gf:])
        if Gf:
            U[np.ix_(fam.cols, fam.cols)] += H[:, :Gf, :Gf].sum(axis=0)
            ga[fam.cols] += g[:, :Gf].sum(axis=0)
            if unique:
                W[fam.blocks[:, None], fam.cols[None, :]] += H[:, :Gf, Gf:]
            else:
                np.add.at(W, (fam.blocks[:, None], fam.cols[None, :]), H[:, :Gf, Gf:])
    return _Normal(U, W, V, ga, gb)


def _scaled(n: _Normal, floor: float | None) -> tuple[_Normal, np.ndarray, np.ndarray]:
    """The normal equations scaled to a unit diagonal, D⁻¹ H D⁻¹ and D⁻¹ g, with D = sqrt(diag H).

    ``floor``: None replaces non-positive diagonal entries by 1 (the step's rule); a number
    clips the diagonal from below (the covariance's rule). Returns the scaled blocks and the
    scales of a (G,) and b (V, B).
    """
    da = np.diag(n.U).copy()
    db = np.diagonal(n.V, axis1=1, axis2=2).copy()
    if floor is None:
        da[da <= 0] = 1.0
        db[db <= 0] = 1.0
    else:
        da, db = np.maximum(da, floor), np.maximum(db, floor)
    sa, sb = np.sqrt(da), np.sqrt(db)
    return (
        _Normal(
            U=n.U / np.outer(sa, sa),
            W=n.W / (sa[None, :, None] * sb[:, None, :]),
            V=n.V / (sb[:, :, None] * sb[:, None, :]),
            ga=n.ga / sa,
            gb=n.gb / sb,
        ),
        sa,
        sb,
    )


def _dense_solve(S: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """S⁻¹ rhs by Cholesky, by LU when rounding made S indefinite; None when S is singular."""
    try:
        return sla.cho_solve(sla.cho_factor(S, lower=True, check_finite=False), rhs, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        try:
            return np.linalg.solve(S, rhs)
        except np.linalg.LinAlgError:
            return None


#: Σ_v Y_v W_vᵀ as V stacked (G, G) products up to this many elements (a board bundle's
#: few intrinsics), as one (G, V B) × (V B, G) product beyond (a generic bundle's poses and
#: thousands of ray blocks, whose stack would take hundreds of megabytes)
STACKED_PRODUCTS_MAX = 2_000_000


def _sum_of_products(Y: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Σ_v Y_v W_vᵀ (G, G) of Y, W (V, G, B)."""
    V, G, B = W.shape
    if V * G * G <= STACKED_PRODUCTS_MAX:
        return np.matmul(Y, W.transpose(0, 2, 1)).sum(axis=0)
    return Y.transpose(1, 0, 2).reshape(G, V * B) @ W.transpose(1, 0, 2).reshape(G, V * B).T


def _damped_step(s: _Normal, lam: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Solve (Hs + λ I) y = −gs by the Schur complement of the blocks: (y_a (G,), y_b (V, B)) or None."""
    G = s.U.shape[0]
    B = s.gb.shape[1]
    C = s.V + lam * np.eye(B)
    try:
        Cinv = np.linalg.inv(C)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(Cinv)):
        return None
    if G:
        Y = np.matmul(s.W, Cinv)  # (V, G, B): W̃_v Ṽ_v⁻¹
        S = s.U + lam * np.eye(G) - _sum_of_products(Y, s.W)
        rhs = -s.ga + np.einsum("vgi,vi->g", Y, s.gb)
        ya = _dense_solve(S, rhs)
        if ya is None:
            return None
        ya = np.asarray(ya).reshape(G)
        tb = -s.gb - np.einsum("vgi,g->vi", s.W, ya)
    else:
        ya = np.zeros(0)
        tb = -s.gb
    yb = np.einsum("vij,vj->vi", Cinv, tb)
    if not (np.all(np.isfinite(ya)) and np.all(np.isfinite(yb))):
        return None
    return ya, yb


def _quadratic(n: _Normal, da: np.ndarray, db: np.ndarray) -> float:
    """δᵀ H δ for δ = (δa (G,), δb (V, B))."""
    q = float(da @ n.U @ da)
    q += 2.0 * float(np.einsum("g,vgi,vi->", da, n.W, db)) if da.size else 0.0
    q += float(np.einsum("vi,vij,vj->", db, n.V, db))
    return q


def solve_least_squares_schur(
    residuals: Callable[[np.ndarray], list[np.ndarray]],
    linearize: Callable[[np.ndarray], list[Linearization]],
    x0: np.ndarray,
    layout: SchurLayout,
    *,
    loss: str = "linear",
    f_scale: float = 1.0,
    max_iterations: int = 200,
    ftol: float = 1e-15,
    xtol: float = 1e-12,
    covariance: bool = True,
    trial_jacobians: bool = True,
    trace: Trace = NULL_TRACE,
    trace_name: str = "lsq",
) -> LeastSquaresResult:
    """Minimise ½Σρ(|r_i|²) over corners i by Levenberg–Marquardt with the blocks eliminated.

    ``residuals(x)`` gives each family's r (O, L, 2) px; ``linearize(x)`` its
    :class:`Linearization`; ``x0`` (K,) laid out as ``layout``. Loss, damping, acceptance and
    stopping are those of :func:`rigcal.calib.lsq.solve_least_squares` with ``residual_group=2``.
    ``covariance``: the (G, G) covariance of the global parameters (``sigma`` is NaN for the
    blocks). ``trial_jacobians``: the first trial step of an iteration is evaluated by
    ``linearize`` (its residuals decide, its Jacobian is kept when the step is accepted, as the
    first one mostly is) instead of by ``residuals`` and a second evaluation of the accepted
    point; trials after a rejection (the damping growing, as at the end) by ``residuals``. Both
    give the same path when ``linearize``'s residuals are ``residuals``' bit for bit. ``residuals`` of the result
    are the active corners' (2M,), family by family;
    ``jacobian`` is None (the Jacobian is never assembled). Raises as the general solver does.
    """
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    fams = layout.families
    K = layout.size
    G = layout.n_global
    x = np.asarray(x0, dtype=float).copy()
    if x.shape != (K,):
        raise ValueError(f"x0 has shape {x.shape}; the layout has {K} unknowns")
    M = 2 * int(sum(int(f.active.sum()) for f in fams))

    every = [bool(f.active.all()) for f in fams]

    def active_r(rs: list[np.ndarray]) -> np.ndarray:
        parts = [r.reshape(-1) if e else r[f.active].reshape(-1) for f, r, e in zip(fams, rs, every)]
        return np.concatenate(parts) if len(parts) != 1 else parts[0]

    def cost_of(rs: list[np.ndarray]) -> tuple[float, bool]:
        ra = active_r(rs)
        if not np.all(np.isfinite(ra)):
            return np.inf, False
        if loss == "linear":
            return 0.5 * float(np.sum(ra * ra)), True
        return loss_cost(np.concatenate([np.sum(r[f.active] ** 2, axis=1) for f, r in zip(fams, rs)]),
                         loss, f_scale), True

    def weights(rs: list[np.ndarray]) -> list[np.ndarray | None]:
        """√ρ' per corner (O, L), None for the linear loss (every weight 1)."""
        if loss == "linear":
            return [None] * len(fams)
        out = []
        for f, r in zip(fams, rs):
            w = np.zeros(f.active.shape)
            e = np.sqrt(np.sum(r[f.active] ** 2, axis=1)) / f_scale
            w[f.active] = np.sqrt(loss_weights(e, loss))
            out.append(w)
        return out

    lins = linearize(x)
    rs = [lin.r for lin in lins]
    cost, finite = cost_of(rs)
    if not finite:
        raise SolverError(f"{trace_name}: the residuals are not finite at the starting point")
    if M < K:
        raise DegenerateInputError(
            f"{trace_name}: {M} residuals cannot determine {K} parameters; add views or points"
        )
    ra = active_r(rs)
    history = [0.5 * float(np.sum(ra * ra))]
    lam = 1e-3
    nu = 2.0
    converged = False
    message = "iteration limit reached"
    it = 0
    for it in range(1, max_iterations + 1):
        if trace.cancelled():
            raise Cancelled(f"{trace_name}: cancelled after {it - 1} iterations")
        n = _normal_equations(layout, lins, weights(rs))
        s, sa, sb = _scaled(n, None)
        accepted = False
        tries = 0
        while not accepted:
            y = _damped_step(s, lam)
            if y is None:
                lam *= nu
                nu *= 2
                if lam > 1e16:
                    break
                continue
            da, db = y[0] / sa, y[1] / sb
            d = np.concatenate([da, db.reshape(-1)])
            x_new = x + d
            tries += 1
            if trial_jacobians and tries == 1:
                lins_new = linearize(x_new)
                rs_new = [lin.r for lin in lins_new]
            else:  # after a rejection the next trial is likely rejected too: residuals only
                lins_new = None
                rs_new = residuals(x_new)
            cost_new, _ = cost_of(rs_new)
            if cost_new < cost:
                g_d = float(n.ga @ da) + float(np.sum(n.gb * db))
                lam = damping_after_success(lam, cost - cost_new, -g_d - 0.5 * _quadratic(n, da, db))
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
        step_small = np.sqrt(np.sum(d * d)) <= xtol * (np.sqrt(np.sum(x * x)) + xtol)
        x, cost = x_new, cost_new
        lins = lins_new if lins_new is not None else linearize(x)
        rs = [lin.r for lin in lins]
        ra = active_r(rs)
        history.append(0.5 * float(np.sum(ra * ra)))
        trace.scalar(f"{trace_name}/cost", history[-1], it)
        if rel_drop < ftol or step_small:
            converged = True
            message = "converged"
            break

    ra = active_r(rs)
    dof = max(M - K, 1)
    s2 = float(np.sum(ra * ra)) / dof
    sigma = np.full(K, np.nan)
    cov = None
    if covariance:
        cov = _global_covariance(layout, lins, s2, trace_name)
        sigma[:G] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return LeastSquaresResult(
        x=x, cost=0.5 * float(np.sum(ra * ra)), residuals=ra, jacobian=None, sigma=sigma, covariance=cov,
        iterations=it, converged=converged, message=message, cost_history=history, residual_variance=s2,
    )


def _global_covariance(layout: SchurLayout, lins: Sequence[Linearization], s2: float, name: str) -> np.ndarray:
    """s² S⁻¹ (G, G) with S = U − Σ_v W_v V_v⁻¹ W_vᵀ of the unweighted Jacobian, Jacobi-scaled."""
    n = _normal_equations(layout, lins, [None] * len(layout.families))
    s, sa, _ = _scaled(n, 1e-300)
    G = layout.n_global
    singular = DegenerateInputError(
        f"{name}: the data do not determine every parameter (singular normal "
        "equations); capture views with more varied board orientations"
    )
    try:
        Lv = np.linalg.cholesky(s.V)
    except np.linalg.LinAlgError:
        raise singular from None
    Linv = np.linalg.inv(Lv)
    Vinv = np.matmul(Linv.transpose(0, 2, 1), Linv)
    S = s.U - np.matmul(np.matmul(s.W, Vinv), s.W.transpose(0, 2, 1)).sum(axis=0)
    try:
        Sinv = sla.cho_solve(sla.cho_factor(S, lower=True), np.eye(G))
    except (np.linalg.LinAlgError, ValueError):
        try:
            Sinv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            raise singular from None
    block = Sinv / np.outer(sa, sa) * s2
    if not np.all(np.isfinite(block)):
        raise DegenerateInputError(
            f"{name}: the parameter covariance is not finite; the views do not determine every parameter"
        )
    return block
