"""Derivative observations: a GP told the slope of the function as well as its values.

A stationary ARD kernel is a profile of the scaled squared distance, ``k(x, x') = κ(r²)`` with
``r² = Σ_i (x_i − x'_i)² / ℓ_i²`` (:mod:`gpcjax.gp.kernels`). A directional derivative of the
process, ``∂_v f(x) = v·∇f(x)``, is Gaussian with it (Rasmussen & Williams 2006, §9.4; Solak et
al. 2003), with the covariances

    cov(f(x), ∂_v f(x'))        = κ'(r²) · 2 Σ_i (x'_i − x_i) v_i / ℓ_i²,
    cov(∂_u f(x), ∂_v f(x'))    = κ''(r²) a b + κ'(r²) c,
        a = 2 Σ_i (x_i − x'_i) u_i / ℓ_i²,  b = −a(v),  c = −2 Σ_i u_i v_i / ℓ_i²,

where ``κ'`` and ``κ''`` are the profile's derivatives in ``r²`` (:func:`profile_derivatives`,
closed forms: the Matérn profiles' automatic derivatives are not finite at ``r = 0``). Matérn-3/2 is
once mean-square differentiable: its ``κ''`` diverges as ``1/r`` at ``r → 0`` while ``a b`` vanishes
as ``r²``, so the product is taken as 0 there.

Observations here are a set of function values ``y`` at ``X`` (noise variance σ², the GP's own)
and a set of directional derivatives ``g`` at ``Xd`` along ``Vd`` with their own noise variances
``λ`` (one per observation). Three uses:

* :func:`joint_covariance`, :func:`exact_posterior`, :func:`exact_lml`: the exact GP on both kinds
  (O((n + n_d)³); the reference);
* :func:`sgpr_predictor`: Titsias' SGPR (the DTC posterior over function-value inducing inputs
  ``Z``) with both kinds, as the same :class:`~gpcjax.gp.model.Predictor` the controller evaluates
  (support ``Z``, weights ``w``, ``W``): a query still costs one kernel vector over ``Z``;
* :func:`sgpr_bound`: its collapsed lower bound on the exact log marginal likelihood.

Everything is one output and in the units the GP was fitted in (standardised inputs and output:
scale ``v`` by ``1 / x_std`` and ``g`` by ``x_std``-free ``1 / y_std`` before calling).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from gpcjax.gp import kernels
from gpcjax.gp import model as M

Array = jax.Array

__all__ = [
    "profile_derivatives",
    "cross_covariance",
    "derivative_covariance",
    "derivative_variance",
    "joint_covariance",
    "exact_lml",
    "exact_posterior",
    "sgpr_predictor",
    "sgpr_bound",
]

_TINY = 1e-30  # r² below this counts as r = 0


def _safe_sqrt(r2: Array) -> Array:
    ok = r2 > _TINY
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, r2, 1.0)), 0.0)


def profile_derivatives(name: str, p: kernels.KernelParams, r2: Array) -> tuple[Array, Array]:
    """``(κ'(r²), κ''(r²))``, the kernel profile's first and second derivatives in ``r²`` (closed
    forms; finite at ``r = 0`` except Matérn-3/2's ``κ''``, returned as 0 there — see the module
    docstring)."""
    v = p.variance
    if name == "rbf":
        k = v * jnp.exp(-0.5 * r2)
        return -0.5 * k, 0.25 * k
    if name == "matern52":
        r = math.sqrt(5.0) * _safe_sqrt(r2)
        e = jnp.exp(-r)
        return -(5.0 / 6.0) * v * (1.0 + r) * e, (25.0 / 12.0) * v * e
    if name == "matern32":
        s = _safe_sqrt(r2)
        e = jnp.exp(-math.sqrt(3.0) * s)
        d2 = jnp.where(s > 0, 3.0 * math.sqrt(3.0) / 4.0 * v * e / jnp.where(s > 0, s, 1.0), 0.0)
        return -1.5 * v * e, d2
    if name == "rq":
        base = 1.0 + r2 / (2.0 * p.alpha)
        return -0.5 * v * base ** (-p.alpha - 1.0), (p.alpha + 1.0) / (4.0 * p.alpha) * v * base ** (-p.alpha - 2.0)
    raise ValueError(f"gp.kernel: must be one of {list(kernels.KERNELS)}, got {name!r}")


def _r2(p: kernels.KernelParams, X1: Array, X2: Array) -> Array:
    A, B = X1 / p.lengthscale, X2 / p.lengthscale
    return jnp.maximum(jnp.sum(A**2, 1)[:, None] + jnp.sum(B**2, 1)[None, :] - 2.0 * A @ B.T, 0.0)


def _check(p: kernels.KernelParams, *arrays: Array) -> None:
    d = p.lengthscale.shape[-1]
    for a in arrays:
        if a.shape[-1] != d:
            raise ValueError(f"ARD length scales have dimension {d}, an input has shape {a.shape}")


def cross_covariance(name: str, p: kernels.KernelParams, X1: Array, Xd: Array, Vd: Array) -> Array:
    """``cov(f(X1_i), ∂_{Vd_j} f(Xd_j))`` (n1, n_d): values at ``X1`` against derivatives at ``Xd``
    along the rows of ``Vd`` (n_d, d)."""
    _check(p, X1, Xd, Vd)
    d1, _ = profile_derivatives(name, p, _r2(p, X1, Xd))
    W = Vd / p.lengthscale**2
    proj = jnp.sum(Xd * W, 1)[None, :] - X1 @ W.T  # Σ_i (x'_i − x_i) v_i / ℓ_i²
    return 2.0 * d1 * proj


def derivative_covariance(name: str, p: kernels.KernelParams, X1: Array, V1: Array, X2: Array, V2: Array) -> Array:
    """``cov(∂_{V1_i} f(X1_i), ∂_{V2_j} f(X2_j))`` (n1, n2)."""
    _check(p, X1, V1, X2, V2)
    d1, d2 = profile_derivatives(name, p, _r2(p, X1, X2))
    W1, W2 = V1 / p.lengthscale**2, V2 / p.lengthscale**2
    a = 2.0 * (jnp.sum(X1 * W1, 1)[:, None] - W1 @ X2.T)  # ∂r²/∂s along u = V1_i
    b = 2.0 * (jnp.sum(X2 * W2, 1)[None, :] - X1 @ W2.T)  # ∂r²/∂t along v = V2_j
    c = -2.0 * (W1 @ V2.T)
    return d2 * a * b + d1 * c


def derivative_variance(name: str, p: kernels.KernelParams, V: Array) -> Array:
    """Prior variance of ``∂_v f(x)`` for each row of ``V`` (n,): ``−2 κ'(0) Σ_i v_i² / ℓ_i²``."""
    d1, _ = profile_derivatives(name, p, jnp.zeros(()))
    return -2.0 * d1 * jnp.sum((V / p.lengthscale) ** 2, axis=1)


def joint_covariance(name: str, p: kernels.KernelParams, X: Array, Xd: Array, Vd: Array) -> Array:
    """Prior covariance (n + n_d, n + n_d) of ``[f(X); ∂_{Vd} f(Xd)]``."""
    Kff = kernels.gram(name, p, X, X)
    Kfd = cross_covariance(name, p, X, Xd, Vd)
    Kdd = derivative_covariance(name, p, Xd, Vd, Xd, Vd)
    return jnp.block([[Kff, Kfd], [Kfd.T, Kdd]])


def _noise(raw: M.RawParams, n: int, lam: Array) -> Array:
    _, s2 = M.constrain(raw)
    return jnp.concatenate([jnp.full(n, s2), jnp.asarray(lam, dtype=jnp.float64)])


def _lam(lam, n_d: int) -> Array:
    lam = jnp.broadcast_to(jnp.asarray(lam, dtype=jnp.float64), (n_d,))
    return lam


def exact_lml(name: str, raw: M.RawParams, X: Array, y: Array, Xd: Array, Vd: Array, g: Array, lam) -> Array:
    """Exact log marginal likelihood of values ``y`` at ``X`` and derivatives ``g`` at ``Xd`` along
    ``Vd`` with noise variances ``lam`` (scalar or (n_d,))."""
    kp, _ = M.constrain(raw)
    lam = _lam(lam, Xd.shape[0])
    K = joint_covariance(name, kp, X, Xd, Vd) + jnp.diag(_noise(raw, X.shape[0], lam))
    L = M.cholesky(K)
    t = jnp.concatenate([y, g])
    a = jax.scipy.linalg.solve_triangular(L, t, lower=True)
    return -0.5 * a @ a - jnp.sum(jnp.log(jnp.diag(L))) - 0.5 * t.size * math.log(2 * math.pi)


def exact_posterior(
    name: str, raw: M.RawParams, X: Array, y: Array, Xd: Array, Vd: Array, g: Array, lam, Xs: Array
) -> tuple[Array, Array]:
    """Posterior mean and latent variance of ``f`` at ``Xs`` (each (ns,)) given both kinds."""
    kp, _ = M.constrain(raw)
    lam = _lam(lam, Xd.shape[0])
    K = joint_covariance(name, kp, X, Xd, Vd) + jnp.diag(_noise(raw, X.shape[0], lam))
    L = M.cholesky(K)
    Ks = jnp.concatenate([kernels.gram(name, kp, X, Xs), cross_covariance(name, kp, Xs, Xd, Vd).T])
    t = jnp.concatenate([y, g])
    tri = jax.scipy.linalg.solve_triangular
    alpha = tri(L, tri(L, t, lower=True), lower=True, trans=1)
    V = tri(L, Ks, lower=True)
    return Ks.T @ alpha, kernels.diag(name, kp, Xs) - jnp.sum(V**2, axis=0)


def _sgpr_terms(name: str, raw: M.RawParams, Z: Array, X: Array, y: Array, Xd: Array, Vd: Array, g: Array, lam):
    """SGPR's m × m quantities with both kinds of observation, each column of ``K_uf`` divided by
    its noise's square root: ``A Aᵀ = L⁻¹ K_uf Λ⁻¹ K_fu L⁻ᵀ``, ``B = I + A Aᵀ = L_B L_Bᵀ``,
    ``c = L_B⁻¹ L⁻¹ K_uf Λ⁻¹ t``."""
    kp, s2 = M.constrain(raw)
    m = Z.shape[0]
    lam = _lam(lam, Xd.shape[0])
    L = M.cholesky(kernels.gram(name, kp, Z, Z) + 1e-8 * kp.variance * jnp.eye(m))
    Kf = kernels.gram(name, kp, Z, X) / jnp.sqrt(s2)
    Kd = cross_covariance(name, kp, Z, Xd, Vd) / jnp.sqrt(lam)[None, :]
    P = Kf @ Kf.T + Kd @ Kd.T
    b = Kf @ (y / jnp.sqrt(s2)) + Kd @ (g / jnp.sqrt(lam))
    tri = jax.scipy.linalg.solve_triangular
    AAt = tri(L, tri(L, P, lower=True).T, lower=True)
    AAt = 0.5 * (AAt + AAt.T)
    LB = M.cholesky(jnp.eye(m) + AAt)
    c = tri(LB, tri(L, b, lower=True), lower=True)
    return kp, s2, lam, L, AAt, LB, c


def sgpr_predictor(
    name: str, raw: M.RawParams, Z: Array, X: Array, y: Array, Xd: Array, Vd: Array, g: Array, lam
) -> M.Predictor:
    """The SGPR predictor over ``Z`` given values and derivatives: ``w = Σ⁻¹ K_uf Λ⁻¹ t``,
    ``W = K_uu⁻¹ − Σ⁻¹`` with ``Σ = K_uu + K_uf Λ⁻¹ K_fu`` (with no derivative, SGPR's own)."""
    _, _, _, L, _, LB, c = _sgpr_terms(name, raw, Z, X, y, Xd, Vd, g, lam)
    m = Z.shape[0]
    tri = jax.scipy.linalg.solve_triangular
    w = tri(L, tri(LB, c, lower=True, trans=1), lower=True, trans=1)
    Linv = tri(L, jnp.eye(m), lower=True)
    LBinv = tri(LB, jnp.eye(m), lower=True)
    W = Linv.T @ (jnp.eye(m) - LBinv.T @ LBinv) @ Linv
    return M.Predictor(support=Z, w=w, W=W, raw=raw)


def sgpr_bound(name: str, raw: M.RawParams, Z: Array, X: Array, y: Array, Xd: Array, Vd: Array, g: Array, lam) -> Array:
    """Titsias' collapsed bound with both kinds of observation (heteroscedastic noise ``Λ``):
    ``log N(t | 0, Q + Λ) − ½ Σ_i (K_ii − Q_ii) / λ_i`` ≤ :func:`exact_lml`."""
    kp, s2, lam, _, AAt, LB, c = _sgpr_terms(name, raw, Z, X, y, Xd, Vd, g, lam)
    n, n_d = X.shape[0], Xd.shape[0]
    quad = y @ y / s2 + jnp.sum(g**2 / lam)
    trace = jnp.sum(kernels.diag(name, kp, X)) / s2 + jnp.sum(derivative_variance(name, kp, Vd) / lam)
    return (
        -0.5 * (n + n_d) * math.log(2 * math.pi)
        - 0.5 * (n * jnp.log(s2) + jnp.sum(jnp.log(lam)))
        - jnp.sum(jnp.log(jnp.diag(LB)))
        - 0.5 * quad
        + 0.5 * (c @ c)
        - 0.5 * trace
        + 0.5 * jnp.trace(AAt)
    )
