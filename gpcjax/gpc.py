"""The Gaussian Predictive Controller and the MPC→GPC supervisor, as simulator policies.

* :func:`gpc_policy`: torques = the GP's predictive mean on the same features as the data set
  (``gpcjax.features``), clipped to the bounds; the predictive variance is recorded each step.
* :func:`supervisor_policy`: the paper's switching rule (``eq:cg``, ``eq:switch_condition``):
  the GPC is in control while ``C_g < μ_m − α σ_m``, with ``C_g = J_x + J_c`` the running cost at
  the current state (the cost's ``running``, :mod:`gpcjax.objective`) and ``μ_m, σ_m`` the mean and standard
  deviation of the MPC's running costs in the training data; otherwise the MPC decides. An
  optional variance gate hands control back to the MPC where the GP's predictive standard
  deviation (either input, in its units: N·m for the DDMR) exceeds ``std_gate``.
* :func:`lookahead_supervisor_policy`: the same rule applied to the future: before a GPC step
  the GPC is rolled out over ``lookahead`` steps with the prediction model (the MPC's
  the robot's step, the obstacle at constant velocity, ``eq:pred``), and the MPC decides when
  the predicted running cost anywhere ahead crosses the threshold — before the encounter, not
  once the robot is in it. With ``lookahead_cost="collision"`` only the predicted collision term
  ``J_c`` (``eq:jc``) is checked ahead, the current state keeps the paper's full ``C_g``: the
  look-ahead then guards against a predicted encounter without also handing over wherever the
  GPC's predicted tracking error grows.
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
import numpy as np

from gpcjax import controller, mpc
from gpcjax.barrier import BarrierParams
from gpcjax.controller import Controller
from gpcjax.prediction import obstacle_at
from gpcjax.sim import Observation, Policy

Array = jax.Array


DAGGER_KEEP = ("all", "until_collision")
DAGGER_SELECT = ("last", "validation")
LOOKAHEAD_COSTS = ("running", "collision", "distance")


@dataclass(frozen=True)
class GPCParams:
    """``gpc`` config group: switching rule, variance path, splits, on-policy data aggregation, timing.

    ``variance``: the controller's variance path (:data:`gpcjax.controller.VARIANCE_PATHS`) used
    by the supervisor's gate and recorded by the GPC; ``variance_rank``: its rank for
    ``lowrank``. ``dagger_rounds``: after the first fit, this many rounds of DAgger on the
    training environments: the GPC drives, the MPC labels every state it visits
    (:func:`shadow_policy`), the labelled states join the data and the GP is refitted from the
    previous hyperparameters with ``dagger_steps`` ML-II steps (0: the previous hyperparameters
    kept, the inducing inputs placed afresh and the posterior computed on all the data, one
    O(n m²) pass). ``dagger_keep``: which of the
    visited states are labelled and kept (:data:`DAGGER_KEEP`): ``all``, or ``until_collision``
    (the default, chosen on the training environments' DAgger collisions over three seeds in
    ``studies/ablation/ablation.md``): each environment's states up to and including its first
    collision step (after it the robot
    has driven through the obstacle; those states teach nothing a good policy meets, and their
    labels cost the sparse GP capacity). ``dagger_select``
    (:data:`DAGGER_SELECT`): which of DAgger's models becomes the GPC: ``last`` (the final refit),
    or ``validation``: the one, of the first fit and every refit, whose GPC alone collides least
    (then: lowest median GPC/MPC total-cost ratio) on *validation environments*: the training
    environments' (robot, obstacle) pairs in the slightly modified scenario
    :func:`gpcjax.scenarios.modified` with seed ``validation_seed`` — new geometry from training
    pairs only, so a choice made there never sees a held-out environment. The defaults, 4 rounds and
    ``validation``, were chosen on a second, independent set of such environments over seeds 0–2 and
    both splits (``studies/dagger_select/dagger_select_env.md`` / ``_trajectory.md``: 11 collisions in all
    there, 3 rounds and the last model 19). ``gains``: output gains of the GPC; with more than one,
    the GP that DAgger produced (or the first fit) gets the gain, of these, whose GPC alone
    ``clip(gain · μ)`` does best on the validation environments (the ranking of ``dagger_select``:
    fewest collisions, then lowest median cost ratio; :func:`gpcjax.gp.fit.with_output_gain`); one
    value is applied as it is, ``[1.0]`` is the paper's GPC. ``lookahead``: steps of the
    look-ahead supervisor (:func:`lookahead_supervisor_policy`), evaluated beside the paper's
    rule (0: not evaluated); ``lookahead_cost``: what it checks ahead (:data:`LOOKAHEAD_COSTS`):
    the ``running`` cost ``J_x + J_c`` or the ``collision`` term ``J_c`` alone (chosen on the training
    environments over the running cost, ``studies/supervisors/supervisors.md``), both against the
    paper's threshold, which ``J_c`` crosses only at a predicted distance of ~0.37 m; or the predicted
    ``distance`` to the obstacle against a threshold of its own, ``lookahead_distance`` (m): the MPC
    decides wherever the GPC's predicted rollout comes nearer than that (the default, 0.6 m, chosen on
    validation environments and adopted on a second set by ``studies/lookahead_distance/RULE.md``;
    at the defaults it changes the GPC share by less than 0.0001 against the paper's rule, whose
    closed loops keep 0.52 m or more from the obstacle there). ``switch_quantile``: if set
    (default 0.91: the smallest of
    0.9 / 0.91 / 0.92 whose GPC share on the training environments' supervised closed loops is at
    least 0.9 for seeds 0–2, ``studies/supervisors/supervisors_quantile.md``; ``None``: α =
    ``alpha``, the paper's rule as stated), α is not taken from ``alpha`` but derived from the
    training data (:func:`switch_alpha`): the threshold ``μ_m − α σ_m`` becomes the
    ``switch_quantile``-quantile of the MPC's running costs there. ``barrier``: also evaluate the
    GPC with the control-barrier safety filter of :mod:`gpcjax.barrier` (beyond the paper; reported
    beside the GPC alone, never chosen by it): ``barrier_radius`` ``R`` (m; ``None``: the collision
    cost's ``r_th``), ``barrier_offset`` ``l`` (m, < ``R``), ``barrier_gamma`` ``γ`` (1/s); the
    defaults are :class:`gpcjax.barrier.BarrierParams`' (chosen on validation environments).
    ``refine_rounds``: after the gain, this many rounds of closed-loop refinement of the mean weights
    (:mod:`gpcjax.refine`, ``refine_steps`` gradient steps each, regulariser weight ``refine_reg``), the
    round chosen on the validation environments as DAgger's model is (default 3 rounds, adopted by the gate:
    ``studies/closed_loop_refine/RULE_gate.md``); 0: none.
    """

    alpha: float = 0.0
    switch_quantile: float | None = 0.91
    std_gate: float | None = None
    lookahead: int = 10
    lookahead_cost: str = "distance"
    lookahead_distance: float = 0.6
    variance: str = "exact"
    variance_rank: int = 32
    split: str = "env"
    second_split: str | None = "trajectory"
    dagger_rounds: int = 2
    dagger_steps: int = 25
    dagger_keep: str = "until_collision"
    dagger_select: str = "validation"
    validation_seed: int = 1000
    gains: tuple[float, ...] = (1.0, 1.1, 1.2, 1.3, 1.4, 1.5)
    barrier: bool = True
    barrier_radius: float | None = BarrierParams().radius
    barrier_offset: float = BarrierParams().offset
    barrier_gamma: float = BarrierParams().gamma
    refine_rounds: int = 3
    refine_steps: int = 20
    refine_reg: float = 1.0
    test_fraction: float = 0.2
    timing_envs: int = 4
    timing_steps: int = 400


def switch_alpha(gp_params: GPCParams, train_costs) -> float:
    """α of ``eq:switch_condition`` for these parameters and the MPC's training running costs
    ``train_costs`` (any shape): ``gp_params.alpha``, or, with ``gp_params.switch_quantile`` = q,
    the α whose threshold ``μ_m − α σ_m`` is the q-quantile of ``train_costs`` — the rule would
    hand the GPC a share q of the states the MPC itself visited in training. A share is a
    setting a user can state before seeing any held-out result; α's scale depends on the cost
    distribution (σ_m grows with the encounter's collision term)."""
    q = gp_params.switch_quantile
    if q is None:
        return float(gp_params.alpha)
    if not 0 < q < 1:
        raise ValueError(f"gpc.switch_quantile: must be in (0, 1), got {q}")
    c = np.asarray(train_costs, dtype=float).ravel()
    return float((c.mean() - np.quantile(c, q)) / c.std())


def _decide(c: Controller, obs: Observation, with_variance: bool = True):
    return controller.decide(c, obs.x, obs.ref, obs.obstacle, with_variance)


@cache
def gpc_policy(with_variance: bool = True) -> Policy:
    """GP policy; ``params`` = a :class:`~gpcjax.controller.Controller` (features, GP and bound in
    one). info: ``var`` (nu,) predictive variance, only ``with_variance`` (the GPC alone need not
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
    (eq:switch_condition); ``std_gate``: largest GP predictive std (input units) the GPC may act with
    (``inf``: no gate); ``d_ahead``: the closest predicted robot–obstacle distance (m) the GPC may
    drive into, for the look-ahead on ``distance``."""

    gp: Controller
    mpc: tuple
    mu_m: Array
    sigma_m: Array
    alpha: Array
    std_gate: Array
    d_ahead: Array = 0.0


class ShadowParams(NamedTuple):
    """``gp``: the driving :class:`~gpcjax.controller.Controller`; ``mpc``: (robot, cost) of the labelling MPC."""

    gp: Controller
    mpc: tuple


def follow(mp: mpc.MPCParams, state: mpc.MPCState, tau_g: Array) -> mpc.MPCState:
    """The MPC's state after a step the GPC drove with ``tau_g`` (nu,): its warm start follows the
    applied input, not its own solution."""
    return state._replace(U=mpc.shift(state.U).at[0].set(tau_g / mp.tau_max), u_prev=tau_g / mp.tau_max)


def _both(p, mpc_pol: Policy, mp: mpc.MPCParams, state, obs, with_variance: bool = True):
    """The GPC's and the MPC's decisions at ``obs``, and the MPC state after each: while the GPC
    drives, the MPC's warm start follows the applied input (:func:`follow`)."""
    tau_g, var = _decide(p.gp, obs, with_variance)
    tau_m, state_m, _ = mpc_pol.apply(p.mpc, state, obs)
    return tau_g, var, tau_m, follow(mp, state, tau_g), state_m


@cache
def supervisor_policy(mp: mpc.MPCParams, lookahead: int = 0, lookahead_cost: str = "running") -> Policy:
    """The switching supervisor over the MPC and the GPC; info: ``use_gpc``, ``c_g``, ``var``,
    ``tau_mpc``. ``lookahead > 0``: the rule applies to the largest of ``C_g`` and the
    ``lookahead_cost`` costs (:data:`LOOKAHEAD_COSTS`) of the GPC's predicted rollout over that
    many steps (:func:`predicted_costs`; info adds ``c_ahead``) or, with ``lookahead_cost="distance"``,
    the paper's rule on ``C_g`` holds and the predicted rollout keeps at least ``d_ahead`` from the
    obstacle (info adds ``closest_ahead``, the closest predicted distance); 0 is the paper's rule on
    ``C_g`` alone."""
    _check_lookahead_cost(lookahead_cost)
    mpc_pol = mpc.mpc_policy(mp)

    def init(p: SupervisorParams, obs):
        return mpc_pol.init(p.mpc, obs)

    def apply(p: SupervisorParams, state, obs):
        c_g = p.mpc[1].running(p.mpc[0].planar_state(obs.x), obs.ref[0], obs.obstacle[:2])  # eq:cg
        extra = {}
        c_rule, clear = c_g, jnp.asarray(True)
        if lookahead > 0 and lookahead_cost == "distance":
            extra["closest_ahead"] = closest = jnp.min(predicted_costs(p, mp, obs, lookahead, lookahead_cost))
            clear = closest >= p.d_ahead
        elif lookahead > 0:
            ahead = predicted_costs(p, mp, obs, lookahead, lookahead_cost)
            c_rule = extra["c_ahead"] = jnp.maximum(c_g, jnp.max(ahead))
        tau_g, var, tau_m, state_g, state_m = _both(p, mpc_pol, mp, state, obs)
        use_gpc = (c_rule < p.mu_m - p.alpha * p.sigma_m) & clear & (jnp.sqrt(jnp.max(var)) <= p.std_gate)
        tau = jnp.where(use_gpc, tau_g, tau_m)
        new = jax.tree.map(lambda a, b: jnp.where(use_gpc, a, b), state_g, state_m)
        return tau, new, {"use_gpc": use_gpc, "c_g": c_g, "var": var, "tau_mpc": tau_m, **extra}

    return Policy(init=init, apply=apply)


def _check_lookahead_cost(which: str) -> None:
    if which not in LOOKAHEAD_COSTS:
        raise ValueError(f"gpc.lookahead_cost: must be one of {list(LOOKAHEAD_COSTS)}, got {which!r}")


def predicted_costs(
    p: SupervisorParams, mp: mpc.MPCParams, obs: Observation, steps: int, which: str = "running"
) -> Array:
    """Costs (steps,) of the GPC rolled out ``steps`` steps from ``obs`` with the prediction
    model: the GPC decides at each predicted state (mean only) on the reference preview from
    there and the obstacle predicted at constant velocity (``eq:pred``, delay δ). ``which``
    (:data:`LOOKAHEAD_COSTS`): the ``running`` cost ``J_x + J_c`` of each predicted state, its
    ``collision`` term ``J_c`` alone, or the robot–obstacle ``distance`` (m) there. Preview rows
    past the observed ones repeat the last (the
    scenario's padding does the same)."""
    _check_lookahead_cost(which)
    robot, cost = p.mpc
    P = p.gp.spec.max_preview
    ref = jnp.concatenate([obs.ref, jnp.repeat(obs.ref[-1:], steps + 1, axis=0)])
    k = jnp.arange(steps + 1) * mp.dt + mp.delta
    pos = obstacle_at(obs.obstacle, k[:, None])  # (steps+1, 2)

    def body(x, i):
        rows = jax.lax.dynamic_slice_in_dim(ref, i, P + 1)
        ob = jnp.concatenate([pos[i], obs.obstacle[2:4]])
        tau, _ = controller.decide(p.gp, x, rows, ob, False)
        xn = robot.step(x, tau, mp.dt)
        if which == "collision":
            return xn, cost.collision(robot.planar_state(xn), pos[i + 1])
        if which == "distance":
            return xn, jnp.linalg.norm(xn[:2] - pos[i + 1])
        return xn, cost.running(robot.planar_state(xn), ref[i + 1], pos[i + 1])

    return jax.lax.scan(body, obs.x, jnp.arange(steps))[1]


def lookahead_supervisor_policy(mp: mpc.MPCParams, steps: int, cost: str = "running") -> Policy:
    """The switching rule over the GPC's predicted future: the GPC is in control while the running
    cost now (``eq:cg``) and the ``cost`` (:data:`LOOKAHEAD_COSTS`) at every one of the next
    ``steps`` predicted states (:func:`predicted_costs`) stay below ``μ_m − α σ_m`` (and the
    variance gate holds); :func:`supervisor_policy` with ``lookahead=steps``."""
    if steps < 1:
        raise ValueError(f"gpc.lookahead: the look-ahead supervisor needs >= 1 step, got {steps}")
    return supervisor_policy(mp, steps, cost)


@cache
def lookahead_check_policy(mp: mpc.MPCParams, steps: int, cost: str = "running") -> Policy:
    """The look-ahead supervisor's cost on a GPC step, for timing: the GPC decides (mean + the
    configured variance, for the gate) and checks its predicted future; ``params``: a
    :class:`SupervisorParams`; info: ``c_ahead``."""

    def init(p, obs):
        return ()

    def apply(p: SupervisorParams, state, obs):
        tau, _ = _decide(p.gp, obs)
        return tau, state, {"c_ahead": jnp.max(predicted_costs(p, mp, obs, steps, cost))}

    return Policy(init=init, apply=apply)


@cache
def shadow_policy(mp: mpc.MPCParams) -> Policy:
    """The GPC drives while the MPC decides in its shadow at every state the GPC visits — the
    expert labels of on-policy data aggregation (DAgger). ``params``: a :class:`ShadowParams`;
    info: ``tau_mpc`` (nu,). The GPC computes no variance here (no one uses it)."""
    mpc_pol = mpc.mpc_policy(mp)

    def init(p: ShadowParams, obs):
        return mpc_pol.init(p.mpc, obs)

    def apply(p: ShadowParams, state, obs):
        tau_g, _, tau_m, state_g, _ = _both(p, mpc_pol, mp, state, obs, False)
        return tau_g, state_g, {"tau_mpc": tau_m}

    return Policy(init=init, apply=apply)


def shadow_states(mp: mpc.MPCParams, mpc_params: tuple, obs0: Observation, tau_g: Array) -> mpc.MPCState:
    """The MPC's state before each step (leading axis T) of :func:`shadow_policy` along one
    closed loop the GPC drove with the decisions ``tau_g`` (T, nu), from its first observation
    ``obs0``: the shadow's MPC never warm-starts from its own solutions (:func:`follow`), so the
    state at step t depends on the GPC's decisions before t only."""
    mpc_pol = mpc.mpc_policy(mp)

    def body(state, g):
        return follow(mp, state, g), state

    return jax.lax.scan(body, mpc_pol.init(mpc_params, obs0), tau_g)[1]


def shadow_labels(mp: mpc.MPCParams, mpc_params: tuple, obs: Observation, states: mpc.MPCState) -> Array:
    """The labels (K, nu) :func:`shadow_policy`'s MPC gives at K visited states at once: ``obs`` and
    ``states`` (:func:`shadow_states`) batched over the instances, each solved as the shadow solves
    it (``mpc_policy.apply`` from that state), in one ``vmap``: no time scan."""
    mpc_pol = mpc.mpc_policy(mp)
    return jax.vmap(lambda o, s: mpc_pol.apply(mpc_params, s, o)[0])(obs, states)
