"""The calibration by state class (gpcjax.calibration) against known distributions and scipy."""

import numpy as np
import pytest
from scipy import stats

from gpcjax import calibration as C


def sample(n=20_000, true_std=(0.3, 1.5), seed=0):
    """Labels whose errors have std ``true_std[class] × σ`` under a predictive (μ, σ²)."""
    rng = np.random.default_rng(seed)
    mu = rng.normal(size=(n, 2))
    var = rng.uniform(0.5, 2.0, size=(n, 2))
    near = rng.random(n) < 0.3
    k = np.where(near, true_std[1], true_std[0])[:, None]
    Y = mu + k * np.sqrt(var) * rng.normal(size=(n, 2))
    return mu, var, Y, near


def test_gaussian_coverage_constants_match_scipy():
    for k, p in C.GAUSSIAN_COVERAGE.items():
        assert p == pytest.approx(stats.norm.cdf(k) - stats.norm.cdf(-k), abs=1e-15)


@pytest.mark.parametrize("method", C.SCALE_METHODS)
def test_scale_recovers_the_true_spread_per_class(method):
    mu, var, Y, near = sample()
    s = C.variance_scale(mu, var, Y, near, method)
    assert s.shape == (2, 2)
    np.testing.assert_allclose(s[0], 0.3**2, rtol=0.05)  # tracking: over-wide by 1/0.3
    np.testing.assert_allclose(s[1], 1.5**2, rtol=0.05)  # encounter: too narrow


@pytest.mark.parametrize("method", C.SCALE_METHODS)
def test_scaled_variance_is_calibrated_on_new_draws(method):
    mu, var, Y, near = sample(seed=0)
    s = C.variance_scale(mu, var, Y, near, method)
    mu2, var2, Y2, near2 = sample(seed=1)
    before = C.coverage(mu2, var2, Y2, near2)
    after = C.coverage(mu2, C.scaled(var2, near2, s), Y2, near2)
    assert before["test_coverage_1sigma_tracking"] > 0.99 and before["test_coverage_1sigma_encounter"] < 0.5
    for cls in C.CLASSES:
        assert after[f"test_coverage_1sigma_{cls}"] == pytest.approx(C.GAUSSIAN_COVERAGE[1], abs=0.015)
        assert after[f"test_coverage_2sigma_{cls}"] == pytest.approx(C.GAUSSIAN_COVERAGE[2], abs=0.01)
    nll_b, nll_a = C.gaussian_nll(mu2, var2, Y2, near2), C.gaussian_nll(mu2, C.scaled(var2, near2, s), Y2, near2)
    assert all(nll_a[c] < nll_b[c] for c in C.CLASSES)


def test_on_its_own_data_the_scale_puts_the_quantile_at_one():
    mu, var, Y, near = sample(n=3_000)
    s = C.variance_scale(mu, var, Y, near)
    z = np.abs(Y - mu) / np.sqrt(C.scaled(var, near, s))
    for mask in (~near, near):
        np.testing.assert_allclose(np.quantile(z[mask], C.GAUSSIAN_COVERAGE[1], axis=0), 1.0, rtol=1e-12)


def test_the_likelihood_scale_minimises_the_nll_on_its_data():
    mu, var, Y, near = sample(n=3_000)
    s = C.variance_scale(mu, var, Y, near, "likelihood")
    best = C.gaussian_nll(mu[:, :1], C.scaled(var, near, s)[:, :1], Y[:, :1], near)
    for f in (0.9, 1.1):  # a factor either way of the optimum scores worse, class by class
        worse = C.gaussian_nll(mu[:, :1], f * C.scaled(var, near, s)[:, :1], Y[:, :1], near)
        assert all(worse[c] > best[c] for c in C.CLASSES)


def test_coverage_counts_and_nll_match_scipy():
    mu = np.zeros((4, 1))
    var = np.ones((4, 1))
    Y = np.array([[0.5], [1.5], [2.5], [-0.9]])
    near = np.array([False, False, True, True])
    cov = C.coverage(mu, var, Y, near)
    assert cov["test_coverage_1sigma"] == 0.5 and cov["test_coverage_2sigma"] == 0.75
    assert cov["test_coverage_1sigma_tracking"] == 0.5 and cov["test_coverage_2sigma_encounter"] == 0.5
    nll = C.gaussian_nll(mu, 4.0 * var, Y, near)
    assert nll["tracking"] == pytest.approx(-stats.norm.logpdf(Y[:2, 0], scale=2.0).mean(), rel=1e-14)
    assert nll["encounter"] == pytest.approx(-stats.norm.logpdf(Y[2:, 0], scale=2.0).mean(), rel=1e-14)


def test_a_class_without_states_has_no_key_and_a_small_one_keeps_scale_one():
    mu, var, Y, near = sample(n=500)
    none = np.zeros(500, bool)
    assert not any(k.endswith("_encounter") for k in C.coverage(mu, var, Y, none))
    few = none.copy()
    few[:10] = True
    s = C.variance_scale(mu, var, Y, few)
    np.testing.assert_array_equal(s[1], 1.0)
    assert np.all(s[0] != 1.0)


def test_encounter_mask_at_the_threshold():
    x = np.array([[0.0, 0.0], [1.4, 0.0], [1.5, 0.0], [0.0, 2.0]])
    ob = np.zeros((4, 4))
    np.testing.assert_array_equal(C.encounter_mask(x, ob), [True, True, False, False])


def test_bad_input_fails_early():
    mu, var, Y, near = sample(n=100)
    with pytest.raises(ValueError, match="method"):
        C.variance_scale(mu, var, Y, near, "isotonic")
    with pytest.raises(ValueError, match="one shape"):
        C.variance_scale(mu, var[:, :1], Y, near)
    with pytest.raises(ValueError, match="boolean"):
        C.coverage(mu, var, Y, near.astype(int))
    bad = var.copy()
    bad[3, 1] = 0.0
    with pytest.raises(ValueError, match="finite and > 0"):
        C.gaussian_nll(mu, bad, Y, near)
