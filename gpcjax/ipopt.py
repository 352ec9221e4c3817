"""The MPC's optimal control problem written independently in CasADi and solved by IPOPT.

The reference the project's MPC is measured against (``benchmarks/expert.py``): the same OCP
as :func:`gpcjax.mpc.ocp_cost`, but built from the paper's equations, not from the JAX code —

* the dynamics in the paper's manipulator form with the constraint forces
  (``eq:manipulator_form``): ``q̈ = M⁻¹ (E T − B + Cᵀ λ)``,
  ``λ = −(C M⁻¹ Cᵀ)⁻¹ (C M⁻¹ (E T − B) + Ċ q̇)``, integrated by one classical RK4 step per
  control period on the full 10-dimensional state (the JAX model integrates the reduced form on
  the constraint manifold; the two agree to the integrator's error, see ``tests/test_ipopt.py``);
* the running cost ``J_x + J_c`` (``eq:jx``, ``eq:jc``) against the reference rows ``t+1 … t+N``
  and the obstacle predicted at constant velocity (``eq:pred``), plus the input penalties
  ``r_u ‖u‖²``, ``r_du ‖Δu‖²`` of :class:`gpcjax.mpc.MPCParams`;
* the scaled torques ``u = τ / τ_max ∈ [−1, 1]²`` as inputs, as the JAX MPC; the cost as a
  function of them alone (single shooting, :func:`ocp_function`, for the tests), and the problem
  IPOPT solves in multiple shooting (:class:`IpoptMPC`).

IPOPT (interior point, exact Hessian by CasADi's AD, MUMPS) solves it from the caller's warm
start. CasADi is an optional dependency (``pip install 'gpcjax[reference]'``).
"""

from __future__ import annotations

from functools import cache
from typing import NamedTuple

import casadi as ca
import numpy as np

from gpcjax.cost import CostParams
from gpcjax.dynamics import DDMRParams
from gpcjax.mpc import MPCParams, MPCState, OCPData, shift
from gpcjax.prediction import obstacle_at
from gpcjax.robot import Robot
from gpcjax.sim import Observation

__all__ = ["accelerations", "rk4_step", "step_function", "ocp_function", "IpoptMPC", "ipopt_decide"]


def accelerations(robot: DDMRParams, x: ca.SX, tau: ca.SX) -> ca.SX:
    """``q̈`` (5,) of the manipulator form with the constraint forces λ eliminated."""
    m_B, d, rho, W = robot.m_B, robot.d, robot.rho, robot.W
    m_T = m_B + 2 * robot.m_w
    I_T = robot.I_B + m_B * d**2 + 2 * robot.m_w * W**2 + 2 * robot.I_m
    th, qd = x[2], x[5:10]
    s, c = ca.sin(th), ca.cos(th)
    M = ca.SX.zeros(5, 5)
    M[0, 0] = M[1, 1] = m_T
    M[0, 2] = M[2, 0] = -m_B * d * s
    M[1, 2] = M[2, 1] = m_B * d * c
    M[2, 2] = I_T
    M[3, 3] = M[4, 4] = robot.I_w
    B = -m_B * d * qd[2] ** 2 * ca.vertcat(c, s, 0, 0, 0)
    C = ca.SX.zeros(3, 5)
    C[0, 0], C[0, 1], C[0, 3], C[0, 4] = c, s, rho / 2, -rho / 2
    C[1, 0], C[1, 1] = -s, c
    C[2, 2], C[2, 3], C[2, 4] = 1, rho / (2 * W), rho / (2 * W)
    Cdot_qd = qd[2] * ca.vertcat(-s * qd[0] + c * qd[1], -c * qd[0] - s * qd[1], 0)  # (∂C/∂θ θ̇) q̇
    ET = ca.vertcat(0, 0, 0, tau[0], tau[1])
    Minv_Ct = ca.solve(M, C.T)
    Minv_rhs = ca.solve(M, ET - B)
    lam = -ca.solve(C @ Minv_Ct, C @ Minv_rhs + Cdot_qd)
    return ca.solve(M, ET - B + C.T @ lam)


def rk4_step(robot: DDMRParams, x: ca.SX, tau: ca.SX, dt: float) -> ca.SX:
    """One RK4 step of ``ẋ = (q̇, q̈)`` with the torques held over ``dt``."""

    def f(z):
        return ca.vertcat(z[5:10], accelerations(robot, z, tau))

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _wrap(a: ca.SX) -> ca.SX:
    return ca.atan2(ca.sin(a), ca.cos(a))


def _stage_cost(mp: MPCParams, cp: CostParams, k: int, x, u, u_last, ref, ob):
    """Running cost (``eq:jx`` + ``eq:jc``) at predicted state ``x`` = x_{k+1} plus the input terms of ``u_k``."""
    if not isinstance(cp, CostParams):
        raise ValueError(f"ipopt: the CasADi objective is the paper's cost (CostParams), got {type(cp).__name__}")
    q = [cp.q_pos, cp.q_pos, cp.q_theta, cp.q_vel, cp.q_vel, cp.q_omega]
    r = ref[8 * (k + 1) : 8 * (k + 2)]
    e = [x[0] - r[0], x[1] - r[1], _wrap(x[2] - r[2]), x[5] - r[3], x[6] - r[4], x[7] - r[5]]
    J = sum(qi * ei**2 for qi, ei in zip(q, e))
    pred = obstacle_at(ob, (k + 1) * mp.dt + mp.delta)
    dist = ca.sqrt((x[0] - pred[0]) ** 2 + (x[1] - pred[1]) ** 2 + 1e-12)
    J += cp.q_c / (1 + ca.exp(cp.k * (dist - cp.r_th)))
    return J + mp.r_u * ca.sumsqr(u) + mp.r_du * ca.sumsqr(u - u_last)


def _symbols(N: int):
    return ca.SX.sym("x0", 10), ca.SX.sym("ref", 8 * (N + 1)), ca.SX.sym("obstacle", 4), ca.SX.sym("u_prev", 2)


@cache
def step_function(mp: MPCParams, robot: Robot) -> ca.Function:
    """``F(x, u) = x⁺``: one RK4 step under the scaled input ``u`` (torques ``τ_max u``); the DDMR's model."""
    if robot.name != "ddmr":
        raise ValueError(f"ipopt: the CasADi model is the DDMR's; robot {robot.name!r} has none")
    x, u = ca.SX.sym("x", 10), ca.SX.sym("u", 2)
    return ca.Function("F", [x, u], [rk4_step(robot.params, x, mp.tau_max * u, mp.dt)])


@cache
def ocp_function(mp: MPCParams, robot: Robot, cp: CostParams) -> ca.Function:
    """Single shooting: ``J(U, x0, ref, obstacle, u_prev)``; ``U`` (2N,) row-major (u_1, u_2 of
    step 0, …), ``ref`` ((N+1)·8,) row-major rows t … t+N, ``obstacle`` (4,) at t, ``u_prev`` (2,)."""
    N, F = mp.horizon, step_function(mp, robot)
    U = ca.SX.sym("U", 2 * N)
    x0, ref, ob, u_prev = _symbols(N)
    x, J, u_last = x0, 0, u_prev
    for k in range(N):
        u = U[2 * k : 2 * k + 2]
        x = F(x, u)
        J += _stage_cost(mp, cp, k, x, u, u_last, ref, ob)
        u_last = u
    return ca.Function("ocp_cost", [U, x0, ref, ob, u_prev], [J])


def _params(data: OCPData, horizon: int) -> np.ndarray:
    ref = np.asarray(data.ref, float)[: horizon + 1].ravel()
    return np.concatenate([np.asarray(data.x0, float), ref, np.asarray(data.obstacle, float), np.asarray(data.u_prev)])


class IpoptResult(NamedTuple):
    """``U`` (N, 2), final cost, IPOPT's iteration count and whether it reported success."""

    U: np.ndarray
    cost: float
    iters: int
    success: bool


class IpoptMPC:
    """The OCP as one IPOPT problem with the instance as parameters, built once and re-solved.

    Multiple shooting, as an NMPC practitioner writes it for IPOPT: the decision vector holds the
    inputs and the predicted states, ``x_{k+1} = F(x_k, u_k)`` are equality constraints (the same
    optimum as single shooting, with a block-sparse Hessian of the Lagrangian instead of a dense
    one through the chained rollout). The states are initialised by rolling the warm start out.
    ``tol`` is IPOPT's (scaled NLP) tolerance; ``max_iter`` its iteration cap.
    """

    def __init__(self, mp: MPCParams, robot: Robot, cp: CostParams, tol: float = 1e-8, max_iter: int = 200) -> None:
        self.mp = mp
        N = mp.horizon
        self._F = step_function(mp, robot)
        U, X = ca.SX.sym("U", 2 * N), ca.SX.sym("X", 10 * N)
        x0, ref, ob, u_prev = _symbols(N)
        J, g, x, u_last = 0, [], x0, u_prev
        for k in range(N):
            u, xn = U[2 * k : 2 * k + 2], X[10 * k : 10 * k + 10]
            g.append(xn - self._F(x, u))
            J += _stage_cost(mp, cp, k, xn, u, u_last, ref, ob)
            x, u_last = xn, u
        opts = {
            "ipopt.tol": tol,
            "ipopt.max_iter": max_iter,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
        }
        nlp = {"x": ca.vertcat(U, X), "p": ca.vertcat(x0, ref, ob, u_prev), "f": J, "g": ca.vertcat(*g)}
        self._solver = ca.nlpsol("mpc", "ipopt", nlp, opts)
        self._lbx = np.concatenate([-np.ones(2 * N), -np.inf * np.ones(10 * N)])
        self._ubx = -self._lbx

    def solve(self, data: OCPData, U0) -> IpoptResult:
        """Solve one instance from the warm start ``U0`` (N, 2) (clipped to the box)."""
        N = self.mp.horizon
        z0 = np.clip(np.asarray(U0, float), -1.0, 1.0)
        xs, x = [], np.asarray(data.x0, float)
        for k in range(N):
            x = np.asarray(self._F(x, z0[k])).ravel()
            xs.append(x)
        sol = self._solver(
            x0=np.concatenate([z0.ravel(), *xs]), p=_params(data, N), lbx=self._lbx, ubx=self._ubx, lbg=0.0, ubg=0.0
        )
        st = self._solver.stats()
        U = np.clip(np.asarray(sol["x"]).ravel()[: 2 * N], -1.0, 1.0).reshape(N, 2)
        return IpoptResult(U, float(sol["f"]), int(st["iter_count"]), bool(st["success"]))


def ipopt_decide(solver: IpoptMPC, state: MPCState, obs: Observation) -> tuple[np.ndarray, MPCState, dict]:
    """One decision of the IPOPT MPC warm-started from the shifted last solution, as
    :func:`gpcjax.slsqp.slsqp_decide`: ``(tau (2,), new state, info)``."""
    data = OCPData(x0=obs.x, ref=obs.ref, obstacle=obs.obstacle, u_prev=state.u_prev)
    res = solver.solve(data, shift(state.U))
    U = np.asarray(res.U)
    info = {"cost": res.cost, "nit": res.iters, "success": res.success}
    return solver.mp.tau_max * U[0], MPCState(U=U, u_prev=U[0]), info
