"""Small dense linear algebra in plain XLA ops, for the MPC's inner loop.

On the CPU, ``jnp.linalg.cholesky`` and ``jax.scipy.linalg.solve_triangular`` lower to jaxlib's
LAPACK custom calls (``lapack_dpotrf_ffi``, ``lapack_dtrsm_ffi``). Under ``vmap`` these kernels
split a large enough batch into tasks on XLA's intra-op thread pool and *block the calling pool
thread* until the tasks finish (``jax::ParallelBatchMap``, jaxlib 0.10). When the environments
are sharded over as many CPU devices as the pool has threads (our default: one device per
core), every pool thread can end up blocked inside such a kernel and nobody is left to run the
queued tasks: the process deadlocks at 0 % CPU (found 2026-12-14: every horizon but 10 hung on two
devices, because only from 2N × 2N ≈ 30 × 30 with enough lanes per device is the batch split).

The functions here do the same factorisation and solves with ``fori_loop`` over columns and
vectorised row updates: no custom call, so no nested blocking parallelism, at any size.
They are meant for the small (2N × 2N, N ≤ a few dozen) systems of one OCP; the GP's large
factorisations keep LAPACK.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

__all__ = ["cholesky", "solve_lower", "solve_upper_t", "cho_solve"]


def cholesky(A: Array) -> Array:
    """Lower Cholesky factor ``L`` of a symmetric positive definite ``A`` (n, n): ``A = L Lᵀ``.

    Column-oriented (left-looking) algorithm: column ``j`` is
    ``L[j:, j] = (A[j:, j] − L[j:, :j] L[j, :j]ᵀ) / L[j, j]``. A matrix that is not positive
    definite gives NaN in ``L`` (as LAPACK's ``potrf`` under JAX does).
    """
    n = A.shape[-1]
    idx = jnp.arange(n)

    def body(j, L):
        lj = L[j]  # columns < j are final, columns >= j still zero
        d = jnp.sqrt(A[j, j] - lj @ lj)
        col = (A[:, j] - L @ lj) / d
        col = jnp.where(idx > j, col, 0.0).at[j].set(d)
        return L.at[:, j].set(col)

    return jax.lax.fori_loop(0, n, body, jnp.zeros_like(A))


def solve_lower(L: Array, b: Array) -> Array:
    """``y`` with ``L y = b`` for lower-triangular ``L`` (n, n) and ``b`` (n,) (forward substitution)."""
    n = L.shape[-1]

    def body(i, y):
        return y.at[i].set((b[i] - L[i] @ y) / L[i, i])  # y[i:] is still zero

    return jax.lax.fori_loop(0, n, body, jnp.zeros_like(b))


def solve_upper_t(L: Array, y: Array) -> Array:
    """``x`` with ``Lᵀ x = y`` for lower-triangular ``L`` (n, n) and ``y`` (n,) (back substitution)."""
    n = L.shape[-1]

    def body(k, x):
        i = n - 1 - k
        return x.at[i].set((y[i] - L[:, i] @ x) / L[i, i])  # x[:i + 1] is still zero

    return jax.lax.fori_loop(0, n, body, jnp.zeros_like(y))


def cho_solve(L: Array, b: Array) -> Array:
    """``x = A⁻¹ b`` from the Cholesky factor ``L`` of ``A`` (:func:`cholesky`); ``b`` (n,)."""
    return solve_upper_t(L, solve_lower(L, b))
