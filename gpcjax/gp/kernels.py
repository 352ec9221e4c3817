"""Stationary ARD kernels. Each evaluates ONE pair of points; :func:`gram` vmaps it twice.

With the scaled distance ``r² = Σ_i (x_i − x'_i)² / ℓ_i²`` (``Φ = diag(ℓ)``):

* ``rbf`` (the paper's ``eq:rbf``, with a signal variance σ_f²): ``σ_f² exp(−r²/2)``;
* ``matern32``: ``σ_f² (1 + √3 r) exp(−√3 r)``;
* ``matern52``: ``σ_f² (1 + √5 r + 5r²/3) exp(−√5 r)``;
* ``rq`` (rational quadratic): ``σ_f² (1 + r²/(2α))^(−α)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

KERNELS = ("rbf", "matern32", "matern52", "rq")


class KernelParams(NamedTuple):
    """Constrained (positive) kernel hyperparameters. lengthscale: (d,); variance, alpha: ()."""

    lengthscale: Array
    variance: Array
    alpha: Array


def _r2(p: KernelParams, x: Array, y: Array) -> Array:
    if x.shape[-1] != p.lengthscale.shape[-1]:
        raise ValueError(f"ARD length scales have dimension {p.lengthscale.shape[-1]}, inputs {x.shape[-1]}")
    return jnp.sum(((x - y) / p.lengthscale) ** 2)


def _safe_r(r2: Array) -> Array:
    # sqrt with a finite gradient at r = 0 (the Matérn kernels are differentiable there)
    safe = jnp.where(r2 > 1e-30, r2, 1.0)
    return jnp.where(r2 > 1e-30, jnp.sqrt(safe), 0.0)


# Each kernel is a profile of the scaled squared distance r²; ``pair(name)`` is the
# single-pair kernel k(p, x, x'), ``gram`` evaluates the same profile on a matrix of r².
# The Matérn shapes carry their derivative in r² in closed form, finite at r = 0 without a
# division by r: d/dr² [(1 + √3 r) e^(−√3 r)] = −(3/2) e^(−√3 r) and
# d/dr² [(1 + √5 r + 5r²/3) e^(−√5 r)] = −(5/6)(1 + √5 r) e^(−√5 r). Their gradients through a
# Gram matrix then cost one pass over it, which the ML-II fit's gradient spends most of its time in.


@jax.custom_jvp
def _matern32_value(variance: Array, r2: Array) -> Array:
    r = jnp.sqrt(3.0) * _safe_r(r2)
    return variance * (1.0 + r) * jnp.exp(-r)


@_matern32_value.defjvp
def _matern32_jvp(primals, tangents):
    (v, r2), (dv, dr2) = primals, tangents
    r = jnp.sqrt(3.0) * _safe_r(r2)
    e = jnp.exp(-r)
    return v * (1.0 + r) * e, dv * (1.0 + r) * e - 1.5 * v * e * dr2


@jax.custom_jvp
def _matern52_value(variance: Array, r2: Array) -> Array:
    r = jnp.sqrt(5.0) * _safe_r(r2)
    return variance * (1.0 + r + 5.0 * r2 / 3.0) * jnp.exp(-r)


@_matern52_value.defjvp
def _matern52_jvp(primals, tangents):
    (v, r2), (dv, dr2) = primals, tangents
    r = jnp.sqrt(5.0) * _safe_r(r2)
    e = jnp.exp(-r)
    return v * (1.0 + r + 5.0 * r2 / 3.0) * e, dv * (1.0 + r + 5.0 * r2 / 3.0) * e - (5.0 / 6.0) * v * (
        1.0 + r
    ) * e * dr2


def _rbf(p: KernelParams, r2: Array) -> Array:
    return p.variance * jnp.exp(-0.5 * r2)


def _matern32(p: KernelParams, r2: Array) -> Array:
    return _matern32_value(p.variance, r2)


def _matern52(p: KernelParams, r2: Array) -> Array:
    return _matern52_value(p.variance, r2)


def _rq(p: KernelParams, r2: Array) -> Array:
    return p.variance * (1.0 + r2 / (2.0 * p.alpha)) ** (-p.alpha)


_PROFILES: dict[str, Callable[[KernelParams, Array], Array]] = {
    "rbf": _rbf,
    "matern32": _matern32,
    "matern52": _matern52,
    "rq": _rq,
}


def _profile(name: str) -> Callable[[KernelParams, Array], Array]:
    if name not in _PROFILES:
        raise ValueError(f"gp.kernel: must be one of {list(KERNELS)}, got {name!r}")
    return _PROFILES[name]


def profile(name: str) -> Callable[[KernelParams, Array], Array]:
    """The profile ``κ(params, r²)`` of kernel ``name`` (the ARD-scaled squared distance r²), as
    :func:`gram` and the controller's kernel vector evaluate it."""
    return _profile(name)


def get(name: str) -> Callable[[KernelParams, Array, Array], Array]:
    """The single-pair kernel ``k(params, x, x')`` called ``name``; a ``ValueError`` lists the choices."""
    prof = _profile(name)
    return lambda p, x, y: prof(p, _r2(p, x, y))


def gram(name: str, p: KernelParams, X1: Array, X2: Array) -> Array:
    """Gram matrix (n1, n2) of kernel ``name`` between ``X1`` (n1, d) and ``X2`` (n2, d).

    The same profile as :func:`get`, on ``r² = |a|² + |b|² − 2 a·b`` with ``a = x/ℓ``: memory
    O(n1 n2) instead of the O(n1 n2 d) a doubly ``vmap``-ped pair kernel needs under autodiff
    (28,800 × 512 × 24 doubles would not fit). Tests check it equals the vmapped pair kernel.
    """
    prof = _profile(name)
    if X1.shape[-1] != p.lengthscale.shape[-1] or X2.shape[-1] != p.lengthscale.shape[-1]:
        raise ValueError(
            f"ARD length scales have dimension {p.lengthscale.shape[-1]}, inputs {X1.shape} and {X2.shape}"
        )
    A, B = X1 / p.lengthscale, X2 / p.lengthscale
    r2 = jnp.sum(A**2, 1)[:, None] + jnp.sum(B**2, 1)[None, :] - 2.0 * A @ B.T
    return prof(p, jnp.maximum(r2, 0.0))


def gram_pairwise(name: str, p: KernelParams, X1: Array, X2: Array) -> Array:
    """Reference Gram matrix: the pair kernel ``vmap``-ped twice (small inputs only)."""
    k = get(name)
    return jax.vmap(lambda a: jax.vmap(lambda b: k(p, a, b))(X2))(X1)


def diag(name: str, p: KernelParams, X: Array) -> Array:
    """``k(x, x)`` for each row of ``X`` (n,) — the prior variance (σ_f² for these kernels)."""
    k = get(name)
    return jax.vmap(lambda a: k(p, a, a))(X)
