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

from functools import cache
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gpcjax import features, mpc
from gpcjax.cost import running_cost
from gpcjax.gp.fit import GPModel, predict_point
from gpcjax.sim import Observation, Policy

Array = jax.Array


def _gp_torque(model: GPModel, spec: features.FeatureSpec, obs: Observation, tau_max: float):
    f = features.features(spec, obs.x, obs.ref, obs.obstacle)
    mean, _, var = predict_point(model, f)
    return jnp.clip(mean, -tau_max, tau_max), var


@cache
def gpc_policy(spec: features.FeatureSpec, tau_max: float) -> Policy:
    """GP policy; ``params`` = a fitted :class:`GPModel`; info: ``var`` (2,) predictive variance."""
    features.validate(spec)

    def init(params, obs):
        return ()

    def apply(model, state, obs):
        tau, var = _gp_torque(model, spec, obs, tau_max)
        return tau, state, {"var": var}

    return Policy(init=init, apply=apply)


class SupervisorParams(NamedTuple):
    """``gp``: the fitted GP; ``mpc``: (robot, cost) of the MPC; ``mu_m``, ``sigma_m``: MPC cost
    statistics of the training data; ``alpha`` (eq:switch_condition); ``std_gate``: largest GP
    predictive std (N·m) the GPC may act with (``inf``: no gate)."""

    gp: GPModel
    mpc: tuple
    mu_m: Array
    sigma_m: Array
    alpha: Array
    std_gate: Array


def _both(p: SupervisorParams, mpc_pol: Policy, mp: mpc.MPCParams, spec, state, obs):
    """The GPC's and the MPC's decisions at ``obs``, and the MPC state after each: while the GPC
    drives, the MPC's warm start follows the applied input."""
    tau_g, var = _gp_torque(p.gp, spec, obs, mp.tau_max)
    tau_m, state_m, _ = mpc_pol.apply(p.mpc, state, obs)
    state_g = state._replace(U=mpc.shift(state.U).at[0].set(tau_g / mp.tau_max), u_prev=tau_g / mp.tau_max)
    return tau_g, var, tau_m, state_g, state_m


@cache
def supervisor_policy(spec: features.FeatureSpec, mp: mpc.MPCParams) -> Policy:
    """The switching supervisor over the MPC and the GPC; info: ``use_gpc``, ``c_g``, ``var``, ``tau_mpc``."""
    mpc_pol = mpc.mpc_policy(mp)

    def init(p: SupervisorParams, obs):
        return mpc_pol.init(p.mpc, obs)

    def apply(p: SupervisorParams, state, obs):
        c_g = running_cost(p.mpc[1], obs.x, obs.ref[0], obs.obstacle[:2])  # eq:cg
        tau_g, var, tau_m, state_g, state_m = _both(p, mpc_pol, mp, spec, state, obs)
        use_gpc = (c_g < p.mu_m - p.alpha * p.sigma_m) & (jnp.sqrt(jnp.max(var)) <= p.std_gate)
        tau = jnp.where(use_gpc, tau_g, tau_m)
        new = jax.tree.map(lambda a, b: jnp.where(use_gpc, a, b), state_g, state_m)
        return tau, new, {"use_gpc": use_gpc, "c_g": c_g, "var": var, "tau_mpc": tau_m}

    return Policy(init=init, apply=apply)


@cache
def shadow_policy(spec: features.FeatureSpec, mp: mpc.MPCParams) -> Policy:
    """The GPC drives while the MPC decides in its shadow at every state the GPC visits — the
    expert labels of on-policy data aggregation (DAgger). ``params``: a :class:`SupervisorParams`
    (only ``gp`` and ``mpc`` are used); info: ``tau_mpc`` (2,), ``var`` (2,)."""
    mpc_pol = mpc.mpc_policy(mp)

    def init(p: SupervisorParams, obs):
        return mpc_pol.init(p.mpc, obs)

    def apply(p: SupervisorParams, state, obs):
        tau_g, var, tau_m, state_g, _ = _both(p, mpc_pol, mp, spec, state, obs)
        return tau_g, state_g, {"var": var, "tau_mpc": tau_m}

    return Policy(init=init, apply=apply)
