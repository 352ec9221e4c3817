"""The one closed-loop simulator: any policy, all environments, one ``lax.scan`` + one ``vmap``.

A policy is a pair of pure functions (:class:`Policy`)::

    init(params, obs)  -> policy_state
    apply(params, policy_state, obs) -> (tau (2,), policy_state, info)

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

from gpcjax import dynamics
from gpcjax.cost import CostParams, running_cost
from gpcjax.scenarios import Envs

Array = jax.Array


class Observation(NamedTuple):
    """What a policy sees at step ``t`` of one environment.

    Attributes:
        x: (10,) robot state ``(q, q̇)``.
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
    """Closed-loop settings: period, length, the policy's preview length and the torque bound."""

    dt: float = 0.1
    n_steps: int = 400
    preview: int = 10
    tau_max: float = 0.5
    form: str = "reduced"


class Record(NamedTuple):
    """A closed-loop run (one env; :func:`rollout` adds a leading env axis E to each field).

    Attributes:
        x: (T+1, 10) states. tau: (T, 2) applied torques. ref: (T+1, 8) reference rows.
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


def rollout_one(
    policy: Policy, params: Any, env: Envs, robot: dynamics.DDMRParams, cost: CostParams, sp: SimParams
) -> Record:
    """Closed loop of one environment (an unbatched ``Envs`` row) for ``sp.n_steps`` steps."""
    if env.ref.shape[0] < sp.n_steps + sp.preview + 1:
        raise ValueError(
            f"environment has {env.ref.shape[0]} reference rows; n_steps + preview + 1 = "
            f"{sp.n_steps + sp.preview + 1} needed (raise scenario.pad)"
        )
    obs0 = observe(env, env.x0, jnp.asarray(0), sp.preview)
    state0 = policy.init(params, obs0)

    def body(carry, t):
        x, state = carry
        obs = observe(env, x, t, sp.preview)
        tau, state, info = policy.apply(params, state, obs)
        ok = jnp.all(jnp.isfinite(tau))
        tau = jnp.where(ok, jnp.clip(tau, -sp.tau_max, sp.tau_max), 0.0)
        xn = dynamics.step(robot, x, tau, sp.dt, sp.form)
        return (xn, state), (xn, tau, ok, obs.ref, info)

    ts = jnp.arange(sp.n_steps)
    _, (xs, taus, oks, obs_refs, infos) = jax.lax.scan(body, (env.x0, state0), ts)
    xs = jnp.concatenate([env.x0[None], xs], axis=0)
    refs = env.ref[: sp.n_steps + 1]
    obst = env.obstacle[: sp.n_steps + 1]
    costs = jax.vmap(partial(running_cost, cost))(xs, refs, obst[:, :2])
    return Record(x=xs, tau=taus, ref=refs, obstacle=obst, cost=costs, obs_ref=obs_refs, tau_ok=oks, info=infos)


@partial(jax.jit, static_argnames=("policy", "sp"))
def rollout(
    policy: Policy, params: Any, envs: Envs, robot: dynamics.DDMRParams, cost: CostParams, sp: SimParams
) -> Record:
    """Closed loops of every environment in ``envs`` (leading axis E), jitted, one ``vmap``.

    Returns a :class:`Record` whose fields have a leading axis E. Inputs sharded along the
    environment axis (``jax.sharding``) are run in parallel on every device they live on.
    """
    return jax.vmap(lambda e: rollout_one(policy, params, e, robot, cost, sp))(envs)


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
