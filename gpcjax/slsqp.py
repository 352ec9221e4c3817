"""The paper's solver as a reference: scipy SLSQP with exact JAX gradients on the MPC's problem
(:mod:`gpcjax.ocp`), from the policy's warm start, and one SLSQP decision stepped from Python for timing.
"""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax.mpc import MPCState, ocp_data, shift
from gpcjax.objective import Cost
from gpcjax.ocp import MPCParams, OCPData, ocp_cost
from gpcjax.robot import Robot
from gpcjax.sim import Observation

Array = jax.Array

SLSQP_FTOL = 1e-12  # the tight tolerance of the SLSQP reference (scipy's own default is 1e-6)


def solve_slsqp(
    mp: MPCParams,
    robot: Robot,
    cp: Cost,
    data: OCPData,
    U0: Array,
    ftol: float = SLSQP_FTOL,
    maxiter: int = 500,
) -> tuple[np.ndarray, float, dict]:
    """The paper's solver: scipy SLSQP with exact JAX gradients, from the same warm start.

    ``ftol`` is SLSQP's objective tolerance (scipy's default 1e-6; :data:`SLSQP_FTOL`, the
    reference's, is tight). Returns ``(U (N, nu), cost, scipy result as dict)``.
    """
    from scipy.optimize import minimize

    shape = np.shape(U0)
    f, g = _slsqp_fns(mp)
    res = minimize(
        lambda z: float(f(robot, cp, data, z)),
        np.clip(np.asarray(U0, float).ravel(), -1, 1),
        jac=lambda z: np.asarray(g(robot, cp, data, z)),
        bounds=[(-1.0, 1.0)] * int(np.prod(shape)),
        method="SLSQP",
        options={"ftol": ftol, "maxiter": maxiter},
    )
    return res.x.reshape(shape), float(res.fun), {"nit": int(res.nit), "success": bool(res.success)}


@cache
def _slsqp_fns(mp: MPCParams):
    def f(robot, cp, data, z):
        return ocp_cost(mp, robot, cp, data, z.reshape(mp.horizon, robot.nu))

    return jax.jit(f), jax.jit(jax.grad(f, argnums=3))


def slsqp_decide(
    mp: MPCParams,
    robot: Robot,
    cp: Cost,
    state: MPCState,
    obs: Observation,
    ftol: float = SLSQP_FTOL,
) -> tuple[np.ndarray, MPCState, dict]:
    """One decision of the paper's MPC (SLSQP, warm-started from the shifted last solution),
    stepped from Python as a per-environment controller: ``(u (nu,), new state, scipy info)``.
    Same OCP and state as :func:`mpc_policy`, for timing against it."""
    U, cost, res = solve_slsqp(mp, robot, cp, ocp_data(obs, state.u_prev), shift(state.U), ftol=ftol)
    U = jnp.asarray(U)
    return mp.tau_max * np.asarray(U[0]), MPCState(U=U, u_prev=U[0]), {"cost": cost, **res}
