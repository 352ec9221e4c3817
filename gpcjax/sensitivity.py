"""Sensitivities of the MPC's decision: how the optimal torque moves with the OCP's parameters.

At a local minimiser ``z*(p)`` of the box-constrained OCP (:func:`gpcjax.mpc.ocp_cost`, ``z`` the
scaled torque sequence, ``p = (x₀, reference rows, obstacle, u_prev)``) whose active set does not
change near ``p``, the implicit-function theorem on the stationarity of the free variables,
``∇_F J(z*(p), p) = 0``, gives

    ∂z*_F/∂p = −(∇²_FF J)⁻¹ ∇²_Fp J,        ∂z*_A/∂p = 0,

with ``F`` the free variables and ``A`` those held at a bound by the gradient (strongly active).
This is one linear solve with the exact reduced Hessian per parameter (Krishnamoorthy, IEEE TAC
2022; Fiacco's theorem). It holds where the solution is a strict local minimum (the reduced
Hessian positive definite) and strict complementarity holds (every variable at a bound has a
nonzero gradient); :class:`Sensitivity` reports both, so that a caller can keep the instances where
the first-order prediction is valid.

:func:`feature_slope` carries the sensitivity into the GP's input space by the chain rule: the
slope ``G`` (2 × d) with ``G ∂f/∂p ≈ ∂τ*/∂p`` in the least-squares sense over chosen parameters,
and the share of the sensitivity the features cannot express. :func:`lift` moves a state along the
constraint manifold in the robot's frame, the coordinates in which state directions are compared.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax import dynamics
from gpcjax.features import FeatureSpec, features
from gpcjax.mpc import MPCParams, OCPData, ocp_cost
from gpcjax.objective import Cost
from gpcjax.robot import Robot

Array = jax.Array

__all__ = ["Sensitivity", "active_set", "solution_sensitivity", "decision_sensitivity", "feature_slope", "lift"]

ACTIVE_TOL = 1e-9  # a variable within this of a bound is at the bound
_PARAM_NDIM = {"x0": 1, "ref": 2, "obstacle": 1, "u_prev": 1}  # axes of each OCPData field, in field order
DIRECTIONS = ("longitudinal", "lateral", "heading", "speed", "yaw_rate")  # lift's directions: m, m, rad, m/s, rad/s


class Sensitivity(NamedTuple):
    """First-order sensitivity of one OCP solution.

    Attributes:
        dz: ``∂z*/∂p`` as an :class:`~gpcjax.mpc.OCPData` of Jacobians, each field of shape
            ``(N, 2, *field shape)`` (scaled torque ``u = τ/τ_max`` per step, per parameter).
        active: (N, 2) variables held at a bound (their derivative is zero).
        min_curvature: smallest eigenvalue of the reduced Hessian on the free variables
            (> 0: a strict local minimum, the theorem applies).
        min_multiplier: smallest ``|∂J/∂z|`` over the variables at a bound (``inf`` if none):
            near zero, a bound is weakly active and the active set may change under any
            perturbation (the derivative is one-sided there).
        stationarity: ``max |∂J/∂z_F|`` on the free variables at the given solution (0 at an
            exact optimum; the prediction's error grows with it).
    """

    dz: OCPData
    active: Array
    min_curvature: Array
    min_multiplier: Array
    stationarity: Array


def active_set(z: Array, g: Array, tol: float = ACTIVE_TOL) -> Array:
    """Variables at a bound that the gradient ``g`` pushes outward (the KKT multiplier's sign):
    ``z = 1`` with ``g < 0`` or ``z = −1`` with ``g > 0``, to within ``tol``."""
    return ((z >= 1.0 - tol) & (g < 0)) | ((z <= -1.0 + tol) & (g > 0))


def solution_sensitivity(mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, U: Array) -> Sensitivity:
    """``∂U*/∂p`` at a (converged) solution ``U`` (N, 2) of the OCP ``data``; see the module
    docstring. Single instance; ``jax.vmap`` it over a batch. The result is as accurate as ``U``
    is stationary: solve tightly first (e.g. :func:`gpcjax.mpc.solve` with ``solver="newton"``
    and a small ``tol``)."""
    shape = U.shape
    z = U.ravel()

    def cost(zz: Array, d: OCPData) -> Array:
        return ocp_cost(mp, robot, cp, d, zz.reshape(shape))

    grad_z = jax.grad(cost, argnums=0)
    g = grad_z(z, data)
    H = jax.hessian(cost, argnums=0)(z, data)
    cross = jax.jacfwd(grad_z, argnums=1)(z, data)  # OCPData, leaves (n, *field shape)
    active = active_set(z, g)
    free = ~active
    n = z.size
    # the reduced system on the free variables, padded to full size with a diagonal above the free
    # block's spectrum (‖H‖_F bounds it) on the active rows: the padded matrix's smallest
    # eigenvalue is the reduced Hessian's, and its solve leaves the active rows at zero
    pad = 1.0 + 2.0 * jnp.linalg.norm(H)
    Hf = jnp.where(free[:, None] & free[None, :], H, 0.0) + jnp.diag(jnp.where(free, 0.0, pad))
    chol = jnp.linalg.cholesky(Hf)

    def solve_leaf(c: Array) -> Array:
        rhs = jnp.where(free[:, None], -c.reshape(n, -1), 0.0)
        dz = jax.scipy.linalg.cho_solve((chol, True), rhs)
        return dz.reshape(*shape, *c.shape[1:])

    dz = jax.tree.map(solve_leaf, cross)
    min_curv = jnp.where(jnp.any(free), jnp.linalg.eigvalsh(Hf)[0], jnp.inf)
    at_bound = jnp.abs(z) >= 1.0 - ACTIVE_TOL
    return Sensitivity(
        dz=dz,
        active=active.reshape(shape),
        min_curvature=min_curv,
        min_multiplier=jnp.min(jnp.where(at_bound, jnp.abs(g), jnp.inf)),
        stationarity=jnp.max(jnp.where(free, jnp.abs(g), 0.0)),
    )


def decision_sensitivity(sens: Sensitivity, tau_max: float) -> OCPData:
    """``∂τ₀*/∂p``: the applied torque's (first row of the plan, in torque units) Jacobian, an
    :class:`~gpcjax.mpc.OCPData` with fields of shape ``(..., 2, *field shape)`` (any leading
    batch axes of ``sens`` kept)."""

    def first_row(a: Array, param_ndim: int) -> Array:
        return tau_max * jnp.take(a, 0, axis=a.ndim - 2 - param_ndim)

    return OCPData(*(first_row(getattr(sens.dz, f), n) for f, n in _PARAM_NDIM.items()))


def feature_slope(
    spec: FeatureSpec, data: OCPData, dtau: OCPData, wrt: tuple[str, ...] = ("x0", "obstacle")
) -> tuple[Array, Array]:
    """The decision's slope in the GP's input space, by the chain rule.

    With ``J_τ = ∂τ₀*/∂p`` (:func:`decision_sensitivity`) and ``J_f = ∂f/∂p`` (the features of
    ``data.x0``, ``data.ref``, ``data.obstacle``; the reference rows must cover
    ``spec.max_preview``), both over the fields ``wrt``, returns ``(G, residual)``: the
    minimum-norm least-squares ``G`` (2, d) of ``G J_f = J_τ`` and ``‖J_τ − G J_f‖_F / ‖J_τ‖_F``,
    the share of the decision's sensitivity that moves no feature (0: the features see every
    direction in which the decision moves)."""
    for name in wrt:
        if name not in ("x0", "ref", "obstacle"):
            raise ValueError(f"wrt: the features depend on x0, ref and obstacle, got {name!r}")
    if data.ref.shape[0] < spec.max_preview + 1:
        raise ValueError(f"data.ref has {data.ref.shape[0]} rows, the features' preview needs {spec.max_preview + 1}")
    jf = jax.jacfwd(lambda x, r, o: features(spec, x, r, o), argnums=(0, 1, 2))(data.x0, data.ref, data.obstacle)
    jf = dict(zip(("x0", "ref", "obstacle"), jf, strict=True))
    Jf = jnp.concatenate([jf[k].reshape(jf[k].shape[0], -1) for k in wrt], axis=1)  # (d, P)
    Jt = jnp.concatenate([getattr(dtau, k).reshape(2, -1) for k in wrt], axis=1)  # (2, P)
    G = jnp.linalg.lstsq(Jf.T, Jt.T)[0].T
    residual = jnp.linalg.norm(Jt - G @ Jf) / jnp.maximum(jnp.linalg.norm(Jt), 1e-300)
    return G, residual


def lift(robot: Robot, x: Array, s: Array) -> Array:
    """The state ``x`` moved along the constraint manifold by ``s`` (:data:`DIRECTIONS`: longitudinal and
    lateral offset in the robot's frame, heading, forward speed, yaw rate; wheel angles kept): the public
    state stays consistent (``q̇ = S(q) η``), which the MPC (wheel rates) and the GP (body velocities) read
    through different coordinates. The DDMR's (``robot.params`` a ``DDMRParams``)."""
    if robot.name != "ddmr":
        raise ValueError(
            f"sensitivity.lift: moves a DDMR state along its constraint manifold, got robot {robot.name!r}"
        )
    p = robot.params
    c, sn = jnp.cos(x[2]), jnp.sin(x[2])
    pose = jnp.stack([x[0] + c * s[0] - sn * s[1], x[1] + sn * s[0] + c * s[1], x[2] + s[2]])
    v, w = dynamics.body_rates(p, x[8:10])
    return dynamics.state_on_manifold(p, pose, v + s[3], w + s[4], wheels=x[3:5])
