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


def test_coverage_of_too_wide_and_too_narrow_variances_per_class():
    """Errors of std ``k σ`` are covered at ``2Φ(1/k) − 1`` by ``μ ± σ`` (scipy's normal CDF), class by class."""
    mu, var, Y, near = sample()
    cov = C.coverage(mu, var, Y, near)
    for cls, k in zip(C.CLASSES, (0.3, 1.5)):
        for j in (1, 2):
            assert cov[f"test_coverage_{j}sigma_{cls}"] == pytest.approx(2 * stats.norm.cdf(j / k) - 1, abs=0.015)
    assert not any(k.endswith("_encounter") for k in C.coverage(mu, var, Y, np.zeros(len(mu), bool)))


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


def test_encounter_mask_at_the_threshold():
    x = np.array([[0.0, 0.0], [1.4, 0.0], [1.5, 0.0], [0.0, 2.0]])
    ob = np.zeros((4, 4))
    np.testing.assert_array_equal(C.encounter_mask(x, ob), [True, True, False, False])


def test_bad_input_fails_early():
    mu, var, Y, near = sample(n=100)
    with pytest.raises(ValueError, match="one shape"):
        C.coverage(mu, var[:, :1], Y, near)
    with pytest.raises(ValueError, match="boolean"):
        C.coverage(mu, var, Y, near.astype(int))
    bad = var.copy()
    bad[3, 1] = 0.0
    with pytest.raises(ValueError, match="finite and > 0"):
        C.gaussian_nll(mu, bad, Y, near)
