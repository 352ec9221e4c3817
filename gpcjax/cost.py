"""Running cost of the closed loop: tracking (``eq:jx``) plus collision (``eq:jc``).

It is a function of the robot's planar state ``s = (x, y, θ, ẋ, ẏ, θ̇)`` (``Robot.planar_state``), so one
cost serves every robot. The MPC's objective (``eq:opt``) sums this cost over its horizon; the switching rule
(``eq:cg``) evaluates the same function on the GPC's closed loop; the simulator records it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array


class CostParams(NamedTuple):
    """Weights of the running cost, and the cost itself (the :mod:`gpcjax.objective` protocol's methods).

    ``Q_x = diag(q_pos, q_pos, q_theta, q_vel, q_vel, q_omega)`` weighs the tracking error
    ``(x − x_r, y − y_r, wrap(θ − θ_r), ẋ − ẋ_r, ẏ − ẏ_r, θ̇ − θ̇_r)``; the collision term is
    ``q_c / (1 + exp(k (d − r_th)))`` with ``d`` the robot–obstacle distance.
    """

    q_pos: float = 10.0
    q_theta: float = 1.0
    q_vel: float = 1.0
    q_omega: float = 0.1
    q_c: float = 50.0
    k: float = 20.0
    r_th: float = 0.5

    name = "paper"  # its name in gpcjax.objective.COSTS
    residual_rows = (0, 1, 2, 3, 4, 5)  # the tracking error selects the planar state's rows (gpcjax.objective)

    def running(self, s: Array, ref_row: Array, obstacle_xy: Array) -> Array:
        """:func:`running_cost`."""
        return running_cost(self, s, ref_row, obstacle_xy)

    def collision(self, s: Array, obstacle_xy: Array) -> Array:
        """:func:`collision_cost`."""
        return collision_cost(self, s, obstacle_xy)

    def residual(self, s: Array, ref_row: Array) -> Array:
        """:func:`tracking_error`."""
        return tracking_error(s, ref_row)

    def weights(self) -> Array:
        """:func:`tracking_weights`."""
        return tracking_weights(self)

    def proximity(self, d: Array) -> tuple[Array, Array, Array]:
        """The collision term ``φ(d) = q_c σ(−k (d − r_th))`` and its first two derivatives in ``d``."""
        sig = jax.nn.sigmoid(-self.k * (d - self.r_th))
        d1 = -self.k * self.q_c * sig * (1 - sig)
        d2 = self.k**2 * self.q_c * sig * (1 - sig) * (1 - 2 * sig)
        return self.q_c * sig, d1, d2


def wrap_angle(a: Array) -> Array:
    """Angle wrapped to (−π, π]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def tracking_error(s: Array, ref_row: Array) -> Array:
    """Tracking error (6,) of the planar state ``s`` (6,) against one reference row (8,)."""
    return jnp.stack(
        [
            s[0] - ref_row[0],
            s[1] - ref_row[1],
            wrap_angle(s[2] - ref_row[2]),
            s[3] - ref_row[3],
            s[4] - ref_row[4],
            s[5] - ref_row[5],
        ]
    )


def tracking_weights(cp: CostParams) -> Array:
    """Diagonal of ``Q_x`` (6,), in the order of :func:`tracking_error`."""
    return jnp.array([cp.q_pos, cp.q_pos, cp.q_theta, cp.q_vel, cp.q_vel, cp.q_omega])


def tracking_cost(cp: CostParams, s: Array, ref_row: Array) -> Array:
    """``J_x = ‖x − x_r‖²_{Q_x}`` (``eq:jx``) of the planar state ``s`` (6,), scalar."""
    e = tracking_error(s, ref_row)
    return jnp.sum(tracking_weights(cp) * e**2)


def collision_cost(cp: CostParams, s: Array, obstacle_xy: Array) -> Array:
    """``J_c = Q_c / (1 + exp(k (d − r_th)))`` (``eq:jc``) for one obstacle, scalar; ``s[:2]`` the position."""
    d = jnp.sqrt(jnp.sum((s[:2] - obstacle_xy) ** 2) + 1e-12)
    return cp.q_c * jax.nn.sigmoid(-cp.k * (d - cp.r_th))


def running_cost(cp: CostParams, s: Array, ref_row: Array, obstacle_xy: Array) -> Array:
    """``C(x_t, x_{r,t}, e_t) = J_x + J_c`` (``eq:opt``, ``eq:cg``) of the planar state ``s`` (6,), scalar."""
    return tracking_cost(cp, s, ref_row) + collision_cost(cp, s, obstacle_xy)
