"""Simple model-based policies: a feedback-linearising tracker (a baseline and a sim check).

The tracker controls the point ``p = (x, y) + l (cos θ, sin θ)`` a distance ``l`` ahead of the
axle. With ``J(θ) = [[cos θ, −l sin θ], [sin θ, l cos θ]]`` (invertible for ``l ≠ 0``)
``ṗ = J (v, ω)`` and ``p̈ = J (v̇, ω̇) + J̇ (v, ω)``. A PD law on ``p`` gives the desired
``p̈``, hence ``(v̇, ω̇)``, the wheel accelerations ``η̇`` and the torques
``T = M_r η̇ + h(η)`` of the reduced dynamics. It ignores the obstacle.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from gpcjax import dynamics
from gpcjax.sim import Observation, Policy


class TrackerParams(NamedTuple):
    robot: dynamics.DDMRParams = dynamics.DDMRParams()
    lookahead: float = 0.1
    kp: float = 4.0
    kd: float = 4.0


def _tracker_apply(params: TrackerParams, state, obs: Observation):
    p, l = params.robot, params.lookahead
    x, r = obs.x, obs.ref[0]
    th = x[2]
    c, s = jnp.cos(th), jnp.sin(th)
    v, om = dynamics.body_rates(p, x[8:10])
    J = jnp.array([[c, -l * s], [s, l * c]])
    Jdot = om * jnp.array([[-s, -l * c], [c, -l * s]])
    pt = x[:2] + l * jnp.array([c, s])
    ptd = J @ jnp.array([v, om])
    cr, sr = jnp.cos(r[2]), jnp.sin(r[2])
    p_ref = r[:2] + l * jnp.array([cr, sr])
    pd_ref = r[3:5] + l * r[5] * jnp.array([-sr, cr])
    pdd_ref = r[6:8] - l * r[5] ** 2 * jnp.array([cr, sr])
    pdd = pdd_ref + params.kd * (pd_ref - ptd) + params.kp * (p_ref - pt)
    vd, omd = jnp.linalg.solve(J, pdd - Jdot @ jnp.array([v, om]))
    eta_dd = dynamics.wheel_rates(p, vd, omd)
    tau = dynamics.reduced_mass_matrix(p) @ eta_dd + dynamics.reduced_bias(p, x[8:10])
    return tau, state, {}


def _no_state(params, obs: Observation) -> tuple:
    return ()


TRACKER = Policy(init=_no_state, apply=_tracker_apply)
"""The feedback-linearising tracker as a :class:`~gpcjax.sim.Policy` (params: :class:`TrackerParams`)."""
