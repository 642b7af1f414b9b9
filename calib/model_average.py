"""Averaging a projection over nested camera models by their evidence.

A calibration keeps one model, but the corners it was fitted to also support, to some degree,
richer models of the same family (a term more, a term freed). Where the data end, those models
project differently, and what the kept model leaves out is exactly that difference. The
Bayesian answer is to average over the models (Bayesian model averaging; the evidence of each
approximated by its Bayesian information criterion, Schwarz 1978): model ``m`` gets the weight
``w_m ∝ exp(−BIC_m / 2)``, and at a pixel the projection is distributed as the mixture of each
model's Gaussian, centred ``d_m`` pixels from the kept model's projection (its projection
difference) with that model's σ.

The figure the verdict judges at a pixel is the radius about the kept model's projection that
holds 68.3 % of the mixture, each component taken as a folded normal along its own offset
(``|d_m + σ_m z|``, the worst direction's σ): for the kept model alone it is its σ; where a
richer model with most of the weight lies ``d`` away it is about ``sqrt(d² + σ²)``. A model that
cannot project a pixel's ray adds no mass at any finite radius there, so where such models hold
more than 31.7 % of the weight the radius is unbounded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.special import ndtr

#: the mass of a normal within one σ of its mean: the radius is a "σ" for one Gaussian
ONE_SIGMA_MASS = float(math.erf(1.0 / math.sqrt(2.0)))
#: a model whose weight is below this takes no part (its mass cannot move a radius's digits)
NEGLIGIBLE_WEIGHT = 1e-9


def bic(chi2: float, free: int, observations: int) -> float:
    """Schwarz's criterion ``χ² + k ln n`` of a fit: ``chi2`` the residuals' sum of squares over the
    noise variance, ``free`` its free parameters ``k``, ``observations`` the scalar residuals ``n``."""
    return float(chi2) + int(free) * math.log(int(observations))


def residual_variance(rms_px: float, points: int, free: int, views: int) -> float:
    """The noise variance per coordinate (px²) a fit's residuals give: their sum of squares
    (``rms_px² · points``) over its degrees of freedom, 2 per corner less the ``free`` intrinsics
    and 6 pose parameters per view."""
    return float(rms_px**2 * points / max(2 * points - free - 6 * views, 1))


def folded_normal_mass(radius_px: np.ndarray, offset_px: np.ndarray, sigma_px: np.ndarray) -> np.ndarray:
    """``P(|d + σ z| ≤ r)``, z ~ N(0, 1), at each node: the mass of one model's projection within
    ``radius_px`` of the kept model's (its offset ``d`` and σ); NaN where the offset or σ is unknown."""
    d, s = np.abs(np.asarray(offset_px, dtype=float)), np.asarray(sigma_px, dtype=float)
    known = np.isfinite(d) & np.isfinite(s)
    s_ = np.where(known, np.maximum(s, 1e-12), 1.0)
    d_ = np.where(known, d, 0.0)
    m = ndtr((radius_px - d_) / s_) - ndtr((-radius_px - d_) / s_)
    return np.where(known, m, np.nan)


def bic_weights(scores: Sequence[float]) -> np.ndarray:
    """The posterior weights ``exp(−BIC/2)`` of models with these BIC ``scores``, normalised (the
    lowest score is subtracted first, so that no weight underflows to nothing for all)."""
    s = np.asarray(scores, dtype=float)
    if s.ndim != 1 or s.size == 0 or not np.all(np.isfinite(s)):
        raise ValueError(f"BIC scores must be a non-empty list of finite numbers; got {list(s)}")
    w = np.exp(-(s - s.min()) / 2.0)
    return w / w.sum()


def mixture_radius(weights: Sequence[float], offsets_px: Sequence[np.ndarray], sigmas_px: Sequence[np.ndarray],
                   mass: float = ONE_SIGMA_MASS) -> np.ndarray:
    """At each node, the radius (px) about the kept model's projection that holds ``mass`` of the
    weighted mixture (module text). ``weights`` (M,) summing to 1; ``offsets_px`` and ``sigmas_px``
    M arrays of one shape: each model's distance from the kept model's projection (0 for the kept
    model itself) and its σ, NaN where the model cannot project the node. NaN where no model
    projects the node; inf where those that do hold less than ``mass``."""
    w = np.asarray(weights, dtype=float)
    if not (0.0 < mass < 1.0):
        raise ValueError(f"mass must lie in (0, 1); got {mass}")
    if len(offsets_px) != w.size or len(sigmas_px) != w.size:
        raise ValueError(f"{w.size} weights for {len(offsets_px)} offset and {len(sigmas_px)} σ maps")
    keep = [i for i in range(w.size) if w[i] > NEGLIGIBLE_WEIGHT]
    d = np.stack([np.abs(np.asarray(offsets_px[i], dtype=float)) for i in keep])
    s = np.stack([np.asarray(sigmas_px[i], dtype=float) for i in keep])
    wk = w[keep].reshape((-1,) + (1,) * (d.ndim - 1))
    known = np.isfinite(d) & np.isfinite(s)
    held = np.sum(np.where(known, wk, 0.0), axis=0)  # the most mass any radius can hold

    def inside(r: np.ndarray) -> np.ndarray:
        return np.sum(np.where(known, wk * np.nan_to_num(folded_normal_mass(r, d, s)), 0.0), axis=0)

    out = np.full(d.shape[1:], np.nan)
    any_known = known.any(axis=0)
    reach = any_known & (held > mass * (1.0 + 1e-12))
    out[any_known & ~reach] = np.inf
    if reach.any():
        lo = np.zeros(out.shape)
        hi = np.max(np.where(known, d + 10.0 * s, 0.0), axis=0)  # every model's mass all but in
        for _ in range(64):  # bisection: the radius to well below a millionth of its value
            mid = 0.5 * (lo + hi)
            low = inside(mid) < mass
            lo = np.where(low, mid, lo)
            hi = np.where(low, hi, mid)
        out[reach] = (0.5 * (lo + hi))[reach]
    return out
