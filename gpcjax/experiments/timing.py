"""Per-step compute time of a controller as a user would deploy it: one environment, one
decision per control period, stepped from Python and waited on (``block_until_ready``).

Only the decision is timed (observation in, torque out: features, GP prediction, or the
MPC's solve); the plant step between decisions is not. Compilation (the first call) is
measured apart. The paper's Tables I–II report the same quantity summed per scenario.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import mpc, scenarios, sim, slsqp
from gpcjax.robot import Robot


def _rows(envs: scenarios.Envs | Sequence[scenarios.Envs]) -> list[scenarios.Envs]:
    return [envs] if isinstance(envs, scenarios.Envs) else list(envs)


def _plant(robot: Robot, sp: sim.SimParams) -> tuple[Callable, Callable]:
    """``observe(env, x, t)`` and ``advance(x, tau)``, jitted once for every environment (the
    environment is an argument, not a constant of the program)."""
    observe = jax.jit(lambda env, x, t: sim.observe(env, x, t, sp.preview))
    advance = jax.jit(lambda x, tau: sim.advance(robot, sp, x, tau)[0])
    return observe, advance


def time_policy(
    policy: sim.Policy,
    params: Any,
    envs: scenarios.Envs | Sequence[scenarios.Envs],
    robot: Robot,
    sp: sim.SimParams,
    n: int,
) -> tuple[np.ndarray, float]:
    """Decision wall times (ms, (k n,)) of a JAX ``policy`` over the first ``n`` steps of each of
    ``envs`` (ONE unbatched ``Envs`` row, or a sequence of k of them, timed one after another), and
    the compile time (s) of its first call.

    The decision is compiled once for this ``params`` (its arrays constants of the program, as
    :func:`gpcjax.controller.compile_decide` compiles the GPC's) and serves every environment: a
    call passes the policy's state and the observation only, so the MPC and the GPC are timed the
    same way."""
    decide = jax.jit(lambda s, o: policy.apply(params, s, o)[:2])
    observe, advance = _plant(robot, sp)
    out, compile_s = [], None
    for env in _rows(envs):
        carry = sim.init_one(policy, params, env, sp)
        if compile_s is None:
            t0 = time.perf_counter()
            jax.block_until_ready(decide(carry.policy_state, observe(env, carry.x, 0)))
            compile_s = time.perf_counter() - t0
        out.append(
            stepped(lambda s, o: jax.block_until_ready(decide(s, o)), carry.policy_state, env, observe, advance, n)[0]
        )
    return np.concatenate(out), compile_s


def time_decider(
    decide,
    envs: scenarios.Envs | Sequence[scenarios.Envs],
    robot: Robot,
    sp: sim.SimParams,
    n: int,
    as_numpy: bool = False,
) -> tuple[np.ndarray, float]:
    """Decision wall times (ms, (k n,)) of a compiled GPC decision ``decide(x, ref_rows, obstacle)
    -> (tau, var)`` (:func:`gpcjax.controller.compile_decide`) along its own closed loop over the
    first ``n`` steps of each of ``envs`` (ONE unbatched ``Envs`` row or a sequence of them), and
    its first call's seconds (it is compiled already). ``as_numpy``: the observation arrives as
    numpy arrays (:class:`gpcjax.runtime.NumpyController`)."""
    observe, advance = _plant(robot, sp)

    def arrays(obs):
        a = (obs.x, obs.ref, obs.obstacle)
        return tuple(np.asarray(v) for v in a) if as_numpy else a

    def step(state, obs):
        return jax.block_until_ready(decide(*obs))[0], state

    out, first_s = [], None
    for env in _rows(envs):
        if first_s is None:
            obs = observe(env, env.x0, 0)
            t0 = time.perf_counter()
            jax.block_until_ready(decide(*arrays(obs)))
            first_s = time.perf_counter() - t0
        out.append(stepped(step, (), env, observe, advance, n, prepare=arrays)[0])
    return np.concatenate(out), first_s


def time_slsqp(
    mp: mpc.MPCParams,
    robot: Robot,
    cost,
    env: scenarios.Envs,
    sp: sim.SimParams,
    n: int,
    ftol: float = slsqp.SLSQP_FTOL,
) -> np.ndarray:
    """Decision wall times (ms, (n,)) of the SLSQP MPC (:func:`gpcjax.slsqp.slsqp_decide`) over
    the first ``n`` steps of one environment; its jitted objective is compiled before timing."""
    decide = partial(slsqp.slsqp_decide, mp, robot, cost, ftol=ftol)
    return stepped_closed_loop(decide, mp, robot, cost, env, sp, n)[0]


def stepped_closed_loop(
    decide: Callable,
    mp: mpc.MPCParams,
    robot: Robot,
    cost,
    env: scenarios.Envs,
    sp: sim.SimParams,
    n: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An MPC stepped from Python in closed loop on one environment for ``n`` steps.

    ``decide(state, obs) -> (tau, state, info)`` with the state of :func:`gpcjax.mpc.mpc_policy`
    (e.g. :func:`gpcjax.slsqp.slsqp_decide`, :func:`gpcjax.ipopt.ipopt_decide`); the plant and the
    recorded cost are :func:`gpcjax.sim.rollout`'s. Returns decision times (ms, (n,)), states
    (n+1, nx) and running costs ``C(x_t)`` (n+1,). One decision is made (and discarded) before
    the loop, so a jitted objective is compiled outside the timings.
    """
    observe, advance = _plant(robot, sp)
    c_of = jax.jit(lambda x, t: cost.running(robot.planar_state(x), env.ref[t], env.obstacle[t, :2]))
    obs = observe(env, env.x0, 0)
    state = mpc.mpc_policy(mp).init((robot, cost), obs)
    decide(state, obs)  # compile the objective and its gradient
    return stepped(lambda s, o: decide(s, o)[:2], state, env, observe, advance, n, cost_of=c_of)


def stepped(
    decide: Callable,
    state: Any,
    env: scenarios.Envs,
    observe: Callable,
    advance: Callable,
    n: int,
    prepare: Callable = lambda obs: obs,
    cost_of: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The one Python stepper of the timings: ``n`` decisions ``decide(state, prepare(obs)) -> (tau, state)``
    (finished when it returns) along their own closed loop on one environment from its start, only the
    decision timed. Returns the times (ms, (n,)) and, with ``cost_of(x, t)``, the states (n+1, nx) and
    running costs (n+1,) visited, else ``None`` for both."""
    x = env.x0
    out, xs, cs = np.empty(n), [np.asarray(x)], [] if cost_of is None else [float(cost_of(x, 0))]
    for t in range(n):
        obs = prepare(jax.block_until_ready(observe(env, x, t)))
        t1 = time.perf_counter()
        tau, state = decide(state, obs)
        out[t] = 1000 * (time.perf_counter() - t1)
        x = advance(x, jnp.asarray(tau))
        if cost_of is not None:
            xs.append(np.asarray(x))
            cs.append(float(cost_of(x, t + 1)))
    if cost_of is None:
        return out, None, None
    return out, np.stack(xs), np.asarray(cs)


def summary(ms: np.ndarray) -> dict[str, float]:
    """Mean, std, median and p99 of per-step times (ms)."""
    return {
        "mean": float(ms.mean()),
        "std": float(ms.std()),
        "median": float(np.median(ms)),
        "p99": float(np.percentile(ms, 99)),
    }


def us_stats(us: np.ndarray) -> tuple[float, float, float, float]:
    """(median, mean, std, 99th percentile) of per-call times ``us``."""
    return float(np.median(us)), float(us.mean()), float(us.std()), float(np.percentile(us, 99))


def time_calls(deciders: list, repeat: int = 3) -> list[tuple[np.ndarray, float]]:
    """Per-call µs of each ``(decide, obs)`` in ``deciders`` (``decide(x, ref, obstacle)`` over the
    per-step observation arrays ``obs``), every call waited on, and each first call's seconds
    (compile, for a jitted one). The passes are interleaved: pass 1 of every decider, then pass
    2, ..., so that the drift of a shared machine falls on all of them alike."""
    steps = [list(zip(*[list(a) for a in obs])) for _, obs in deciders]  # made before any timing
    firsts, out = [], [[] for _ in deciders]
    for (decide, _), st in zip(deciders, steps):
        t0 = time.perf_counter()
        jax.block_until_ready(decide(*st[0]))
        firsts.append(time.perf_counter() - t0)
    for _ in range(repeat):
        for i, ((decide, _), st) in enumerate(zip(deciders, steps)):
            for args in st:
                t1 = time.perf_counter()
                jax.block_until_ready(decide(*args))
                out[i].append(1e6 * (time.perf_counter() - t1))
    return [(np.asarray(o), f) for o, f in zip(out, firsts)]
