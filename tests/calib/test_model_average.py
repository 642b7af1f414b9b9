"""Averaging a projection over nested models by their evidence (calib/model_average.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.calib.model_average import ONE_SIGMA_MASS, bic, bic_weights, mixture_radius


def test_bic_is_chi2_plus_the_parameters_times_log_n():
    assert bic(100.0, 3, 1000) == pytest.approx(100.0 + 3 * math.log(1000), rel=1e-15)


def test_weights_follow_exp_of_minus_half_the_bic_difference():
    w = bic_weights([1000.0, 1000.0 + 2 * math.log(10.0), 5000.0])
    # ten times less likely, and a model 4,000 above as good as impossible (no underflow for all)
    assert w[0] / w[1] == pytest.approx(10.0, rel=1e-12)
    assert w[2] < 1e-300 and w.sum() == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("bad", [[], [1.0, math.nan], [math.inf]])
def test_weights_refuse_scores_that_are_not_finite(bad):
    with pytest.raises(ValueError, match="finite"):
        bic_weights(bad)


def test_one_model_alone_gives_its_sigma():
    s = np.array([[0.2, 1.5], [3.0, 0.01]])
    r = mixture_radius([1.0], [np.zeros_like(s)], [s])
    np.testing.assert_allclose(r, s, rtol=1e-9)


def test_the_radius_holds_the_mass_of_the_mixture_sampled():
    """Two models: the kept one (σ 0.4 px) with weight 0.3, a richer one 3 px away (σ 1.2 px) with
    0.7. 400,000 draws of the mixture along each offset: the fraction inside the radius is
    68.27 % to the draws' own scatter (σ of a fraction: 0.07 %)."""
    rng = np.random.default_rng(5)
    w, d, s = [0.3, 0.7], [0.0, 3.0], [0.4, 1.2]
    r = float(mixture_radius(w, [np.array(x) for x in d], [np.array(x) for x in s]))
    n = 400_000
    pick = rng.random(n) < w[0]
    x = np.where(pick, d[0] + s[0] * rng.normal(size=n), d[1] + s[1] * rng.normal(size=n))
    assert np.mean(np.abs(x) <= r) == pytest.approx(ONE_SIGMA_MASS, abs=0.003)
    # about sqrt(d² + σ²) of the model with most of the weight, more than the kept model's σ
    assert 0.4 < r < math.hypot(3.0, 1.2)


def test_models_that_cannot_project_a_node_leave_it_unbounded_when_they_hold_much_of_the_weight():
    nan = np.array(np.nan)
    assert np.isinf(mixture_radius([0.6, 0.4], [nan, np.array(0.0)], [nan, np.array(0.5)]))
    # 10 % of the weight unprojected: the rest must hold 68.3 % of all, so the radius grows
    r = float(mixture_radius([0.1, 0.9], [nan, np.array(0.0)], [nan, np.array(0.5)]))
    assert r == pytest.approx(0.5 * 1.17138, rel=1e-4)  # 0.5 Φ⁻¹((1 + 0.6827 / 0.9) / 2)
    # no model projects it: unknown
    assert np.isnan(mixture_radius([0.5, 0.5], [nan, nan], [nan, nan]))
