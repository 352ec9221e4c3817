"""A control-barrier-function safety filter for any torque policy (beyond the paper).

The paper's GPC imitates the MPC and has no notion of the obstacle beyond what its features
carry; where the imitation is wrong it drives into it. This module keeps a policy's torques
where they are and changes them only where a *barrier* says the robot is about to come too
close, by the smallest change that satisfies it — the safety-filter construction of Ames et al.
(2019), with the high-order barrier of Xiao & Belta (2019) because torques reach the position
only through its second derivative.

Barrier (one obstacle, the obstacle at constant velocity as in the MPC's prediction model
``eq:pred``). With the axle midpoint ``p``, the heading ``e = (cos θ, sin θ)``, ``n = (−sin θ,
cos θ)`` and a point ``l`` ahead of the axle, ``p_l = p + l e`` (the look-ahead point: its
acceleration depends on both wheel torques, where the axle midpoint's does not — it cannot move
sideways), the obstacle at ``o`` with velocity ``v_o``::

    h   = ‖p_l − o‖² − R²                       (≥ 0: the look-ahead point outside radius R)
    ψ1  = ḣ + γ h
    ψ2  = ψ̇1 + γ ψ1 = ḧ + 2γ ḣ + γ² h ≥ 0         (the constraint, affine in the torques)

with ``ṗ_l = v e + l ω n`` and ``p̈_l = v̇ e + v ω n + l ω̇ n − l ω² e`` (``v, ω`` the forward
speed and yaw rate, ``v̇, ω̇`` affine in the inputs: the robot's ``unicycle_rates`` and ``unicycle_accel``
hooks, the DDMR's from its reduced dynamics). Keeping ``ψ1, ψ2 ≥ 0`` keeps ``h ≥ 0`` in continuous time; the
robot's axle midpoint then stays ``R − l`` or more from the obstacle's centre.

The filter (:func:`project`) solves ``min ‖τ − τ_g‖² s.t. a·τ ≥ b, |τ_i| ≤ τ_max`` exactly in
closed form (two dimensions: the optimum lies on the line ``a·τ = b`` whenever ``τ_g`` is
infeasible). Where no torque within the bound satisfies the barrier it applies the one that
comes closest (``τ_max · sign(a)``, the largest ``a·τ``). Caveats, honestly: the torque is held
over a control period (sampled data), the obstacle need not move at constant velocity, and the
bound may make the barrier unattainable, so the filter is a strong guard, not a proof.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax.constants import BARRIER_OFFSET
from gpcjax.robot import Robot, require_unicycle
from gpcjax.sim import Policy

Array = jax.Array


class BarrierParams(NamedTuple):
    """``gpc.barrier_*`` settings (SI units). The defaults were chosen on validation environments:
    of γ ∈ {2, 4, 8} × R ∈ {0.4, 0.5}, the setting with the fewest collisions, then the lowest median
    cost ratio, of the pipeline's GPC through the filter on the *select* environments of seeds 0–2 and
    both splits; on an independent *judge* set it collided 0 times where the GPC alone collided 6,
    at the same median of medians (``studies/barrier/barrier.md``).

    Attributes:
        radius: ``R``, the barrier's radius about the obstacle's centre for the look-ahead point.
            The axle midpoint is kept at least ``R − l`` from the obstacle: with the defaults 0.3 m,
            the collision radius itself (no margin: a robot that must never graze the obstacle wants
            ``R = 0.5``, which kept a tracker that ignores the obstacle clear of it in all 90
            environments where ``R = 0.4`` grazed it in 10).
        offset: ``l``, the look-ahead point's distance ahead of the axle midpoint (0.1 m: the
            chassis' centre-of-mass offset ``d``).
        gamma: ``γ`` (1/s) of both class-K terms: how fast the barrier may be approached
            (``h`` decays no faster than ``exp(−γ t)``; larger: the filter acts later).
    """

    radius: float = 0.4
    offset: float = BARRIER_OFFSET
    gamma: float = 8.0


def heading_frame(theta: Array) -> tuple[Array, Array]:
    """The heading ``e = (cos θ, sin θ)`` and its normal ``n = (−sin θ, cos θ)``, (2,) each."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c, s]), jnp.stack([-s, c])


def look_ahead_point(bp: BarrierParams, robot: Robot, x: Array) -> tuple[Array, Array]:
    """Position and velocity (2,), (2,) of the point ``l`` ahead of the axle midpoint, state ``x`` (nx,)."""
    e, n = heading_frame(x[robot.planar[2]])
    v, om = robot.unicycle_rates(robot.params, x)
    return x[:2] + bp.offset * e, v * e + bp.offset * om * n


def barrier(bp: BarrierParams, robot: Robot, x: Array, obstacle: Array) -> Array:
    """``h = ‖p_l − o‖² − R²``, scalar; ``obstacle`` (4,) position and velocity."""
    p_l, _ = look_ahead_point(bp, robot, x)
    r = p_l - obstacle[:2]
    return r @ r - bp.radius**2


def constraint(bp: BarrierParams, robot: Robot, x: Array, obstacle: Array) -> tuple[Array, Array]:
    """The barrier condition ``ψ2(τ) ≥ 0`` as ``a·τ ≥ b``: returns ``a`` (2,) and ``b`` ().

    ``ψ2(τ) = a·τ − b`` exactly (the robot's ``unicycle_accel`` is affine in the inputs); ``x`` (nx,) the
    state, ``obstacle`` (4,) its position and velocity (held constant: ``eq:pred``).
    """
    e, n = heading_frame(x[robot.planar[2]])
    v, om = robot.unicycle_rates(robot.params, x)
    p_l, pd_l = look_ahead_point(bp, robot, x)
    r = p_l - obstacle[:2]
    w = pd_l - obstacle[2:4]
    h = r @ r - bp.radius**2
    hd = 2.0 * r @ w

    def accel(tau: Array) -> Array:  # (v̇, ω̇), affine in τ
        return jnp.stack(robot.unicycle_accel(robot.params, x, tau))

    zero = jnp.zeros(2, dtype=x.dtype)
    drift = accel(zero)
    G = jax.jacfwd(accel)(zero)  # (2, 2), constant: accel is affine
    # ψ2 = 2 r·(v̇ e + l ω̇ n) + 2 w·w + 2 r·(v ω n − l ω² e) + 2γ ḣ + γ² h
    g = 2.0 * jnp.stack([r @ e, bp.offset * (r @ n)])
    c0 = 2.0 * w @ w + 2.0 * r @ (v * om * n - bp.offset * om**2 * e) + 2.0 * bp.gamma * hd + bp.gamma**2 * h
    return G.T @ g, -(g @ drift + c0)


def project(u: Array, a: Array, b: Array, tau_max: float) -> Array:
    """``argmin ‖τ − u‖² s.t. a·τ ≥ b, |τ_i| ≤ τ_max`` (2,), closed form.

    ``u`` is clipped to the box first. Where the box holds no ``τ`` with ``a·τ ≥ b``, returns
    ``τ_max · sign(a)`` (the largest ``a·τ`` in the box); where ``a = 0`` and ``u`` violates, ``u``.
    """
    u = jnp.clip(u, -tau_max, tau_max)
    viol = b - a @ u
    aa = a @ a
    safe_aa = jnp.where(aa > 0, aa, 1.0)
    up = u + jnp.maximum(viol, 0.0) / safe_aa * a  # the projection onto the line a·τ = b
    t = jnp.stack([-a[1], a[0]]) / jnp.sqrt(safe_aa)  # the line's direction
    nz = jnp.abs(t) > 1e-300
    safe_t = jnp.where(nz, t, 1.0)
    s1, s2 = (-tau_max - up) / safe_t, (tau_max - up) / safe_t
    inside = jnp.abs(up) <= tau_max
    lo = jnp.where(nz, jnp.minimum(s1, s2), jnp.where(inside, -jnp.inf, jnp.inf))
    hi = jnp.where(nz, jnp.maximum(s1, s2), jnp.where(inside, jnp.inf, -jnp.inf))
    s_lo, s_hi = lo.max(), hi.min()
    on_line = up + jnp.clip(0.0, s_lo, s_hi) * t
    best_effort = tau_max * jnp.sign(a)
    fixed = jnp.where(s_lo <= s_hi, on_line, best_effort)
    return jnp.where((viol > 0) & (aa > 0), fixed, u)


def filter_torque(
    bp: BarrierParams, robot: Robot, x: Array, obstacle: Array, tau: Array, tau_max: float
) -> tuple[Array, Array]:
    """The filtered torque (2,) and whether the filter changed it (bool ())."""
    a, b = constraint(bp, robot, x, obstacle)
    out = project(tau, a, b, tau_max)
    return out, a @ jnp.clip(tau, -tau_max, tau_max) < b


def torque_filter(bp: BarrierParams, robot: Robot, tau_max: float):
    """:func:`filter_torque` as ``f(x, obstacle, tau) -> tau``, the ``safety`` argument of
    :func:`gpcjax.controller.compile_decide` (a deployed GPC with its filter, one compiled call)."""
    require_unicycle(robot, "the safety filter")
    return lambda x, obstacle, tau: filter_torque(bp, robot, x, obstacle, tau, tau_max)[0]


def filtered_policy(policy: Policy, robot: Robot, bp: BarrierParams, tau_max: float) -> Policy:
    """``policy`` with its torques passed through :func:`filter_torque`; info gains
    ``barrier_active`` (bool: the filter changed the torque this step)."""
    require_unicycle(robot, "the safety filter")

    def apply(params, state, obs):
        tau, state, info = policy.apply(params, state, obs)
        tau_f, active = filter_torque(bp, robot, obs.x, obs.obstacle, tau, tau_max)
        return tau_f, state, dict(info, barrier_active=active)

    return Policy(init=policy.init, apply=apply)
