"""A holonomic planar base: a second robot for the :mod:`gpcjax.robot` protocol (nx = 6, nu = 3).

State ``x = (x, y, θ, ẋ, ẏ, θ̇)`` (world frame), input ``u = (u_f, u_l, u_θ)``: normalised actuator commands
along the body's forward and lateral axes and about its vertical axis (an omni-wheel or mecanum base behind a
wheel-speed controller), each in ``[−tau_max, tau_max]``. With ``R(θ)`` the heading's rotation, linear drag
``c`` and gains ``g_a`` (m/s² per unit command) and ``g_α`` (rad/s² per unit command)::

    p̈ = g_a R(θ) (u_f, u_l) − c ṗ,        θ̈ = g_α u_θ − c θ̇,

integrated by the same RK4 as the DDMR. The defaults give about the DDMR's authority at ``tau_max = 0.2``
(2 m/s² forward). It has no unicycle hooks, so the safety filter is unavailable for it; its turn direction
for the multi-start MPC is a sidestep, ``(0, 1, 0)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax.dynamics import rk4

Array = jax.Array


class HolonomicParams(NamedTuple):
    """Gains and drag of the holonomic base (SI); ``conf/robot/holonomic.yaml`` mirrors the defaults."""

    accel_gain: float = 10.0  # m/s² per unit command (forward and lateral)
    yaw_gain: float = 20.0  # rad/s² per unit command
    drag: float = 0.5  # 1/s, linear drag on the three rates


def rhs(p: HolonomicParams, x: Array, u: Array) -> Array:
    """``ẋ`` (6,) of state ``x`` (6,) under command ``u`` (3,)."""
    c, s = jnp.cos(x[2]), jnp.sin(x[2])
    ax = p.accel_gain * (c * u[0] - s * u[1]) - p.drag * x[3]
    ay = p.accel_gain * (s * u[0] + c * u[1]) - p.drag * x[4]
    alpha = p.yaw_gain * u[2] - p.drag * x[5]
    return jnp.stack([x[3], x[4], x[5], ax, ay, alpha])


def step(p: HolonomicParams, x: Array, u: Array, dt: float) -> Array:
    """One RK4 step of :func:`rhs`."""
    return rk4(lambda xx, uu: rhs(p, xx, uu), x, u, dt)


def start_state(p: HolonomicParams, ref_row: Array) -> Array:
    """The reference row's pose and rates (its first six columns)."""
    return ref_row[:6]


def _tracker_apply(params: HolonomicParams, state, obs):
    """PD on the pose and rates with the reference's acceleration fed forward and the drag cancelled."""
    x, r = obs.x, obs.ref[0]
    e = r[:6] - x
    e = e.at[2].set(jnp.arctan2(jnp.sin(e[2]), jnp.cos(e[2])))
    acc = jnp.concatenate([r[6:8], jnp.zeros(1)]) + 4.0 * e[:3] + 4.0 * e[3:] + params.drag * x[3:]
    c, s = jnp.cos(x[2]), jnp.sin(x[2])
    u_f = (c * acc[0] + s * acc[1]) / params.accel_gain
    u_l = (c * acc[1] - s * acc[0]) / params.accel_gain
    return jnp.stack([u_f, u_l, acc[2] / params.yaw_gain]), state, {}


def tracker(p: HolonomicParams):
    """A PD tracker on the reference (it ignores the obstacle) and its parameters."""
    from gpcjax.sim import Policy

    return Policy(init=_no_state, apply=_tracker_apply), p


def _no_state(params, obs) -> tuple:
    return ()


def robot(p: HolonomicParams = HolonomicParams()):
    """The holonomic base as a :class:`gpcjax.robot.Robot`."""
    from gpcjax.robot import Robot

    return Robot(
        name="holonomic",
        params=p,
        nx=6,
        nu=3,
        planar=(0, 1, 2, 3, 4, 5),
        step_fn=step,
        start_fn=start_state,
        turn=(0.0, 1.0, 0.0),
        tracker=tracker,
        lateral=True,
    )
