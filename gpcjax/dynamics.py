"""Differential-drive mobile robot (DDMR) dynamics, pure JAX.

Generalised coordinates ``q = (x, y, θ, φ1, φ2)``: the axle midpoint, the heading and the
angles of wheel 1 (right) and wheel 2 (left) as the paper numbers them. The public state is
``x = concat(q, q̇)``, shape ``(10,)``; the input is ``tau = (τ1, τ2)``, shape ``(2,)``.

Two equivalent forms of the same model:

* the paper's manipulator form (``eq:manipulator_form``)::

      M(q) q̈ + B(q, q̇) − Cᵀ(q) λ = E T,
      λ = −(C M⁻¹ Cᵀ)⁻¹ (C M⁻¹ (E T − B) + Ċ q̇),

  with the input map ``E`` (5×2) that puts the two torques on φ1 and φ2. It is the
  reference (:func:`qdd_manipulator`).
* the reduced form on the constraint manifold ``q̇ = S(q) η`` with ``η = (φ̇1, φ̇2)``:
  ``Sᵀ M S η̇ = T − Sᵀ(M Ṡ η + B)``. For this model ``Sᵀ M S`` is a constant 2×2 matrix and
  the right-hand side is closed form (derivation in :func:`eta_dot`), so one step costs a
  handful of flops instead of a 5×5 solve and a 3×3 solve (:func:`qdd_reduced`).

The sign conventions are the paper's ``C(q)``: forward speed ``v = ρ/2 (φ̇2 − φ̇1)`` and yaw
rate ``θ̇ = −ρ/(2W) (φ̇1 + φ̇2)``. Opposite torques (τ1 = −τ2) therefore drive straight, equal
torques turn on the spot.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

STATE_DIM = 10
INPUT_DIM = 2


class DDMRParams(NamedTuple):
    """Physical constants of the DDMR (SI units). ``DDMRParams()`` gives the defaults.

    Defaults (also ``conf/robot/ddmr.yaml``): masses, ``d`` and ``W`` are those of the first
    author's public MPC code for this robot (chassis 3 kg, wheels 0.2 kg, d = 0.1 m,
    W = 0.15 m). The paper gives no inertias or wheel radius; we take a 0.30 m × 0.20 m
    uniform box chassis, ``I_B = m_B (0.3² + 0.2²)/12``, and 0.05 m-radius thin-disc wheels,
    ``I_w = m_w ρ²/2`` about the axle and ``I_m = m_w ρ²/4`` about a diameter.

    Attributes:
        m_B: chassis mass.
        m_w: mass of one wheel.
        I_B: chassis moment of inertia about the vertical axis through its centre of mass.
        I_w: wheel inertia about its axle (the paper's ``I_yy`` in the last two rows of M).
        I_m: wheel inertia about a diameter (enters ``I_T``).
        d: distance from the axle midpoint to the chassis centre of mass.
        W: half the distance between the wheels.
        rho: wheel radius.
    """

    m_B: float = 3.0
    m_w: float = 0.2
    I_B: float = 0.0325  # 3.0 (0.3² + 0.2²) / 12, written as conf/robot/ddmr.yaml writes it
    I_w: float = 0.00025  # 0.2 · 0.05² / 2
    I_m: float = 0.000125  # 0.2 · 0.05² / 4
    d: float = 0.1
    W: float = 0.15
    rho: float = 0.05

    @property
    def m_T(self) -> float:
        """Total mass ``m_B + 2 m_w``."""
        return self.m_B + 2.0 * self.m_w

    @property
    def I_T(self) -> float:
        """Total yaw inertia ``I_B + m_B d² + 2 m_w W² + 2 I_m`` about the axle midpoint."""
        return self.I_B + self.m_B * self.d**2 + 2.0 * self.m_w * self.W**2 + 2.0 * self.I_m


# --------------------------------------------------------------------------- manipulator form


def mass_matrix(p: DDMRParams, q: Array) -> Array:
    """``M(q)``, shape (5, 5), as printed after ``eq:manipulator_form``."""
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    mbd = p.m_B * p.d
    z = jnp.zeros_like(s)
    m_T = z + p.m_T
    return jnp.array(
        [
            [m_T, z, -mbd * s, z, z],
            [z, m_T, mbd * c, z, z],
            [-mbd * s, mbd * c, z + p.I_T, z, z],
            [z, z, z, z + p.I_w, z],
            [z, z, z, z, z + p.I_w],
        ]
    )


def coriolis_vector(p: DDMRParams, q: Array, qd: Array) -> Array:
    """``B(q, q̇) = −m_B d θ̇² (cos θ, sin θ, 0, 0, 0)``, shape (5,)."""
    th, thd = q[2], qd[2]
    z = jnp.zeros_like(th)
    return -p.m_B * p.d * thd**2 * jnp.array([jnp.cos(th), jnp.sin(th), z, z, z])


def constraint_matrix(p: DDMRParams, q: Array) -> Array:
    """``C(q)``, shape (3, 5): rolling without slipping, no lateral slip; ``C(q) q̇ = 0``."""
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    z = jnp.zeros_like(s)
    h = z + p.rho / 2.0
    hw = z + p.rho / (2.0 * p.W)
    return jnp.array(
        [
            [c, s, z, h, -h],
            [-s, c, z, z, z],
            [z, z, z + 1.0, hw, hw],
        ]
    )


def input_matrix() -> Array:
    """``E``, shape (5, 2): the wheel torques act on φ1 and φ2."""
    return jnp.zeros((5, 2)).at[3, 0].set(1.0).at[4, 1].set(1.0)


def constraint_matrix_dot_qd(q: Array, qd: Array) -> Array:
    """``Ċ(q) q̇``, shape (3,); ``Ċ = ∂C/∂θ · θ̇``."""
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    thd = qd[2]
    return thd * jnp.array([-s * qd[0] + c * qd[1], -c * qd[0] - s * qd[1], 0.0 * thd])


def constraint_forces(p: DDMRParams, q: Array, qd: Array, tau: Array) -> Array:
    """``λ = −(C M⁻¹ Cᵀ)⁻¹ (C M⁻¹ (E T − B) + Ċ q̇)``, shape (3,)."""
    M = mass_matrix(p, q)
    C = constraint_matrix(p, q)
    rhs = input_matrix() @ tau - coriolis_vector(p, q, qd)
    Minv_Ct = jnp.linalg.solve(M, C.T)
    Minv_rhs = jnp.linalg.solve(M, rhs)
    return -jnp.linalg.solve(C @ Minv_Ct, C @ Minv_rhs + constraint_matrix_dot_qd(q, qd))


def qdd_manipulator(p: DDMRParams, q: Array, qd: Array, tau: Array) -> Array:
    """``q̈ = M⁻¹ (E T − B + Cᵀ λ)``, shape (5,): the paper's form, the reference."""
    M = mass_matrix(p, q)
    C = constraint_matrix(p, q)
    lam = constraint_forces(p, q, qd, tau)
    return jnp.linalg.solve(M, input_matrix() @ tau - coriolis_vector(p, q, qd) + C.T @ lam)


# --------------------------------------------------------------------------- reduced form


def _a_b(p: DDMRParams) -> tuple[float, float]:
    return p.rho / 2.0, p.rho / (2.0 * p.W)


def velocity_map(p: DDMRParams, q: Array) -> Array:
    """``S(q)``, shape (5, 2): ``q̇ = S(q) η`` spans the null space of ``C(q)``."""
    a, b = _a_b(p)
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    z = jnp.zeros_like(s)
    return jnp.array(
        [
            [-a * c, a * c],
            [-a * s, a * s],
            [z - b, z - b],
            [z + 1.0, z],
            [z, z + 1.0],
        ]
    )


def reduced_mass_matrix(p: DDMRParams) -> Array:
    """``M_r = Sᵀ M S``, shape (2, 2); independent of q for this model.

    ``M_r = [[m_T a² + I_T b² + I_w, I_T b² − m_T a²], [I_T b² − m_T a², m_T a² + I_T b² + I_w]]``
    with ``a = ρ/2``, ``b = ρ/(2W)``.
    """
    a, b = _a_b(p)
    diag = p.m_T * a**2 + p.I_T * b**2 + p.I_w
    off = p.I_T * b**2 - p.m_T * a**2
    return jnp.array([[diag, off], [off, diag]])


def body_rates(p: DDMRParams, eta: Array) -> tuple[Array, Array]:
    """Forward speed ``v = a (η2 − η1)`` and yaw rate ``ω = −b (η1 + η2)``."""
    a, b = _a_b(p)
    return a * (eta[1] - eta[0]), -b * (eta[0] + eta[1])


def wheel_rates(p: DDMRParams, v: Array, omega: Array) -> Array:
    """Inverse of :func:`body_rates`: ``η`` (2,) from forward speed and yaw rate."""
    a, b = _a_b(p)
    return jnp.array([-v / (2 * a) - omega / (2 * b), v / (2 * a) - omega / (2 * b)])


def reduced_bias(p: DDMRParams, eta: Array) -> Array:
    """``h(η) = Sᵀ (M Ṡ η + B) = m_B d ω (a ω − b v, −a ω − b v)``, shape (2,).

    ``v, ω`` from :func:`body_rates`; ``Ṡ η = ω v (−sin θ, cos θ, 0, 0, 0)``, so θ drops out.
    """
    a, b = _a_b(p)
    v, om = body_rates(p, eta)
    return p.m_B * p.d * om * jnp.array([a * om - b * v, -a * om - b * v])


def eta_dot(p: DDMRParams, eta: Array, tau: Array) -> Array:
    """Wheel accelerations ``η̇ = M_r⁻¹ (T − h(η))``, shape (2,)."""
    h = reduced_bias(p, eta)
    Mr = reduced_mass_matrix(p)
    # closed-form inverse of the symmetric 2x2 M_r
    det = Mr[0, 0] * Mr[1, 1] - Mr[0, 1] ** 2
    r = tau - h
    return jnp.array([Mr[1, 1] * r[0] - Mr[0, 1] * r[1], Mr[0, 0] * r[1] - Mr[0, 1] * r[0]]) / det


def qdd_reduced(p: DDMRParams, q: Array, qd: Array, tau: Array) -> Array:
    """``q̈ = S η̇ + Ṡ η`` on the constraint manifold, shape (5,); equals :func:`qdd_manipulator`
    wherever ``C(q) q̇ = 0``."""
    eta = qd[3:5]
    ed = eta_dot(p, eta, tau)
    v, om = body_rates(p, eta)
    s, c = jnp.sin(q[2]), jnp.cos(q[2])
    a, b = _a_b(p)
    vd = a * (ed[1] - ed[0])
    omd = -b * (ed[0] + ed[1])
    return jnp.array([vd * c - v * om * s, vd * s + v * om * c, omd, ed[0], ed[1]])


# --------------------------------------------------------------------------- integration

Dynamics = Callable[[Array, Array], Array]


def rk4(f: Dynamics, x: Array, u: Array, dt: float) -> Array:
    """One classical Runge–Kutta step of ``ẋ = f(x, u)`` with ``u`` held over the step."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler(f: Dynamics, x: Array, u: Array, dt: float) -> Array:
    """One explicit Euler step (first order; for convergence-order tests and comparisons)."""
    return x + dt * f(x, u)


INTEGRATORS = {"rk4": rk4, "euler": euler}


def _reduced_rhs(p: DDMRParams) -> Dynamics:
    """ODE on the 7-dim reduced state ``z = (q, η)``: ``q̇ = S(q) η``, ``η̇`` from :func:`eta_dot`."""

    def f(z: Array, tau: Array) -> Array:
        q, eta = z[:5], z[5:]
        return jnp.concatenate([velocity_map(p, q) @ eta, eta_dot(p, eta, tau)])

    return f


def _manipulator_rhs(p: DDMRParams) -> Dynamics:
    def f(x: Array, tau: Array) -> Array:
        q, qd = x[:5], x[5:]
        return jnp.concatenate([qd, qdd_manipulator(p, q, qd, tau)])

    return f


def state_from_reduced(p: DDMRParams, z: Array) -> Array:
    """Public state ``(q, S(q) η)`` (10,) from the reduced state ``(q, η)`` (7,)."""
    q, eta = z[:5], z[5:]
    return jnp.concatenate([q, velocity_map(p, q) @ eta])


def step(
    p: DDMRParams,
    x: Array,
    tau: Array,
    dt: float,
    form: str = "reduced",
    integrator: str = "rk4",
) -> Array:
    """Advance the public state ``x`` (10,) by ``dt`` under constant torques ``tau`` (2,).

    ``form="reduced"`` (default) integrates ``(q, η)`` and rebuilds ``q̇ = S(q) η``, so the
    constraint ``C(q) q̇ = 0`` holds to round-off whatever the step size (the input's
    ``q̇`` is projected through its wheel rates ``η = q̇[3:5]``). ``form="manipulator"``
    integrates the paper's 10-dim ODE directly; its constraint drifts at the integrator's order.
    """
    integ = INTEGRATORS[integrator]
    if form == "reduced":
        z = jnp.concatenate([x[:5], x[8:10]])
        return state_from_reduced(p, integ(_reduced_rhs(p), z, tau, dt))
    if form == "manipulator":
        return integ(_manipulator_rhs(p), x, tau, dt)
    raise ValueError(f"form must be 'reduced' or 'manipulator', got {form!r}")


def rollout(p: DDMRParams, x0: Array, taus: Array, dt: float, form: str = "reduced", integrator: str = "rk4") -> Array:
    """Open-loop rollout: ``taus`` (T, 2) → states (T+1, 10), ``lax.scan`` over time."""

    def body(x, tau):
        xn = step(p, x, tau, dt, form, integrator)
        return xn, xn

    _, xs = jax.lax.scan(body, x0, taus)
    return jnp.concatenate([x0[None], xs], axis=0)


def kinetic_energy(p: DDMRParams, x: Array) -> Array:
    """``½ q̇ᵀ M(q) q̇`` (scalar)."""
    q, qd = x[:5], x[5:]
    return 0.5 * qd @ mass_matrix(p, q) @ qd


def state_on_manifold(p: DDMRParams, pose: Array, v: Array, omega: Array, wheels: Array | None = None) -> Array:
    """Public state (10,) at pose ``(x, y, θ)`` moving with forward speed ``v`` and yaw rate ``ω``."""
    wheels = jnp.zeros(2) if wheels is None else wheels
    q = jnp.concatenate([pose, wheels])
    eta = wheel_rates(p, v, omega)
    return jnp.concatenate([q, velocity_map(p, q) @ eta])


# --------------------------------------------------------------------------- the robot protocol

PLANAR = (0, 1, 2, 5, 6, 7)
"""Rows of the public state holding ``(x, y, θ, ẋ, ẏ, θ̇)``."""


def start_state(p: DDMRParams, ref_row: Array) -> Array:
    """State (10,) on a reference row (8,), moving with it (its forward speed and yaw rate)."""
    return state_on_manifold(p, ref_row[:3], jnp.hypot(ref_row[3], ref_row[4]), ref_row[5])


def unicycle_rates(p: DDMRParams, x: Array) -> tuple[Array, Array]:
    """Forward speed and yaw rate of state ``x`` (10,)."""
    return body_rates(p, x[8:10])


def unicycle_accel(p: DDMRParams, x: Array, tau: Array) -> tuple[Array, Array]:
    """``(v̇, ω̇)`` of state ``x`` (10,) under torques ``tau`` (2,): affine in ``tau``."""
    return body_rates(p, eta_dot(p, x[8:10], tau))


def tracker(p: DDMRParams):
    """The feedback-linearising tracker (:mod:`gpcjax.policies`) and its parameters for this robot."""
    from gpcjax.policies import TRACKER, TrackerParams

    return TRACKER, TrackerParams(robot=p)


def robot(p: DDMRParams = DDMRParams()):
    """This model as a :class:`gpcjax.robot.Robot`: state (10,), torques (2,); equal torques on both wheels turn
    it on the spot (the multi-start's turn direction)."""
    from gpcjax.robot import Robot

    return Robot(
        name="ddmr",
        params=p,
        nx=STATE_DIM,
        nu=INPUT_DIM,
        planar=PLANAR,
        step_fn=step,
        start_fn=start_state,
        turn=(1.0, 1.0),
        unicycle_rates=unicycle_rates,
        unicycle_accel=unicycle_accel,
        tracker=tracker,
    )
