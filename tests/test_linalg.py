"""Our plain-XLA Cholesky and triangular solves against numpy / scipy, and the MPC inner loop
free of LAPACK custom calls (the cause of the two-device deadlock found on 2026-12-14)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from gpcjax import linalg, mpc
from gpcjax import robot as robots
from gpcjax.cost import CostParams


def spd(n, seed, cond=1e6):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (Q * np.geomspace(1.0, 1.0 / cond, n)) @ Q.T


@pytest.mark.parametrize("n", [1, 2, 7, 20, 60])
def test_cholesky_and_solve_match_lapack(n):
    A = spd(n, n)
    b = np.random.default_rng(100 + n).standard_normal(n)
    L = np.asarray(jax.jit(linalg.cholesky)(jnp.asarray(A)))
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=0, atol=1e-12 * np.abs(L).max())
    assert np.all(np.triu(L, 1) == 0.0)
    x = np.asarray(jax.jit(linalg.cho_solve)(jnp.asarray(L), jnp.asarray(b)))
    ref = scipy.linalg.cho_solve((np.linalg.cholesky(A), True), b)
    np.testing.assert_allclose(x, ref, rtol=1e-8 * np.abs(ref).max() / np.abs(ref).min(), atol=1e-12)
    np.testing.assert_allclose(A @ x, b, atol=1e-8)
    y = np.asarray(linalg.solve_lower(jnp.asarray(L), jnp.asarray(b)))
    np.testing.assert_allclose(y, scipy.linalg.solve_triangular(L, b, lower=True), rtol=1e-10, atol=1e-10)


def test_vmap_equals_loop_and_indefinite_gives_nan():
    As = jnp.stack([jnp.asarray(spd(12, s, cond=1e3)) for s in range(5)])
    batched = jax.vmap(linalg.cholesky)(As)
    for i in range(5):
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(linalg.cholesky(As[i])), rtol=0, atol=1e-14)
    indefinite = jnp.diag(jnp.array([1.0, -1.0, 2.0]))
    assert np.isnan(np.asarray(linalg.cholesky(indefinite))).any()


def test_gauss_newton_solver_lowers_without_lapack_calls():
    """The batched default solver compiles to plain XLA: no custom call that could block a pool thread."""
    mp = mpc.MPCParams(horizon=30)
    K = 4
    data = mpc.OCPData(
        x0=jnp.zeros((K, 10)), ref=jnp.zeros((K, 31, 8)), obstacle=jnp.ones((K, 4)), u_prev=jnp.zeros((K, 2))
    )
    # the lowered module (independent of any compilation cache) names every custom call
    text = mpc.solve_batch.lower(mp, robots.ddmr(), CostParams(), data, jnp.zeros((K, 30, 2))).as_text()
    calls = set(re.findall(r"custom_call @(\w+)", text))
    assert "stablehlo.while" in text  # the solver's loop is there: the search below is not vacuous
    assert not {c for c in calls if "lapack" in c}, calls
    # the same search finds LAPACK where it is used (jnp.linalg.cholesky)
    control = jax.jit(jnp.linalg.cholesky).lower(jnp.eye(3)).as_text()
    assert any("lapack" in c for c in re.findall(r"custom_call @(\w+)", control))
