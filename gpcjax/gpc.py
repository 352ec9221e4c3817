"""The Gaussian Predictive Controller and the MPC→GPC supervisor, as simulator policies.

* :func:`gpc_policy`: torques = the GP's predictive mean on the same features as the data set
  (``gpcjax.features``), clipped to the bounds; the predictive variance is recorded each step.
* :func:`supervisor_policy`: the paper's switching rule (``eq:cg``, ``eq:switch_condition``):
  the GPC is in control while ``C_g < μ_m − α σ_m``, with ``C_g = J_x + J_c`` the running cost at
  the current state (``gpcjax.cost.running_cost``) and ``μ_m, σ_m`` the mean and standard
  deviation of the MPC's running costs in the training data; otherwise the MPC decides. An
  optional variance gate hands control back to the MPC where the GP's predictive standard
  deviation (either torque, in N·m) exceeds ``std_gate``.
* :func:`shadow_policy`: the GPC drives and the MPC labels every visited state (DAgger).

Under ``vmap`` both branches of the supervisor are evaluated (a ``select``), so batched runs do
not save compute; the share of GPC steps times the measured per-step times of the two
controllers gives the compute a per-environment deployment saves (``experiments.closed_loop``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax import controller, mpc
from gpcjax.controller import Controller
from gpcjax.cost import running_cost
from gpcjax.sim import Observation, Policy

Array = jax.Array


@dataclass(frozen=True)
class GPCParams:
    """``gpc`` config group: switching rule, variance path, splits, on-policy data aggregation, timing.

    ``variance``: the controller's variance path (:data:`gpcjax.controller.VARIANCE_PATHS`) used
    by the supervisor's gate and recorded by the GPC; ``variance_rank``: its rank for
    ``lowrank``. ``dagger_rounds``: after the first fit, this many rounds of DAgger on the
    training environments: the GPC drives, the MPC labels every state it visits
    (:func:`shadow_policy`), the labelled states join the data and the GP is refitted from the
    previous hyperparameters with ``dagger_steps`` ML-II steps.
    """

    alpha: float = 0.0
    std_gate: float | None = None
    variance: str = "exact"
    variance_rank: int = 32
    split: str = "env"
    second_split: str | None = "trajectory"
    dagger_rounds: int = 3
    dagger_steps: int = 50
    test_fraction: float = 0.2
    timing_envs: int = 3
    timing_steps: int = 100


def _decide(c: Controller, obs: Observation, with_variance: bool = True):
    return controller.decide(c, obs.x, obs.ref, obs.obstacle, with_variance)


@cache
def gpc_policy(with_variance: bool = True) -> Policy:
    """GP policy; ``params`` = a :class:`~gpcjax.controller.Controller` (features, GP and bound in
    one). info: ``var`` (2,) predictive variance, only ``with_variance`` (the GPC alone need not
    pay for it)."""

    def init(params, obs):
        return ()

    def apply(c: Controller, state, obs):
        tau, var = _decide(c, obs, with_variance)
        return tau, state, ({"var": var} if with_variance else {})

    return Policy(init=init, apply=apply)


class SupervisorParams(NamedTuple):
    """``gp``: the GPC's :class:`~gpcjax.controller.Controller`; ``mpc``: (robot, cost) of the MPC;
    ``mu_m``, ``sigma_m``: MPC cost statistics of the training data; ``alpha``
    (eq:switch_condition); ``std_gate``: largest GP predictive std (N·m) the GPC may act with
    (``inf``: no gate)."""

    gp: Controller
    mpc: tuple
    mu_m: Array
    sigma_m: Array
    alpha: Array
    std_gate: Array


class ShadowParams(NamedTuple):
    """``gp``: the driving :class:`~gpcjax.controller.Controller`; ``mpc``: (robot, cost) of the labelling MPC."""

    gp: Controller
    mpc: tuple


def _both(p, mpc_pol: Policy, mp: mpc.MPCParams, state, obs):
    """The GPC's and the MPC's decisions at ``obs``, and the MPC state after each: while the GPC
    drives, the MPC's warm start follows the applied input."""
    tau_g, var = _decide(p.gp, obs)
    tau_m, state_m, _ = mpc_pol.apply(p.mpc, state, obs)
    state_g = state._replace(U=mpc.shift(state.U).at[0].set(tau_g / mp.tau_max), u_prev=tau_g / mp.tau_max)
    return tau_g, var, tau_m, state_g, state_m


@cache
def supervisor_policy(mp: mpc.MPCParams) -> Policy:
    """The switching supervisor over the MPC and the GPC; info: ``use_gpc``, ``c_g``, ``var``, ``tau_mpc``."""
    mpc_pol = mpc.mpc_policy(mp)

    def init(p: SupervisorParams, obs):
        return mpc_pol.init(p.mpc, obs)

    def apply(p: SupervisorParams, state, obs):
        c_g = running_cost(p.mpc[1], obs.x, obs.ref[0], obs.obstacle[:2])  # eq:cg
        tau_g, var, tau_m, state_g, state_m = _both(p, mpc_pol, mp, state, obs)
        use_gpc = (c_g < p.mu_m - p.alpha * p.sigma_m) & (jnp.sqrt(jnp.max(var)) <= p.std_gate)
        tau = jnp.where(use_gpc, tau_g, tau_m)
        new = jax.tree.map(lambda a, b: jnp.where(use_gpc, a, b), state_g, state_m)
        return tau, new, {"use_gpc": use_gpc, "c_g": c_g, "var": var, "tau_mpc": tau_m}

    return Policy(init=init, apply=apply)


@cache
def shadow_policy(mp: mpc.MPCParams) -> Policy:
    """The GPC drives while the MPC decides in its shadow at every state the GPC visits — the
    expert labels of on-policy data aggregation (DAgger). ``params``: a :class:`ShadowParams`;
    info: ``tau_mpc`` (2,), ``var`` (2,)."""
    mpc_pol = mpc.mpc_policy(mp)

    def init(p: ShadowParams, obs):
        return mpc_pol.init(p.mpc, obs)

    def apply(p: ShadowParams, state, obs):
        tau_g, var, tau_m, state_g, _ = _both(p, mpc_pol, mp, state, obs)
        return tau_g, state_g, {"var": var, "tau_mpc": tau_m}

    return Policy(init=init, apply=apply)
