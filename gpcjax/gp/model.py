"""Zero-mean GP regression, exact and sparse (SGPR), one output at a time; float64.

Hyperparameters live in unconstrained space (:class:`RawParams`, softplus). For ``o`` outputs
the pytrees carry a leading axis ``o`` and everything is ``vmap``-ped over it: an independent
GP per torque with its own hyperparameters.

* Exact: ``log p(y) = −½ yᵀ(K + σ²I)⁻¹y − ½ log|K + σ²I| − n/2 log 2π`` (Cholesky with
  adaptive jitter).
* Sparse (Titsias 2009, collapsed bound) with inducing inputs ``Z`` (m, d)::

      F = log N(y | 0, Q_nn + σ²I) − tr(K_nn − Q_nn) / (2σ²),   Q_nn = K_nm K_mm⁻¹ K_mn,

  computed in O(n m²) from ``K_mn K_nm`` (see :func:`_sgpr_terms`; ``K_mm = L Lᵀ``,
  ``A = L⁻¹K_mn/σ``, ``B = I + A Aᵀ = L_B L_Bᵀ``).

Both posteriors are reduced to one predictor (:class:`Predictor`) with
``mean(x) = k(x)ᵀ w`` and ``var(x) = k(x, x) − k(x)ᵀ W k(x)`` over a set of support points
(the training inputs for the exact GP, ``Z`` for SGPR), so a single query costs one kernel
vector, a dot product and a quadratic form.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax.gp import kernels

Array = jax.Array

NOISE_FLOOR = 1e-6
JITTERS = (0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2)


class RawParams(NamedTuple):
    """Unconstrained hyperparameters of one output (softplus → positive)."""

    lengthscale: Array  # (d,)
    variance: Array  # ()
    noise: Array  # ()
    alpha: Array  # () rational-quadratic shape; unused by the other kernels


def softplus_inv(x: Array) -> Array:
    return x + jnp.log(-jnp.expm1(-x))


def constrain(raw: RawParams) -> tuple[kernels.KernelParams, Array]:
    """(kernel parameters, noise variance σ²) from unconstrained values."""
    sp = jax.nn.softplus
    kp = kernels.KernelParams(lengthscale=sp(raw.lengthscale), variance=sp(raw.variance), alpha=sp(raw.alpha))
    return kp, sp(raw.noise) + NOISE_FLOOR


def unconstrain(lengthscale, variance, noise, alpha=1.0) -> RawParams:
    """Unconstrained values for given positive hyperparameters (inverse of :func:`constrain`)."""
    f = lambda v: softplus_inv(jnp.asarray(v, dtype=jnp.float64))  # noqa: E731
    return RawParams(f(lengthscale), f(variance), f(jnp.asarray(noise) - NOISE_FLOOR), f(alpha))


def cholesky(K: Array) -> Array:
    """Cholesky factor of ``K`` with adaptive jitter: the first of :data:`JITTERS` (× mean
    diagonal) that gives a finite factor. The search runs on ``stop_gradient(K)`` (a
    ``while_loop`` is not reverse-differentiable); the chosen jitter is then applied in one
    differentiable factorisation."""
    Kc = jax.lax.stop_gradient(K)
    scale = jnp.mean(jnp.diag(Kc))
    eye = jnp.eye(K.shape[0])
    jit = jnp.asarray(JITTERS)

    def cond(i):
        L = jnp.linalg.cholesky(Kc + jit[i] * scale * eye)
        return (i < len(JITTERS) - 1) & ~jnp.all(jnp.isfinite(L))

    i = jax.lax.while_loop(cond, lambda i: i + 1, jnp.asarray(0))
    return jnp.linalg.cholesky(K + jax.lax.stop_gradient(jit[i] * scale) * eye)


def _tri(L, B, lower=True, trans=False):
    return jax.scipy.linalg.solve_triangular(L, B, lower=lower, trans=1 if trans else 0)


# --------------------------------------------------------------------------- exact


def exact_lml(kernel: str, raw: RawParams, X: Array, y: Array) -> Array:
    """Exact log marginal likelihood of one output, ``y`` (n,)."""
    kp, noise = constrain(raw)
    n = X.shape[0]
    L = cholesky(kernels.gram(kernel, kp, X, X) + noise * jnp.eye(n))
    a = _tri(L, y)
    return -0.5 * a @ a - jnp.sum(jnp.log(jnp.diag(L))) - 0.5 * n * math.log(2 * math.pi)


def exact_posterior(kernel: str, raw: RawParams, X: Array, y: Array, Xs: Array) -> tuple[Array, Array]:
    """Posterior mean and latent variance at ``Xs`` (each (ns,)) — the Cholesky reference."""
    kp, noise = constrain(raw)
    L = cholesky(kernels.gram(kernel, kp, X, X) + noise * jnp.eye(X.shape[0]))
    Ks = kernels.gram(kernel, kp, X, Xs)
    alpha = _tri(L, _tri(L, y), trans=True)
    V = _tri(L, Ks)
    return Ks.T @ alpha, kernels.diag(kernel, kp, Xs) - jnp.sum(V**2, axis=0)


# --------------------------------------------------------------------------- sparse (SGPR)


@jax.custom_vjp
def _gram_product(K: Array) -> Array:
    """``K Kᵀ``; its reverse-mode derivative is one product, ``(P̄ + P̄ᵀ) K``, where autodiff forms two
    (``P̄ K`` and ``P̄ᵀ K``): the gradient of the SGPR bound spends most of its time in this product
    over the n training columns."""
    return K @ K.T


def _gram_product_fwd(K: Array) -> tuple[Array, Array]:
    return K @ K.T, K


def _gram_product_bwd(K: Array, dP: Array) -> tuple[Array]:
    return ((dP + dP.T) @ K,)


_gram_product.defvjp(_gram_product_fwd, _gram_product_bwd)


def _sgpr_terms(kernel: str, raw: RawParams, Z: Array, X: Array, y: Array):
    """The m × m quantities of SGPR without any n-column triangular solve:
    ``P = K_mn K_nm / σ²`` and ``b = K_mn y / σ²`` are two matrix products (fast), then
    ``A Aᵀ = L⁻¹ P L⁻ᵀ``, ``B = I + A Aᵀ = L_B L_Bᵀ`` and ``c = L_B⁻¹ L⁻¹ b``."""
    kp, s2 = constrain(raw)
    m = Z.shape[0]
    L = cholesky(kernels.gram(kernel, kp, Z, Z) + 1e-8 * kp.variance * jnp.eye(m))
    Kmn = kernels.gram(kernel, kp, Z, X)
    Linv_P = _tri(L, _gram_product(Kmn))
    AAt = _tri(L, Linv_P.T) / s2
    AAt = 0.5 * (AAt + AAt.T)
    LB = cholesky(jnp.eye(m) + AAt)
    c = _tri(LB, _tri(L, Kmn @ y)) / s2
    return kp, s2, L, AAt, LB, c


def sgpr_elbo(kernel: str, raw: RawParams, Z: Array, X: Array, y: Array) -> Array:
    """Titsias' collapsed lower bound on the log marginal likelihood of one output."""
    kp, s2, L, AAt, LB, c = _sgpr_terms(kernel, raw, Z, X, y)
    n = X.shape[0]
    trace_knn = jnp.sum(kernels.diag(kernel, kp, X))
    return (
        -0.5 * n * math.log(2 * math.pi)
        - jnp.sum(jnp.log(jnp.diag(LB)))
        - 0.5 * n * jnp.log(s2)
        - 0.5 * (y @ y) / s2
        + 0.5 * (c @ c)
        - 0.5 * trace_knn / s2
        + 0.5 * jnp.trace(AAt)
    )


# --------------------------------------------------------------------------- predictor


class Predictor(NamedTuple):
    """``mean = k(x)ᵀ w``, ``var = k(x,x) − k(x)ᵀ W k(x)`` over ``support`` (one output).

    support: (s, d); w: (s,); W: (s, s); raw: the hyperparameters.
    """

    support: Array
    w: Array
    W: Array
    raw: RawParams


def exact_predictor(kernel: str, raw: RawParams, X: Array, y: Array) -> Predictor:
    kp, noise = constrain(raw)
    n = X.shape[0]
    L = cholesky(kernels.gram(kernel, kp, X, X) + noise * jnp.eye(n))
    Linv = _tri(L, jnp.eye(n))
    W = Linv.T @ Linv
    return Predictor(support=X, w=W @ y, W=W, raw=raw)


def sgpr_predictor(kernel: str, raw: RawParams, Z: Array, X: Array, y: Array) -> Predictor:
    """SGPR's predictor over ``Z``."""
    kp, _, L, AAt, LB, c = _sgpr_terms(kernel, raw, Z, X, y)
    m = Z.shape[0]
    w = _tri(L, _tri(LB, c, trans=True), trans=True)
    Linv = _tri(L, jnp.eye(m))
    LBinv = _tri(LB, jnp.eye(m))
    W = Linv.T @ (jnp.eye(m) - LBinv.T @ LBinv) @ Linv
    return Predictor(support=Z, w=w, W=W, raw=raw)


def predict_one(kernel: str, pred: Predictor, x: Array) -> tuple[Array, Array, Array]:
    """(mean, latent variance, variance with noise) at one point ``x`` (d,), one output."""
    kp, noise = constrain(pred.raw)
    k = get_kvec(kernel, kp, pred.support, x)
    var = jnp.maximum(kernels.get(kernel)(kp, x, x) - k @ pred.W @ k, 0.0)
    return k @ pred.w, var, var + noise


def get_kvec(kernel: str, kp: kernels.KernelParams, S: Array, x: Array) -> Array:
    f = kernels.get(kernel)
    return jax.vmap(lambda s: f(kp, s, x))(S)
