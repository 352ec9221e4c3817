"""Closed loops of a fitted GP: the deployable controller, the simulator settings, the GPC alone,
the MPC→GPC supervisors and the GPC through the safety filter, batched over environments, and the
one summary of a closed loop against the MPC's."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import barrier, controller, features, gpc, scenarios, sim
from gpcjax.gp import fit as gpfit
from gpcjax.gpc import GPCParams


def make_controller(rp, model: gpfit.GPModel, feat: features.FeatureSpec, gp_params=None) -> controller.Controller:
    """The deployable controller of ``model``: its features, the run's torque bound and the
    configured variance path (``gpc.variance``; exact without ``gp_params``)."""
    variance, rank = ("exact", 32) if gp_params is None else (gp_params.variance, gp_params.variance_rank)
    return controller.from_model(model, feat, rp.tau_max, variance, rank)


def sim_params(rp, feat: features.FeatureSpec, n_steps: int | None = None) -> sim.SimParams:
    """Closed-loop settings for the MPC, the GPC and the supervisor alike."""
    sp = rp.scenario
    return sim.SimParams(
        dt=sp.dt,
        n_steps=n_steps or sp.n_steps,
        preview=max(rp.mpc.horizon, feat.max_preview),
        tau_max=rp.mpc.tau_max,
    )


def supervisor_params(rp, ctrl: controller.Controller, train_costs, gp_params: GPCParams) -> gpc.SupervisorParams:
    """The supervisors' parameters for ``ctrl``: μ_m, σ_m of the MPC's training running costs
    ``train_costs`` (any shape), α of ``gp_params`` (:func:`gpcjax.gpc.switch_alpha`) and its
    variance gate (none: ``inf``); ``gpc.lookahead_distance`` for the look-ahead on distance."""
    c = np.asarray(train_costs).ravel()
    return gpc.SupervisorParams(
        gp=ctrl,
        mpc=(rp.robot, rp.cost),
        mu_m=jnp.asarray(c.mean()),
        sigma_m=jnp.asarray(c.std()),
        alpha=jnp.asarray(gpc.switch_alpha(gp_params, c)),
        std_gate=jnp.asarray(np.inf if gp_params.std_gate is None else gp_params.std_gate),
        d_ahead=jnp.asarray(gp_params.lookahead_distance),
    )


def barrier_params(rp, gp_params: GPCParams) -> barrier.BarrierParams:
    """The safety filter's settings: ``gpc.barrier_*``, the radius defaulting to the cost's ``r_th``."""
    R = rp.cost.r_th if gp_params.barrier_radius is None else gp_params.barrier_radius
    if gp_params.barrier_offset >= R:
        raise ValueError(f"gpc.barrier_offset: {gp_params.barrier_offset} must be below the barrier radius {R}")
    return barrier.BarrierParams(radius=R, offset=gp_params.barrier_offset, gamma=gp_params.barrier_gamma)


def filtered_decide(rp, ctrl: controller.Controller, gp_params: GPCParams, ref_rows: int, packed: bool = False):
    """The GPC's mean-only decision through the barrier filter, compiled as one call
    (:func:`gpcjax.controller.compile_decide` with :func:`gpcjax.barrier.torque_filter`)."""
    safety = barrier.torque_filter(barrier_params(rp, gp_params), rp.robot, ctrl.tau_max)
    return controller.compile_decide(ctrl, False, ref_rows, packed, safety)


def closed_loops(
    rp,
    model: gpfit.GPModel,
    train_costs: np.ndarray,
    envs: scenarios.Envs,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    n_steps: int | None = None,
    supervised: bool = True,
    lookahead: bool = True,
    filtered: bool = True,
) -> dict[str, Any]:
    """The GPC alone and the MPC→GPC supervisor in closed loop on every environment of ``envs``.

    ``train_costs``: the MPC's running costs in the training data (their mean and standard
    deviation are μ_m, σ_m of ``eq:switch_condition``). Returns the two batched records
    (``rec_gpc``, ``rec_sup``), their per-environment summaries (``gpc``, ``sup``: numpy dicts of
    :func:`gpcjax.sim.summarize`) and ``share`` (E,), the fraction of steps under GPC; with
    ``gp_params.lookahead > 0`` and ``lookahead`` also the look-ahead supervisor's (``look``,
    ``look_share``); with ``gp_params.barrier`` and ``filtered`` the GPC through the safety filter of
    :mod:`gpcjax.barrier` (``bar``, ``bar_active`` (E,): the fraction of steps it changed the
    torque, and ``bar_params``, its settings). ``supervised=False``: the GPC alone (``rec_gpc``,
    ``gpc``) and nothing else — an experiment that reports no supervisor compiles none.
    """
    spm = sim_params(rp, feat, n_steps)
    ctrl = make_controller(rp, model, feat, gp_params)
    rec_g = sim.rollout(gpc.gpc_policy(), ctrl, envs, rp.robot, rp.cost, spm)
    r = rp.scenario.collision_radius
    if not supervised:
        return {"rec_gpc": rec_g, "gpc": {k: np.asarray(v) for k, v in sim.summarize(rec_g, r).items()}}
    sup_p = supervisor_params(rp, ctrl, train_costs, gp_params)
    look = lookahead and gp_params.lookahead > 0
    if look and gp_params.lookahead_cost == "distance":
        # the paper's rule is the look-ahead on distance that asks for no clearance (d_ahead = -inf):
        # one compiled program (an MPC inside) serves both supervisors
        pol_l = gpc.lookahead_supervisor_policy(rp.mpc, gp_params.lookahead, gp_params.lookahead_cost)
        rec_s = sim.rollout(pol_l, sup_p._replace(d_ahead=jnp.asarray(-np.inf)), envs, rp.robot, rp.cost, spm)
    else:
        rec_s = sim.rollout(gpc.supervisor_policy(rp.mpc), sup_p, envs, rp.robot, rp.cost, spm)
    out = {
        "rec_gpc": rec_g,
        "rec_sup": rec_s,
        "gpc": {k: np.asarray(v) for k, v in sim.summarize(rec_g, r).items()},
        "sup": {k: np.asarray(v) for k, v in sim.summarize(rec_s, r).items()},
        "share": np.asarray(rec_s.info["use_gpc"]).mean(axis=1),
        "sup_params": sup_p,
    }
    if look:
        pol = gpc.lookahead_supervisor_policy(rp.mpc, gp_params.lookahead, gp_params.lookahead_cost)
        rec_l = sim.rollout(pol, sup_p, envs, rp.robot, rp.cost, spm)
        out["look"] = {k: np.asarray(v) for k, v in sim.summarize(rec_l, r).items()}
        out["look_share"] = np.asarray(rec_l.info["use_gpc"]).mean(axis=1)
    if filtered and gp_params.barrier:
        out["bar_params"] = bp = barrier_params(rp, gp_params)
        pol = barrier.filtered_policy(gpc.gpc_policy(False), rp.robot, bp, ctrl.tau_max)
        rec_b = sim.rollout(pol, ctrl, envs, rp.robot, rp.cost, spm)
        out["bar"] = {k: np.asarray(v) for k, v in sim.summarize(rec_b, r).items()}
        out["bar_active"] = np.asarray(rec_b.info["barrier_active"]).mean(axis=1)
    return out


def versus_mpc(summary: dict[str, np.ndarray], mpc_total_cost: np.ndarray) -> dict[str, float | int]:
    """A closed loop's per-environment ``summary`` (:func:`gpcjax.sim.summarize`) against the MPC's
    total costs on the same environments (E,): ``total_cost`` (sum), the median and 90th percentile
    of the per-environment cost ratio, ``collisions`` and, where the summary has the distances, the
    closest approach over all environments, ``min_obstacle_distance``. The one summary of a controller
    against the MPC: the pipeline's metrics and the paper experiments' are built from it."""
    ratio = np.asarray(summary["total_cost"]) / mpc_total_cost
    out = {
        "total_cost": float(np.asarray(summary["total_cost"]).sum()),
        "cost_ratio_median": float(np.median(ratio)),
        "cost_ratio_p90": float(np.percentile(ratio, 90)),
        "collisions": int(np.sum(summary["collision"])),
    }
    if "min_obstacle_distance" in summary:
        out["min_obstacle_distance"] = float(np.asarray(summary["min_obstacle_distance"]).min())
    return out


def prefixed(s: dict[str, Any], prefix: str, keys: tuple[str, ...]) -> dict[str, Any]:
    """``{prefix_key: s[key]}`` for ``keys`` of a :func:`versus_mpc` summary."""
    return {f"{prefix}_{k}": s[k] for k in keys}


def row(envs: scenarios.Envs, i: int) -> scenarios.Envs:
    """Environment ``i`` of a batch, unbatched."""
    return jax.tree.map(lambda a: a[i], envs)
