"""Derivative observations (gpcjax.gp.derivatives) against finite differences of the kernels, the
finite-difference limit of value pairs, the interpolation property and the exact GP."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gpcjax.gp import derivatives as D
from gpcjax.gp import kernels
from gpcjax.gp import model as M

LS = np.array([0.7, 1.3, 2.1])


def params(name, ls=LS, var=1.7, alpha=0.8):
    return kernels.KernelParams(jnp.asarray(ls), jnp.asarray(var), jnp.asarray(alpha if name == "rq" else 1.0))


def points(n, d=3, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-1.5, 1.5, (n, d))), jnp.asarray(rng.normal(size=(n, d)))


@pytest.mark.parametrize("name", kernels.KERNELS)
def test_profile_derivatives_match_central_differences(name):
    p = params(name)
    prof = kernels.profile(name)
    r2 = jnp.array([0.01, 0.3, 1.0, 2.5, 6.0])
    h = 1e-5
    d1, d2 = D.profile_derivatives(name, p, r2)
    fd1 = (prof(p, r2 + h) - prof(p, r2 - h)) / (2 * h)
    fd2 = (prof(p, r2 + h) - 2 * prof(p, r2) + prof(p, r2 - h)) / h**2
    np.testing.assert_allclose(d1, fd1, rtol=1e-7)
    np.testing.assert_allclose(d2, fd2, rtol=1e-4)


@pytest.mark.parametrize("name", kernels.KERNELS)
def test_cross_and_derivative_covariances_match_finite_differences(name):
    p = params(name)
    k = kernels.get(name)
    X1, U = points(4, seed=1)
    X2, V = points(5, seed=2)
    h = 1e-4
    fd_cross = np.array([[(k(p, x, xp + h * v) - k(p, x, xp - h * v)) / (2 * h) for xp, v in zip(X2, V)] for x in X1])
    np.testing.assert_allclose(D.cross_covariance(name, p, X1, X2, V), fd_cross, rtol=1e-6, atol=1e-10)

    def mixed(x, u, xp, v):
        return (
            k(p, x + h * u, xp + h * v)
            - k(p, x + h * u, xp - h * v)
            - k(p, x - h * u, xp + h * v)
            + k(p, x - h * u, xp - h * v)
        ) / (4 * h * h)

    fd_dd = np.array([[mixed(x, u, xp, v) for xp, v in zip(X2, V)] for x, u in zip(X1, U)])
    np.testing.assert_allclose(D.derivative_covariance(name, p, X1, U, X2, V), fd_dd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("name", kernels.KERNELS)
def test_derivative_variance_is_the_coincident_covariance(name):
    p = params(name)
    k = kernels.get(name)
    X, V = points(6, seed=3)
    var = D.derivative_variance(name, p, V)
    np.testing.assert_allclose(jnp.diag(D.derivative_covariance(name, p, X, V, X, V)), var, rtol=1e-12)
    h = 1e-4  # Var of the central difference of f along v
    fd = np.array(
        [
            (k(p, x + h * v, x + h * v) - 2 * k(p, x + h * v, x - h * v) + k(p, x - h * v, x - h * v)) / (4 * h * h)
            for x, v in zip(X, V)
        ]
    )
    # Matérn-3/2 is not twice differentiable at r = 0: its central difference converges at first order in h
    np.testing.assert_allclose(var, fd, rtol=1e-3 if name == "matern32" else 1e-5)
    # the joint prior of values and derivatives is a covariance matrix
    Xf, _ = points(7, seed=4)
    ev = np.linalg.eigvalsh(np.asarray(D.joint_covariance(name, p, Xf, X, V)))
    assert ev.min() > -1e-9 * ev.max()


def raw_for(name, ls, var=1.0, noise=2e-6):
    return M.unconstrain(jnp.asarray(ls), var, noise, 0.8 if name == "rq" else 1.0)


@pytest.mark.parametrize("name", ["rbf", "matern52", "rq"])
def test_derivative_observation_is_the_limit_of_value_pairs(name):
    """Values at x and x + h v, conditioned on, approach a value and the slope (y(x+hv) − y(x))/h at x
    as h → 0 (noise σ² per value: 2σ²/h² on the slope): the posterior means converge at first order in
    h. A signal variance of 1e4 keeps the noise floor (1e-6) negligible."""
    f = lambda X: 100.0 * (jnp.sin(1.3 * X[:, 0]) + 0.5 * jnp.cos(X[:, 1]))  # noqa: E731
    X, _ = points(6, d=2, seed=5)
    V = jnp.asarray(np.random.default_rng(6).normal(size=(6, 2)))
    Xs, _ = points(9, d=2, seed=7)
    s2 = 2e-6
    raw = raw_for(name, np.array([0.9, 1.2]), var=1e4, noise=s2)
    errs = []
    for h in (3e-2, 1e-2, 3e-3):
        Xp = X + h * V
        pair, _ = M.exact_posterior(name, raw, jnp.concatenate([X, Xp]), jnp.concatenate([f(X), f(Xp)]), Xs)
        deriv, _ = D.exact_posterior(name, raw, X, f(X), X, V, (f(Xp) - f(X)) / h, 2 * s2 / h**2, Xs)
        errs.append(float(jnp.max(jnp.abs(pair - deriv))) / 100.0)
    assert errs[0] > 2.0 * errs[1] > 4.0 * errs[2], errs
    assert errs[2] < 1e-2, errs


@pytest.mark.parametrize("name", ["rbf", "matern52", "matern32"])
def test_posterior_slope_interpolates_a_precise_derivative_observation(name):
    X, _ = points(5, d=3, seed=8)
    Xd, Vd = points(4, d=3, seed=9)
    y = jnp.sin(X[:, 0])
    g = jnp.array([0.7, -1.2, 0.3, 2.0])
    raw = raw_for(name, LS, noise=2e-6)
    mean = lambda Xs: D.exact_posterior(name, raw, X, y, Xd, Vd, g, 1e-10, Xs)[0]  # noqa: E731
    slope = jax.jvp(mean, (Xd,), (Vd,))[1]  # ∂_v μ at each derivative point along its own direction
    np.testing.assert_allclose(slope, g, atol=1e-4)


def test_no_derivative_observation_reduces_to_the_plain_gps():
    X, _ = points(30, d=3, seed=10)
    y = jnp.sin(X[:, 0]) + X[:, 1]
    Xs, _ = points(8, d=3, seed=11)
    raw = raw_for("matern52", LS, noise=0.01)
    none = jnp.zeros((0, 3))
    mu, var = D.exact_posterior("matern52", raw, X, y, none, none, jnp.zeros(0), 1.0, Xs)
    mu0, var0 = M.exact_posterior("matern52", raw, X, y, Xs)
    np.testing.assert_allclose(mu, mu0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(var, var0, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(
        D.exact_lml("matern52", raw, X, y, none, none, jnp.zeros(0), 1.0),
        M.exact_lml("matern52", raw, X, y),
        rtol=1e-12,
    )
    Z = X[:10]
    a = D.sgpr_predictor("matern52", raw, Z, X, y, none, none, jnp.zeros(0), 1.0)
    b = M.sgpr_predictor("matern52", raw, Z, X, y)
    np.testing.assert_allclose(a.w, b.w, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(b.w))))
    np.testing.assert_allclose(a.W, b.W, rtol=1e-8, atol=1e-8 * float(jnp.max(jnp.abs(b.W))))
    np.testing.assert_allclose(
        D.sgpr_bound("matern52", raw, Z, X, y, none, none, jnp.zeros(0), 1.0),
        M.sgpr_elbo("matern52", raw, Z, X, y),
        rtol=1e-10,
    )


@pytest.mark.parametrize("name", ["rbf", "matern52"])
def test_sgpr_with_dense_inducing_inputs_approaches_the_exact_gp(name):
    """1-D, values at 12 points and slopes at 8: the SGPR predictor's mean and variance approach the
    exact GP's as the inducing inputs fill the interval, and its bound stays below the exact LML."""
    rng = np.random.default_rng(12)
    X = jnp.asarray(rng.uniform(-2, 2, (12, 1)))
    Xd = jnp.asarray(rng.uniform(-2, 2, (8, 1)))
    Vd = jnp.ones((8, 1))
    y, g = jnp.sin(2 * X[:, 0]), 2 * jnp.cos(2 * Xd[:, 0])
    Xs = jnp.linspace(-1.8, 1.8, 15)[:, None]
    raw = raw_for(name, np.array([0.6]), noise=1e-3)
    lam = 1e-2
    mu, var = D.exact_posterior(name, raw, X, y, Xd, Vd, g, lam, Xs)
    lml = float(D.exact_lml(name, raw, X, y, Xd, Vd, g, lam))
    errs, gaps = [], []
    for m in (6, 20, 80):
        Z = jnp.linspace(-2.5, 2.5, m)[:, None]
        pred = D.sgpr_predictor(name, raw, Z, X, y, Xd, Vd, g, lam)
        mus, vs = jax.vmap(lambda x: M.predict_one(name, pred, x)[:2])(Xs)
        errs.append(float(jnp.max(jnp.abs(mus - mu)) + jnp.max(jnp.abs(vs - var))))
        gaps.append(lml - float(D.sgpr_bound(name, raw, Z, X, y, Xd, Vd, g, lam)))
    assert min(gaps) > -1e-8, gaps  # a lower bound
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.05 * gaps[0], gaps
    assert errs[0] > errs[2] and errs[2] < 1e-3, errs


def test_jit_changes_nothing_and_bad_input_names_the_dimensions():
    X, V = points(6, d=3, seed=13)
    raw = raw_for("matern52", LS, noise=0.01)
    args = ("matern52", raw, X[:4], X, jnp.sin(X[:, 0]), X[:3], V[:3], jnp.ones(3), 0.1)
    eager = D.sgpr_predictor(*args)
    jitted = jax.jit(D.sgpr_predictor, static_argnums=0)(*args)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    kp, _ = M.constrain(raw)
    with pytest.raises(ValueError, match="dimension 3"):
        D.cross_covariance("matern52", kp, X, X[:, :2], V[:, :2])
    with pytest.raises(ValueError, match="gp.kernel"):
        D.profile_derivatives("cosine", kp, jnp.ones(2))
