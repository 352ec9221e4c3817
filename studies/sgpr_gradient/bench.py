"""An analytic reverse-mode gradient of the SGPR bound against JAX's automatic one: agreement and speed.

    python studies/sgpr_gradient/bench.py

The collapsed bound's dependence on ``K_mm``, ``K_mn`` and σ² has a closed-form adjoint (with ``Σ = K_mm +
K_mn K_nm / σ²`` and ``a = Σ⁻¹ K_mn y / σ²``: ``∂F/∂Σ = −½ Σ⁻¹ − ½ a aᵀ``, ``∂F/∂K_mn = 2 (∂F/∂P) K_mn + a yᵀ / σ²``,
...), here a ``jax.custom_vjp`` whose kernel part stays automatic. Times one ``value_and_grad`` call and a
jitted 20-step Adam scan (``gpcjax.gp.fit._optimise``, as the pipeline runs ML-II) at the default's size:
n = 6,000 (the ML-II subset), d = 45, m = 512, Matérn-5/2 and RBF.
"""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np

import gpcjax  # noqa: F401  (float64)
from gpcjax.gp import fit as gpfit
from gpcjax.gp import kernels
from gpcjax.gp import model as M


def _factors(K, Kmn, y, s2):
    m = K.shape[0]
    L = M.cholesky(K)
    P = Kmn @ Kmn.T
    AAt = M._tri(L, M._tri(L, P).T) / s2
    AAt = 0.5 * (AAt + AAt.T)
    LB = M.cholesky(jnp.eye(m) + AAt)
    b = Kmn @ y
    c = M._tri(LB, M._tri(L, b)) / s2
    return L, P, AAt, LB, b, c


@jax.custom_vjp
def collapsed(K, Kmn, y, s2):
    """``−Σ log diag L_B + ½ cᵀc + ½ tr(A Aᵀ)``: the part of the bound through ``K_mm``, ``K_mn``."""
    _, _, AAt, LB, _, c = _factors(K, Kmn, y, s2)
    return -jnp.sum(jnp.log(jnp.diag(LB))) + 0.5 * c @ c + 0.5 * jnp.trace(AAt)


def _fwd(K, Kmn, y, s2):
    L, P, AAt, LB, b, c = _factors(K, Kmn, y, s2)
    return -jnp.sum(jnp.log(jnp.diag(LB))) + 0.5 * c @ c + 0.5 * jnp.trace(AAt), (L, LB, P, Kmn, y, b, c, s2)


def _bwd(res, g):
    L, LB, P, Kmn, y, b, c, s2 = res
    eye = jnp.eye(L.shape[0])
    Linv = M._tri(L, eye)
    Kinv = Linv.T @ Linv
    R = M._tri(LB, Linv)
    Sinv = R.T @ R  # Σ⁻¹ = L⁻ᵀ B⁻¹ L⁻¹
    a = M._tri(L, M._tri(LB, c, trans=True), trans=True)  # Σ⁻¹ b / σ²
    dS = -0.5 * Sinv - 0.5 * jnp.outer(a, a)
    dK = dS + 0.5 * Kinv - 0.5 * (Kinv @ P @ Kinv) / s2
    dP = dS / s2 + 0.5 * Kinv / s2
    dKmn = 2.0 * dP @ Kmn + jnp.outer(a / s2, y)
    ds2 = jnp.sum(dS * (-P / s2**2)) - (b @ a) / s2**2 - 0.5 * jnp.sum(Kinv * P) / s2**2
    return g * 0.5 * (dK + dK.T), g * dKmn, g * (Kmn.T @ a / s2), g * ds2


collapsed.defvjp(_fwd, _bwd)


def bound(kernel, raw, Z, X, y):
    """The same bound as :func:`gpcjax.gp.model.sgpr_elbo`, its K-part through :func:`collapsed`."""
    kp, s2 = M.constrain(raw)
    n, m = X.shape[0], Z.shape[0]
    K = kernels.gram(kernel, kp, Z, Z) + 1e-8 * kp.variance * jnp.eye(m)
    Kmn = kernels.gram(kernel, kp, Z, X)
    tr = jnp.sum(kernels.diag(kernel, kp, X))
    return (
        -0.5 * n * math.log(2 * math.pi)
        - 0.5 * n * jnp.log(s2)
        - 0.5 * (y @ y) / s2
        + collapsed(K, Kmn, y, s2)
        - 0.5 * tr / s2
    )


def timed(f, *a, reps=5) -> float:
    jax.block_until_ready(f(*a))
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f(*a))
    return (time.perf_counter() - t0) / reps


def main() -> None:
    rng = np.random.default_rng(0)
    n, d, m = 6000, 45, 512
    X = jnp.asarray(rng.normal(size=(n, d)))
    y = jnp.asarray(np.sin(X[:, 0]) + 0.1 * rng.normal(size=n))
    raw = jax.tree.map(lambda a: a[0], gpfit.init_raw(d, 1))
    Z = X[:m] + 0.01
    for kern in ("matern52", "rbf"):
        auto = jax.jit(jax.value_and_grad(lambda p: M.sgpr_elbo(kern, p[0], p[1], X, y)))
        anal = jax.jit(jax.value_and_grad(lambda p: bound(kern, p[0], p[1], X, y)))
        (v0, g0), (v1, g1) = auto((raw, Z)), anal((raw, Z))
        err = max(
            float(jnp.max(jnp.abs(a - b)) / jnp.maximum(jnp.max(jnp.abs(a)), 1e-300))
            for a, b in zip(jax.tree.leaves(g0), jax.tree.leaves(g1))
        )
        print(f"{kern}: bound {float(v0):.6f} vs {float(v1):.6f}; largest relative gradient difference {err:.1e}")
        t_auto, t_anal = timed(auto, (raw, Z)), timed(anal, (raw, Z))
        print(f"  value_and_grad: automatic {t_auto * 1e3:.0f} ms, analytic {t_anal * 1e3:.0f} ms")
    cfg = gpfit.FitConfig(kind="sgpr", kernel="matern52", n_inducing=m, steps=20, learn_inducing=True)
    orig = M.sgpr_elbo
    for name in ("automatic", "analytic", "automatic", "analytic"):
        M.sgpr_elbo = orig if name == "automatic" else bound
        gpfit._optimise(cfg, (raw, Z), X, y, 20, False)  # compile
        t0 = time.perf_counter()
        _, hist = gpfit._optimise(cfg, (raw, Z), X, y, 20, False)
        print(f"20 Adam steps in the pipeline's scan, {name}: {time.perf_counter() - t0:.1f} s (final {hist[-1]:.13f})")
    M.sgpr_elbo = orig


if __name__ == "__main__":
    main()
