"""Nonlinear MPC: the warm-started policy over the optimal control problem (:mod:`gpcjax.ocp`), solved by
:mod:`gpcjax.solvers`.

Solvers (``MPCParams.solver``), all of one signature ``solve(f, z0, mp) -> (z, SolveInfo)``:

* ``"gauss_newton"`` (default, chosen by measurement, see ``benchmarks/mpc.py``): projected
  Newton (Bertsekas' two-metric projection) with the generalised Gauss–Newton curvature of the
  tracking and collision terms (:func:`gauss_newton_model`, positive semi-definite, solved by the
  plain-XLA Cholesky of ``gpcjax.linalg``), a parallel line search along the projection arc, in
  a ``while_loop`` of at most ``iters`` iterations;
* ``"newton"``: the same with the exact Hessian, made positive definite by eigenvalue clipping;
* ``"pgd"``: ``jaxopt.ProjectedGradient`` on the box;
* ``"lbfgsb"``: ``jaxopt.LBFGSB``;
* ``"adam"``: optax Adam with ``optax.projections.projection_box`` in a fixed-length scan.

``jaxopt`` is no longer developed upstream; it is used only in :mod:`gpcjax.solvers`, behind this interface.

Warm starts (:func:`solve_multistart`): the paper's solver starts from the shifted last solution and
keeps the side of the obstacle that start is on. By default the plan turned right and left is solved
too, where the obstacle is in reach of the plan (``MPCParams.encounter_dist``), and the cheapest
solution kept; under ``vmap`` only the environments that need the extra solves pay for them.

The SLSQP reference (the paper's solver) is :mod:`gpcjax.slsqp`.
"""

from __future__ import annotations

from functools import cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from gpcjax.objective import Cost, least_squares
from gpcjax.ocp import (
    MPCParams,
    OCPData,
    check_data,
    gauss_newton_model,
    ocp_cost,
    plan_clearance,
    predict_obstacle,
    predict_states,
    replace_from_text,
    validate,
)
from gpcjax.robot import Robot
from gpcjax.sim import Observation, Policy
from gpcjax.solvers import SOLVER_FNS, SOLVERS, SolveInfo, projected_second_order

Array = jax.Array

__all__ = [
    "MPCParams",
    "OCPData",
    "SolveInfo",
    "MPCState",
    "ocp_cost",
    "gauss_newton_model",
    "predict_states",
    "predict_obstacle",
    "plan_clearance",
    "check_data",
    "replace_from_text",
    "solve",
    "solve_batch",
    "solve_multistart",
    "mpc_policy",
    "ocp_data",
    "validate",
    "SOLVERS",
]


class MPCState(NamedTuple):
    """Policy state: the last solution U (N, nu) in scaled units, and the last applied u (nu,)."""

    U: Array
    u_prev: Array


@partial(jax.jit, static_argnums=0)  # jitted for the same reason as _step: one trace per solver configuration
def solve(mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, U0: Array) -> tuple[Array, SolveInfo, Array]:
    """Solve one OCP from the warm start ``U0`` (N, nu).

    Returns ``(U, info, fallback)``: if the solver returns a non-finite solution or cost, or a
    cost above the warm start's, ``U`` is the clipped warm start and ``fallback`` is True.
    """
    shape = U0.shape
    f = lambda z: ocp_cost(mp, robot, cp, data, z.reshape(shape))  # noqa: E731
    z0 = jnp.clip(U0.ravel(), -1.0, 1.0)
    if mp.solver == "gauss_newton" and least_squares(cp):
        model = lambda z: gauss_newton_model(mp, robot, cp, data, z)  # noqa: E731
        z, info = projected_second_order(f, model, z0, mp, psd=True)
    else:  # a cost without the least-squares structure: gauss_newton is newton
        z, info = SOLVER_FNS["newton" if mp.solver == "gauss_newton" else mp.solver](f, z0, mp)
    f0 = f(z0)
    bad = ~(jnp.all(jnp.isfinite(z)) & jnp.isfinite(info.cost)) | (info.cost > f0)
    z = jnp.where(bad, z0, jnp.clip(z, -1.0, 1.0))
    info = info._replace(cost=jnp.where(bad, f0, info.cost), converged=info.converged & ~bad)
    return z.reshape(shape), info, bad


@partial(jax.jit, static_argnames=("mp",))
def solve_batch(mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, U0: Array) -> tuple[Array, SolveInfo, Array]:
    """:func:`solve` over a batch of instances (leading axis K), jitted."""
    return jax.vmap(lambda d, u: solve(mp, robot, cp, d, u))(data, U0)


def shift(U: Array) -> Array:
    """Warm start: the previous solution shifted by one step, last input repeated."""
    return jnp.concatenate([U[1:], U[-1:]], axis=0)


def warm_starts(mp: MPCParams, robot: Robot, U0: Array) -> Array:
    """The ``mp.starts`` warm starts (S, N, nu) of one step from the shifted solution ``U0``: itself,
    then (``starts=3``) ``U0 ± turn·Robot.turn`` clipped to the box, the same plan turning right and
    left, so that a local solve can find the evasion on the other side of the obstacle."""
    if mp.starts == 1:
        return U0[None]
    turn = mp.turn * jnp.asarray(robot.turn)
    return jnp.clip(jnp.stack([U0, U0 + turn, U0 - turn]), -1.0, 1.0)


def solve_multistart(mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, U0: Array) -> tuple[Array, SolveInfo, Array]:
    """:func:`solve` from each of :func:`warm_starts`, the cheapest solution kept; ties go to the
    earliest start (the shifted solution). ``fallback`` is the kept solve's.

    With ``mp.encounter_dist`` set the turned starts are solved only where the shifted
    start's solution passes near the obstacle (:func:`_encounter_starts`); otherwise all
    starts are solved at every step, batched."""
    return solve_starts(mp, robot, cp, data, U0)[:3]


def solve_starts(
    mp: MPCParams, robot: Robot, cp: Cost, data: OCPData, U0: Array
) -> tuple[Array, SolveInfo, Array, Array]:
    """:func:`solve_multistart` and whether this step solved the turned starts (a bool)."""
    if mp.starts > 1 and mp.encounter_dist is not None:
        first = solve(mp, robot, cp, data, U0)
        near = plan_clearance(mp, robot, data, first[0]) < mp.encounter_dist
        return *_encounter_starts(mp)(robot, cp, data, U0, near, first), near
    solves = jax.vmap(lambda u: solve(mp, robot, cp, data, u))(warm_starts(mp, robot, U0))
    return *_cheapest(solves), jnp.asarray(mp.starts > 1)


def _cheapest(solves: tuple[Array, SolveInfo, Array]) -> tuple[Array, SolveInfo, Array]:
    """The cheapest of stacked solves (leading axis S), the earliest among equals."""
    best = jnp.argmin(solves[1].cost)
    return jax.tree.map(lambda a: a[best], solves)


def _turned_starts(mp: MPCParams, robot, cp, data: OCPData, U0: Array, first):
    """The cheapest of ``first`` (the shifted start's solve) and the turned starts' solves."""
    capped = mp._replace(iters=mp.encounter_iters)
    turned = jax.vmap(lambda u: solve(capped, robot, cp, data, u))(warm_starts(mp, robot, U0)[1:])
    return _cheapest(jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, turned))


@cache
def _encounter_starts(mp: MPCParams):
    """``f(robot, cp, data, U0, near, first)``: :func:`_turned_starts` where ``near``, ``first``
    elsewhere. One environment: a ``lax.cond``, so a step with no encounter skips the extra
    solves. Under ``vmap``, where a ``cond`` would run both branches in every lane, its batching
    rule gathers the lanes that need the extra starts, solves them in rounds of
    ``ceil(encounter_share × lanes)`` lanes (as many rounds as needed, none when no lane does)
    and scatters the results back; a lane's result does not depend on the other lanes."""

    def one(robot, cp, data, U0, near, first):
        return jax.lax.cond(near, lambda: _turned_starts(mp, robot, cp, data, U0, first), lambda: first)

    f = custom_vmap(one)

    @f.def_vmap
    def batched(axis_size, in_batched, robot, cp, data, U0, near, first):
        args = (robot, cp, data, U0, near, first)
        args = jax.tree.map(
            lambda a, b: a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a))), args, tuple(in_batched)
        )
        robot, cp, data, U0, near, first = args
        slots = max(1, int(np.ceil(mp.encounter_share * axis_size)))
        n_rounds = -(-axis_size // slots)
        order = jnp.argsort(~near, stable=True)  # lanes that need the extra starts first
        order = jnp.concatenate([order, jnp.zeros(n_rounds * slots - axis_size, order.dtype)])
        n_near = jnp.sum(near)

        def body(carry):
            i, out = carry
            lane = i * slots + jnp.arange(slots)
            idx = jax.lax.dynamic_slice_in_dim(order, i * slots, slots)
            take = lambda t: jax.tree.map(lambda a: a[idx], t)  # noqa: E731
            res = jax.vmap(partial(_turned_starts, mp))(take(robot), take(cp), take(data), take(U0), take(first))
            dest = jnp.where(lane < n_near, idx, axis_size)  # beyond the batch: dropped
            out = jax.tree.map(lambda o, r: o.at[dest].set(r, mode="drop"), out, res)
            return i + 1, out

        _, out = jax.lax.while_loop(lambda c: c[0] * slots < n_near, body, (jnp.asarray(0), first))
        return out, jax.tree.map(lambda _: True, out)

    return f


def ocp_data(obs: Observation, u_prev: Array) -> OCPData:
    return OCPData(x0=obs.x, ref=obs.ref, obstacle=obs.obstacle, u_prev=u_prev)


@cache
def mpc_policy(mp: MPCParams) -> Policy:
    """The MPC as a :class:`~gpcjax.sim.Policy`; ``params = (robot, cost)``.

    Its per-step ``info``: ``cost`` (J at the solution), ``cost_warm`` (J at the warm start),
    ``iters``, ``converged``, ``fallback``, ``extra_starts`` (the turned starts were solved),
    ``U`` (the solution, N × nu, scaled). The
    observation's preview must be ≥ the horizon.
    """
    validate(mp)

    def init(params, obs: Observation) -> MPCState:
        robot = params[0]
        return MPCState(U=jnp.zeros((mp.horizon, robot.nu)), u_prev=jnp.zeros(robot.nu))

    def apply(params, state: MPCState, obs: Observation):
        robot, cp = params
        data = ocp_data(obs, state.u_prev)
        U0 = shift(state.U)
        U, info, fallback, extra = solve_starts(mp, robot, cp, data, U0)
        cost_warm = ocp_cost(mp, robot, cp, data, jnp.clip(U0, -1.0, 1.0))
        tau = mp.tau_max * U[0]
        new = MPCState(U=U, u_prev=U[0])
        return (
            tau,
            new,
            {
                "cost": info.cost,
                "cost_warm": cost_warm,
                "iters": info.iters,
                "converged": info.converged,
                "fallback": fallback,
                "extra_starts": extra,
                "U": U,
            },
        )

    return Policy(init=init, apply=apply)


def instances_from_record(rec, mp: MPCParams, env_idx, t_idx) -> tuple[OCPData, Array]:
    """OCP instances (batched ``OCPData``, warm starts (K, N, nu)) the closed loop of ``rec`` met.

    ``rec`` is a batched MPC :class:`~gpcjax.sim.Record`; instance ``k`` is environment
    ``env_idx[k]`` at step ``t_idx[k] ≥ 1``, with the warm start the policy had there.
    """
    e, t = jnp.asarray(env_idx), jnp.asarray(t_idx)
    data = OCPData(
        x0=rec.x[e, t],
        ref=rec.obs_ref[e, t, : mp.horizon + 1],
        obstacle=rec.obstacle[e, t],
        u_prev=rec.info["U"][e, t - 1, 0],
    )
    return data, jax.vmap(shift)(rec.info["U"][e, t - 1])
