"""Box-constrained solvers behind one signature, ``solve(f, z0, mp) -> (z, SolveInfo)`` on ``[−1, 1]ⁿ``.

``mp`` (a :class:`gpcjax.ocp.MPCParams`) gives the iteration cap ``iters``, the tolerance ``tol`` and the first-order
step ``lr``. :func:`projected_second_order` takes a curvature model ``(g, H)`` (the MPC's Gauss–Newton model or the
exact Hessian, :func:`newton`); ``pgd`` and ``lbfgsb`` are jaxopt's (no longer developed upstream, used only
here), ``adam`` optax's with a box projection. The MPC picks one by name (:data:`SOLVERS`, ``mpc.solver``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax import linalg

Array = jax.Array

SOLVERS = ("gauss_newton", "newton", "pgd", "lbfgsb", "adam")


class SolveInfo(NamedTuple):
    """Per-solve diagnostics (scalars): final cost, iterations used, converged flag."""

    cost: Array
    iters: Array
    converged: Array


def proj_grad_norm(z: Array, g: Array) -> Array:
    return jnp.max(jnp.abs(jnp.clip(z - g, -1.0, 1.0) - z))


def projected_second_order(
    f: Callable[[Array], Array],
    model: Callable[[Array], tuple[Array, Array]],
    z0: Array,
    mp,
    psd: bool = False,
) -> tuple[Array, SolveInfo]:
    """Two-metric projected Newton on the box [−1, 1]ⁿ with a curvature model ``model(z) -> (g, H)``.

    ``g`` must be the exact gradient; ``H`` any symmetric curvature, made positive definite by
    eigenvalue clipping on the free variables, or, with ``psd=True`` (``H`` known positive
    semi-definite, as Gauss–Newton's), by a small Levenberg–Marquardt shift and a Cholesky solve.
    Each iteration tries Newton steps along the projection arc and curvature-scaled
    projected-gradient steps (a parallel line search on the exact cost) and keeps the best. A
    ``while_loop`` of at most ``mp.iters`` iterations that stops once the projected gradient is
    below ``mp.tol`` or no candidate improves; under ``vmap`` the batch runs until its last lane
    stops (finished lanes are masked).
    """
    alphas = jnp.array([1.0, 0.5, 0.25, 0.1, 0.02])
    betas = jnp.array([1.0, 8.0])

    def cond(carry):
        return (carry[2] < mp.iters) & ~carry[3]

    def body(carry):
        z, fz, it, _ = carry
        g, H = model(z)
        pg = proj_grad_norm(z, g)
        eps = jnp.minimum(1e-3, pg)
        active = ((z <= -1.0 + eps) & (g > 0)) | ((z >= 1.0 - eps) & (g < 0))
        free = ~active
        Hf = jnp.where(free[:, None] & free[None, :], H, 0.0) + jnp.diag(jnp.where(free, 0.0, 1.0))
        gf = jnp.where(free, g, 0.0)
        if psd:
            lmax = jnp.maximum(jnp.max(jnp.abs(jnp.diag(Hf))), 1e-8)
            Hreg = Hf + (1e-8 + 1e-6 * lmax) * jnp.eye(z.size)
            d = -linalg.cho_solve(linalg.cholesky(Hreg), gf)  # plain XLA: no LAPACK call (see linalg)
        else:
            w, V = jnp.linalg.eigh(Hf)
            lmax = jnp.maximum(jnp.max(jnp.abs(w)), 1e-8)
            w = jnp.maximum(w, 1e-8 + 1e-6 * lmax)
            d = -(V @ ((V.T @ gf) / w))
        # active variables take a diagonally scaled projected-gradient step (onto their bound)
        d = jnp.where(free, d, -g / jnp.maximum(jnp.abs(jnp.diag(H)), 1e-8))
        dirs = jnp.concatenate([alphas[:, None] * d[None], -(betas[:, None] / lmax) * g[None]])
        cands = jnp.clip(z[None] + dirs, -1.0, 1.0)
        fc = jax.vmap(f)(cands)
        fc = jnp.where(jnp.isfinite(fc), fc, jnp.inf)
        best = jnp.argmin(fc)
        improve = (fc[best] < fz) & (pg >= mp.tol)
        z = jnp.where(improve, cands[best], z)
        fz = jnp.where(improve, fc[best], fz)
        return z, fz, it + improve.astype(it.dtype), ~improve

    init = (z0, f(z0), jnp.asarray(0), jnp.asarray(False))
    z, fz, it, _ = jax.lax.while_loop(cond, body, init)
    return z, SolveInfo(cost=fz, iters=it, converged=proj_grad_norm(z, jax.grad(f)(z)) < mp.tol)


def newton(f, z0, mp):
    """Projected Newton with the exact Hessian (forward-over-reverse)."""
    grad, hess = jax.grad(f), jax.hessian(f)
    return projected_second_order(f, lambda z: (grad(z), hess(z)), z0, mp)


def pgd(f, z0, mp):
    import jaxopt

    solver = jaxopt.ProjectedGradient(
        fun=f, projection=jaxopt.projection.projection_box, maxiter=mp.iters, tol=mp.tol, stepsize=0.0
    )
    res = solver.run(z0, hyperparams_proj=(-jnp.ones_like(z0), jnp.ones_like(z0)))
    z = res.params
    return z, SolveInfo(cost=f(z), iters=res.state.iter_num, converged=proj_grad_norm(z, jax.grad(f)(z)) < mp.tol)


def lbfgsb(f, z0, mp):
    import jaxopt

    solver = jaxopt.LBFGSB(fun=f, maxiter=mp.iters, tol=mp.tol)
    res = solver.run(z0, bounds=(-jnp.ones_like(z0), jnp.ones_like(z0)))
    z = res.params
    return z, SolveInfo(cost=f(z), iters=res.state.iter_num, converged=proj_grad_norm(z, jax.grad(f)(z)) < mp.tol)


def adam(f, z0, mp):
    import optax

    opt = optax.adam(mp.lr)
    vg = jax.value_and_grad(f)

    def body(carry, _):
        z, s, zb, fb = carry
        fz, g = vg(z)
        better = fz < fb
        zb, fb = jnp.where(better, z, zb), jnp.where(better, fz, fb)
        upd, s = opt.update(g, s, z)
        z = optax.projections.projection_box(optax.apply_updates(z, upd), -1.0, 1.0)
        return (z, s, zb, fb), None

    (z, _, zb, fb), _ = jax.lax.scan(body, (z0, opt.init(z0), z0, jnp.inf), None, length=mp.iters)
    fz = f(z)
    zb = jnp.where(fz < fb, z, zb)
    return zb, SolveInfo(
        cost=jnp.minimum(fz, fb), iters=jnp.asarray(mp.iters), converged=proj_grad_norm(zb, jax.grad(f)(zb)) < mp.tol
    )


SOLVER_FNS = {"newton": newton, "pgd": pgd, "lbfgsb": lbfgsb, "adam": adam}
