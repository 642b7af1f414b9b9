"""Which parameters of a fit the data cannot support: σ larger than the value, or a pair of
parameters so correlated that the data determine only a combination of them.

The rule is shared by the verdict (``calib/assess.py``, check ``identifiability``) and the data-
driven model choice (``calib/model_selection.py``), which never keeps a term it rejects.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: a parameter whose σ exceeds this fraction of its magnitude is not supported by the data
SIGMA_RATIO_LIMIT = 1.0
#: a pair of parameters correlated beyond this (|ρ|) is determined only as a combination
CORRELATION_LIMIT = 0.99

#: parameters whose σ is compared with their magnitude: the terms that a model may or may not
#: need. Focal lengths and the principal point are always needed and scale-like; their size says
#: nothing of whether the data support them (their σ enters the whole-image uncertainty instead).
_ALWAYS_NEEDED = frozenset({"fx", "fy", "f", "cx", "cy", "xi", "alpha", "beta"})
#: pairs whose strong correlation is the geometry of every camera, not a term too many: the focal
#: lengths move together with the board distance; the aspect ratio they define is well determined
_BENIGN_PAIRS = frozenset({frozenset({"fx", "fy"})})


@dataclass(frozen=True)
class UnsupportedTerm:
    """A parameter the data cannot support: ``name``, the ``reason`` (one phrase), and the figure
    (``sigma_ratio`` = σ / |value|, or ``correlation`` with ``partner``)."""

    name: str
    reason: str
    sigma_ratio: float = float("nan")
    correlation: float = float("nan")
    partner: str | None = None


def unsupported_terms(
    names: Sequence[str],
    values: Mapping[str, float],
    covariance: np.ndarray,
    *,
    sigma_ratio_limit: float = SIGMA_RATIO_LIMIT,
    correlation_limit: float = CORRELATION_LIMIT,
    effect_px: Mapping[str, float] | None = None,
    effect_limit_px: float = 0.0,
) -> list[UnsupportedTerm]:
    """The terms among ``names`` (the covariance's rows, (P, P), in the parameters' units) that
    the data cannot support, the least supported first; names outside ``values`` (rig terms) are
    left out of the σ test but kept in the correlation test.

    ``effect_px``: how far one σ of each term alone moves the projection, at worst over the image
    (px); given, a term is reported only when that exceeds ``effect_limit_px``: a term the data
    pin to a negligible size (a tangential term of 1e-5 ± 1e-4, moving no pixel by 0.1 px) is
    supported as negligible, not unsupported."""
    C = np.asarray(covariance, dtype=float)
    sig = np.sqrt(np.clip(np.diag(C), 0.0, None))
    out: list[UnsupportedTerm] = []
    def negligible(n: str) -> bool:
        return effect_px is not None and not (effect_px.get(n, np.inf) > effect_limit_px)

    for i, n in enumerate(names):
        if n in _ALWAYS_NEEDED or n not in values or not np.isfinite(sig[i]) or negligible(n):
            continue
        v = abs(float(values[n]))
        ratio = sig[i] / v if v > 0 else float("inf")
        if ratio > sigma_ratio_limit:
            out.append(UnsupportedTerm(n, f"σ {sig[i]:.2g} exceeds its value {values[n]:.3g}", sigma_ratio=ratio))
    with np.errstate(invalid="ignore", divide="ignore"):
        R = C / np.outer(sig, sig)
    flagged = {u.name for u in out}
    P = len(names)
    for i in range(P):
        for j in range(i + 1, P):
            r = R[i, j]
            if not np.isfinite(r) or abs(r) <= correlation_limit:
                continue
            if frozenset({names[i], names[j]}) in _BENIGN_PAIRS:
                continue
            # two parameters every fit needs (double sphere's f and α, the unified model's f and ξ:
            # both scale the image near the axis): no term to drop, their covariance is the σ
            if names[i] in _ALWAYS_NEEDED and names[j] in _ALWAYS_NEEDED:
                continue
            # name the term a model can drop: the later (higher-order) one of the pair
            term, partner = (names[j], names[i]) if names[j] not in _ALWAYS_NEEDED else (names[i], names[j])
            if term in flagged or negligible(term):
                continue
            flagged.add(term)
            out.append(UnsupportedTerm(term, f"correlated {r:+.4f} with {partner}", correlation=float(r),
                                       partner=partner))
    out.sort(key=lambda u: -(u.sigma_ratio if np.isfinite(u.sigma_ratio) else abs(u.correlation)))
    return out
