"""The one closed-loop simulator: any policy, all environments, one ``lax.scan`` + one ``vmap``.

A policy is a pair of pure functions (:class:`Policy`)::

    init(params, obs)  -> policy_state
    apply(params, policy_state, obs) -> (u (nu,), policy_state, info)

``params`` is shared by all environments (e.g. GP weights); ``policy_state`` is per
environment (e.g. an MPC's warm start). The MPC, the GP controller and the switching
supervisor are all policies and all run through :func:`rollout`.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from gpcjax.constants import DT, TAU_MAX
from gpcjax.objective import Cost
from gpcjax.robot import Robot
from gpcjax.scenarios import Envs

Array = jax.Array


class Observation(NamedTuple):
    """What a policy sees at step ``t`` of one environment.

    Attributes:
        x: (nx,) robot state (:class:`gpcjax.robot.Robot`).
        ref: (P+1, 8) reference rows ``t … t+P`` (the preview; see ``scenarios.REF_COLS``).
        obstacle: (4,) obstacle position and velocity at ``t``.
        t: () integer step index.
    """

    x: Array
    ref: Array
    obstacle: Array
    t: Array


class Policy(NamedTuple):
    """``init(params, obs) -> state`` and ``apply(params, state, obs) -> (tau, state, info)``."""

    init: Callable[[Any, Observation], Any]
    apply: Callable[[Any, Any, Observation], tuple[Array, Any, dict]]


class SimParams(NamedTuple):
    """Closed-loop settings: period, length, the policy's preview length and the input bound."""

    dt: float = DT
    n_steps: int = 400
    preview: int = 10
    tau_max: float = TAU_MAX


class Record(NamedTuple):
    """A closed-loop run (one env; :func:`rollout` adds a leading env axis E to each field).

    Attributes:
        x: (T+1, nx) states. tau: (T, nu) applied inputs. ref: (T+1, 8) reference rows.
        obstacle: (T+1, 4) obstacle states. cost: (T+1,) running cost ``C`` at each state.
        obs_ref: (T, P+1, 8) the previews the policy saw. tau_ok: (T,) False where the policy
        returned a non-finite torque (the step then applied zero torque). info: the policy's
        per-step info, leading axis T.
    """

    x: Array
    tau: Array
    ref: Array
    obstacle: Array
    cost: Array
    obs_ref: Array
    tau_ok: Array
    info: Any


def observe(envs_row: Envs, x: Array, t: Array, preview: int) -> Observation:
    """Observation of one environment (unbatched ``Envs`` row) at step ``t``."""
    ref = jax.lax.dynamic_slice_in_dim(envs_row.ref, t, preview + 1, axis=0)
    return Observation(x=x, ref=ref, obstacle=envs_row.obstacle[t], t=t)


class Carry(NamedTuple):
    """Closed-loop state between chunks (one env; batched by :func:`init_carry`):
    robot state x (nx,), the policy's state, the next step index t ()."""

    x: Array
    policy_state: Any
    t: Array


def advance(robot: Robot, sp: SimParams, x: Array, tau: Array) -> tuple[Array, Array, Array]:
    """Apply a policy's input for one period: ``(x_next (nx,), applied u (nu,), ok ())``.

    The input is clipped to ``±sp.tau_max``; a non-finite one is flagged (``ok`` False) and
    replaced by zero input, so one faulty environment of a batch cannot poison the others.
    """
    ok = jnp.all(jnp.isfinite(tau))
    tau = jnp.where(ok, jnp.clip(tau, -sp.tau_max, sp.tau_max), 0.0)
    return robot.step(x, tau, sp.dt), tau, ok


def _check_length(env: Envs, sp: SimParams) -> None:
    if env.ref.shape[-2] < sp.n_steps + sp.preview + 1:
        raise ValueError(
            f"environment has {env.ref.shape[-2]} reference rows; n_steps + preview + 1 = "
            f"{sp.n_steps + sp.preview + 1} needed (raise scenario.pad)"
        )


def init_one(policy: Policy, params: Any, env: Envs, sp: SimParams) -> Carry:
    """Initial carry of one environment (an unbatched ``Envs`` row)."""
    t0 = jnp.asarray(0)
    return Carry(env.x0, policy.init(params, observe(env, env.x0, t0, sp.preview)), t0)


def _chunk_one(
    policy: Policy,
    params: Any,
    env: Envs,
    robot: Robot,
    cost: Cost,
    sp: SimParams,
    carry: Carry,
    n: int,
) -> tuple[Carry, Record]:
    """``n`` closed-loop steps of one environment from ``carry``.

    The returned record holds the steps' *pre-decision* states ``x_t`` (n, nx) (its ``x`` has
    no final row; the final state is in the returned carry), the running cost at ``x_t``, and
    ``ref``/``obstacle`` rows at t.
    """

    def body(c: Carry, _):
        obs = observe(env, c.x, c.t, sp.preview)
        tau, state, info = policy.apply(params, c.policy_state, obs)
        xn, tau, ok = advance(robot, sp, c.x, tau)
        row = Record(
            x=c.x,
            tau=tau,
            ref=obs.ref[0],
            obstacle=obs.obstacle,
            cost=cost.running(robot.planar_state(c.x), obs.ref[0], obs.obstacle[:2]),
            obs_ref=obs.ref,
            tau_ok=ok,
            info=info,
        )
        return Carry(xn, state, c.t + 1), row

    return jax.lax.scan(body, carry, None, length=n)


@partial(jax.jit, static_argnames=("policy", "sp"))
def init_carry(policy: Policy, params: Any, envs: Envs, sp: SimParams) -> Carry:
    """Initial closed-loop carry of every environment (leading axis E)."""
    _check_length(envs, sp)
    return jax.vmap(lambda e: init_one(policy, params, e, sp))(envs)


@partial(jax.jit, static_argnames=("policy", "sp", "n", "block"))
def rollout_chunk(
    policy: Policy,
    params: Any,
    envs: Envs,
    robot: Robot,
    cost: Cost,
    sp: SimParams,
    carry: Carry,
    n: int,
    block: int | None = None,
) -> tuple[Carry, Record]:
    """``n`` steps of every environment from ``carry`` (for chunked, resumable runs).

    ``block``: run the environments in consecutive blocks of this many lanes (``lax.map`` over
    blocks of one ``vmap``; E must divide by it). XLA compiles a ``vmap`` of a different width
    differently, and the closed loop amplifies the last-bit differences (3e-14 after 20 steps
    between 90 and 45 lanes at horizon 30); with a fixed block the compiled step is the same
    whatever E, so splitting the environments over devices changes no bit.
    """

    def run(envs, carry):
        return jax.vmap(lambda e, c: _chunk_one(policy, params, e, robot, cost, sp, c, n))(envs, carry)

    return in_blocks(run, block, envs, carry)


def in_blocks(f: Callable, block: int | None, *batched: Any) -> Any:
    """``f(*batched)`` (leading axis E on every leaf), or with ``block`` the same over consecutive
    blocks of ``block`` rows, one after the other (``lax.map``); E must divide by ``block``."""
    if block is None:
        return f(*batched)
    E = jax.tree.leaves(batched)[0].shape[0]
    if E % block:
        raise ValueError(f"{E} environments do not divide into blocks of {block}")
    fold = lambda t: jax.tree.map(lambda a: a.reshape(E // block, block, *a.shape[1:]), t)  # noqa: E731
    out = jax.lax.map(lambda args: f(*args), tuple(fold(b) for b in batched))
    return jax.tree.map(lambda a: a.reshape(E, *a.shape[2:]), out)


def _finish(rows: Record, final: Carry, env: Envs, robot: Robot, cost: Cost) -> Record:
    """Whole-run record of one env from its per-step rows and the final carry: appends the
    final state, its reference and obstacle rows and its running cost."""
    ref_T, obs_T = env.ref[final.t], env.obstacle[final.t]
    cost_T = cost.running(robot.planar_state(final.x), ref_T, obs_T[:2])
    return rows._replace(
        x=jnp.concatenate([rows.x, final.x[None]]),
        ref=jnp.concatenate([rows.ref, ref_T[None]]),
        obstacle=jnp.concatenate([rows.obstacle, obs_T[None]]),
        cost=jnp.concatenate([rows.cost, cost_T[None]]),
    )


def rollout_one(policy: Policy, params: Any, env: Envs, robot: Robot, cost: Cost, sp: SimParams) -> Record:
    """Closed loop of one environment (an unbatched ``Envs`` row) for ``sp.n_steps`` steps."""
    _check_length(env, sp)
    final, rows = _chunk_one(policy, params, env, robot, cost, sp, init_one(policy, params, env, sp), sp.n_steps)
    return _finish(rows, final, env, robot, cost)


@partial(jax.jit, static_argnames=("policy", "sp", "block"))
def rollout(
    policy: Policy,
    params: Any,
    envs: Envs,
    robot: Robot,
    cost: Cost,
    sp: SimParams,
    block: int | None = None,
) -> Record:
    """Closed loops of every environment in ``envs`` (leading axis E), jitted, one ``vmap``
    (with ``block``: over blocks of that many environments, see :func:`rollout_chunk`).

    Returns a :class:`Record` whose fields have a leading axis E. Inputs sharded along the
    environment axis (``jax.sharding``) are run in parallel on every device they live on.
    """
    return in_blocks(jax.vmap(lambda e: rollout_one(policy, params, e, robot, cost, sp)), block, envs)


def concat_chunks(chunks: list[Record], final: Carry, envs: Envs, robot: Robot, cost: Cost) -> Record:
    """Join batched chunk records (time axis 1) into a whole-run record like :func:`rollout`'s."""
    rows = jax.tree.map(lambda *a: jnp.concatenate(a, axis=1), *chunks)
    return jax.vmap(lambda r, c, e: _finish(r, c, e, robot, cost))(rows, final, envs)


def summarize(rec: Record, collision_radius: float) -> dict[str, Array]:
    """Per-environment quality of a batched record: tracking RMSE (position), minimum
    obstacle distance, collision flag and total cost (each (E,))."""
    pos_err = jnp.linalg.norm(rec.x[..., :2] - rec.ref[..., :2], axis=-1)
    dist = jnp.linalg.norm(rec.x[..., :2] - rec.obstacle[..., :2], axis=-1)
    return {
        "tracking_rmse": jnp.sqrt(jnp.mean(pos_err**2, axis=-1)),
        "min_obstacle_distance": dist.min(axis=-1),
        "collision": dist.min(axis=-1) < collision_radius,
        "total_cost": rec.cost.sum(axis=-1),
    }
