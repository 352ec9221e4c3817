"""Evaluating a trained GPC on held-out environments: the closed loops against the MPC's (the GPC
alone, the supervisors, the GPC through the safety filter) and the per-step decision times."""

from __future__ import annotations

from typing import Any

import numpy as np

from gpcjax import calibration, controller, dataset, features, gpc, mpc, scenarios
from gpcjax.experiments.clock import stage
from gpcjax.experiments.loops import (
    closed_loops,
    filtered_decide,
    make_controller,
    prefixed,
    row,
    sim_params,
    versus_mpc,
)
from gpcjax.experiments.timing import time_decider, time_policy
from gpcjax.experiments.training import gp_accuracy, split_rows, train_gpc
from gpcjax.gp import fit as gpfit
from gpcjax.gpc import GPCParams

RATIO = ("total_cost", "cost_ratio_median", "cost_ratio_p90", "collisions")  # the supervisors' keys


def held_out_calibration(mu, var, Y, near) -> dict[str, float]:
    """The GP's predictive calibration on held-out labels ``Y`` (n, 2) under the predictive ``mu``,
    ``var`` (n, 2) (:mod:`gpcjax.calibration`): the ±σ / ±2σ coverage over all states and per class
    (``near`` (n,): encounter states), ``test_coverage_…``, and the mean Gaussian negative log
    density per class, ``test_nll_<class>``. A class with no state has no key."""
    out = calibration.coverage(mu, var, Y, near)
    out.update({f"test_nll_{k}": v for k, v in calibration.gaussian_nll(mu, var, Y, near).items()})
    return out


def timing_runs(
    rp,
    model: gpfit.GPModel,
    feat: features.FeatureSpec,
    envs: list[scenarios.Envs],
    n: int,
    gp_params=None,
    sup_params: gpc.SupervisorParams | None = None,
) -> dict[str, np.ndarray]:
    """Per-step decision times (ms) over ``n`` steps of each environment in ``envs`` (unbatched
    rows), one environment at a time: ``{"mpc", "gpc", "gpc_var"}``, each (k n,). ``gpc`` is the GPC
    alone (mean only: it uses no variance); ``gpc_var`` adds the variance by the configured path
    (``gpc.variance``), as the supervisor's gate needs it. With ``sup_params`` and
    ``gp_params.lookahead > 0`` also ``lookahead``: a GPC step of the look-ahead supervisor (decision,
    variance and the predicted rollout); with ``gp_params.barrier`` ``barrier``: the mean-only
    decision through the barrier filter (:func:`filtered_decide`)."""
    spm = sim_params(rp, feat)
    ctrl = make_controller(rp, model, feat, gp_params)
    mpol = mpc.mpc_policy(rp.mpc)
    t_m = time_policy(mpol, (rp.robot, rp.cost), envs, rp.robot, spm, n)[0]
    # the GPC as deployed: one compiled decision per step, the controller's arrays baked in
    dec_g = controller.compile_decide(ctrl, False, spm.preview + 1)
    dec_v = controller.compile_decide(ctrl, True, spm.preview + 1)
    t_g = time_decider(dec_g, envs, rp.robot, spm, n)[0]
    t_v = time_decider(dec_v, envs, rp.robot, spm, n)[0]
    out = {"mpc": t_m, "gpc": t_g, "gpc_var": t_v}
    if sup_params is not None and gp_params is not None and gp_params.lookahead > 0:
        pol = gpc.lookahead_check_policy(rp.mpc, gp_params.lookahead, gp_params.lookahead_cost)
        out["lookahead"] = time_policy(pol, sup_params, envs, rp.robot, spm, n)[0]
    if gp_params is not None and gp_params.barrier:
        dec_b = filtered_decide(rp, ctrl, gp_params, spm.preview + 1)
        out["barrier"] = time_decider(dec_b, envs, rp.robot, spm, n)[0]
    return out


def closed_loop_metrics(runs: dict[str, Any], mpc_cost: np.ndarray, gp_params: GPCParams, log=print) -> dict:
    """The ``closed_loop`` metrics of :func:`gpcjax.experiments.loops.closed_loops`' ``runs`` against
    the MPC's total costs ``mpc_cost`` (E,) on the same environments (:func:`versus_mpc` for each
    controller)."""
    g = versus_mpc(runs["gpc"], mpc_cost)
    share = float(np.mean(runs["share"]))
    cl = {
        "gpc_total_cost": g["total_cost"],
        "cost_ratio_median": g["cost_ratio_median"],
        "cost_ratio_p90": g["cost_ratio_p90"],
        "gpc_collisions": g["collisions"],
        "supervisor_alpha": float(runs["sup_params"].alpha),
        "supervised_gpc_share": share,
        **prefixed(versus_mpc(runs["sup"], mpc_cost), "supervised", RATIO),
        "gpc_min_obstacle_distance": g["min_obstacle_distance"],
    }
    if "look" in runs:
        cl.update(
            lookahead_steps=int(gp_params.lookahead),
            lookahead_checks=gp_params.lookahead_cost,
            lookahead_gpc_share=float(np.mean(runs["look_share"])),
            **prefixed(versus_mpc(runs["look"], mpc_cost), "lookahead", RATIO),
        )
        log(
            f"look-ahead supervisor ({gp_params.lookahead} steps, {gp_params.lookahead_cost} cost): "
            f"GPC share {cl['lookahead_gpc_share']:.2f}, "
            f"ratio median {cl['lookahead_cost_ratio_median']:.3f}, collisions {cl['lookahead_collisions']}"
        )
    if "bar" in runs:
        bp = runs["bar_params"]
        cl.update(
            barrier_radius=float(bp.radius),
            barrier_offset=float(bp.offset),
            barrier_gamma=float(bp.gamma),
            barrier_active_share=float(np.mean(runs["bar_active"])),
            **prefixed(versus_mpc(runs["bar"], mpc_cost), "barrier", (*RATIO, "min_obstacle_distance")),
        )
        log(
            f"GPC + barrier filter (R {bp.radius:g} m, l {bp.offset:g} m, γ {bp.gamma:g}/s): active on "
            f"{cl['barrier_active_share']:.3f} of the steps, ratio median {cl['barrier_cost_ratio_median']:.3f}, "
            f"p90 {cl['barrier_cost_ratio_p90']:.3f}, collisions {cl['barrier_collisions']}, "
            f"closest {cl['barrier_min_obstacle_distance']:.3f} m"
        )
    log(
        f"closed loop on {len(mpc_cost)} held-out envs: GPC/MPC cost ratio median {cl['cost_ratio_median']:.3f}, "
        f"p90 {cl['cost_ratio_p90']:.3f}, "
        f"GPC collisions {cl['gpc_collisions']}; supervisor (α = {cl['supervisor_alpha']:.3g}): GPC share {share:.2f}, "
        f"ratio median {cl['supervised_cost_ratio_median']:.3f}, collisions {cl['supervised_collisions']}"
    )
    return cl


def timing_metrics(ts: dict[str, np.ndarray], gpc_share: float, cl: dict, variance: str, log=print) -> dict:
    """The ``timing`` metrics of :func:`timing_runs`' per-step times ``ts`` (ms); ``gpc_share``: the
    supervisor's share of GPC steps, ``cl``: the closed-loop metrics (the look-ahead's share)."""
    t_m, t_g, t_v = ts["mpc"], ts["gpc"], ts["gpc_var"]
    timing = {
        "mpc_step_ms_mean": float(t_m.mean()),
        "mpc_step_ms_std": float(t_m.std()),
        "gpc_step_ms_mean": float(t_g.mean()),
        "gpc_step_ms_std": float(t_g.std()),
        "gpc_variance_step_ms_mean": float(t_v.mean()),
        "gpc_variance_step_ms_std": float(t_v.std()),
        "speedup_mean": float(t_m.mean() / t_g.mean()),
        "steps_timed_per_controller": int(t_m.size),
        "supervisor_saved_ms_per_step_est": float(gpc_share * (t_m.mean() - t_g.mean())),
    }
    if "lookahead" in ts and "lookahead_gpc_share" in cl:
        t_l = ts["lookahead"]
        s_l = cl["lookahead_gpc_share"]
        timing["lookahead_gpc_step_ms_mean"] = float(t_l.mean())
        timing["lookahead_gpc_step_ms_std"] = float(t_l.std())
        # every step pays the look-ahead; the MPC solves only on the (1 - share) steps it decides
        timing["lookahead_saved_ms_per_step_est"] = float(t_m.mean() - t_l.mean() - (1 - s_l) * t_m.mean())
    if "barrier" in ts:
        timing["barrier_gpc_step_ms_mean"] = float(ts["barrier"].mean())
        timing["barrier_gpc_step_ms_std"] = float(ts["barrier"].std())
    log(
        f"timing ({t_m.size} steps each, one env at a time): MPC {timing['mpc_step_ms_mean']:.2f} ± "
        f"{timing['mpc_step_ms_std']:.2f} ms, GPC {timing['gpc_step_ms_mean']:.3f} ± "
        f"{timing['gpc_step_ms_std']:.3f} ms (with {variance} variance "
        f"{timing['gpc_variance_step_ms_mean']:.3f} ms), speedup {timing['speedup_mean']:.1f}x"
    )
    return timing


def evaluate(
    rp,
    ds: dataset.Dataset,
    envs_all: scenarios.Envs,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    dataset_key: str,
    split: str | None = None,
    with_timing: bool = True,
    log=print,
) -> dict[str, Any]:
    """The held-out experiment of the default pipeline (split ``split``, default
    ``gp_params.split``), with per-step timing unless ``with_timing`` is False. Returns the metrics
    sections ``gp``, ``closed_loop`` (and ``timing``) and arrays for figures."""
    sp = rp.scenario
    split = split or gp_params.split
    train, test = split_rows(ds, sp, split, gp_params.test_fraction, rp.seed)
    Xte, Yte = dataset.training_arrays(ds, feat, test)
    log(
        f"GP: {fit_cfg.kind}/{fit_cfg.kernel} on the MPC data of {len(train)} environments; "
        f"{len(test)} held out ({split} split)"
    )
    model, gp_metrics = train_gpc(rp, ds, envs_all, train, fit_cfg, feat, gp_params, dataset_key, log)  # staged inside
    acc = gp_accuracy(model, Xte, Yte)
    mu, _, var = (np.asarray(a) for a in gpfit.predict(model, Xte))
    near = calibration.encounter_mask(ds.x[test], ds.obstacle[test]).ravel()
    gp_metrics.update(acc, **held_out_calibration(mu, var, Yte, near))
    log(
        f"GP held-out: NRMSE {acc['test_nrmse']:.3f}, ±σ / ±2σ coverage {gp_metrics['test_coverage_1sigma']:.3f} / "
        f"{acc['test_coverage_2sigma']:.3f} (Gaussian: 0.683 / 0.954)"
    )

    test_envs = scenarios.take(envs_all, test)
    with stage("closed_loops"):
        runs = closed_loops(rp, model, ds.cost[train], test_envs, feat, gp_params)
    mpc_cost = ds.total_cost[test]
    cl = {
        "split": split,
        "test_envs": int(len(test)),
        "mpc_total_cost": float(mpc_cost.sum()),
        "mpc_collisions": int(ds.collision[test].sum()),
        **closed_loop_metrics(runs, mpc_cost, gp_params, log),
    }
    out = {"gp": gp_metrics, "closed_loop": cl, "model": model, "test": test, "train": train}
    out.update(rec_gpc=runs["rec_gpc"], rec_sup=runs["rec_sup"], ratio=runs["gpc"]["total_cost"] / mpc_cost)
    out["ratio_sup"] = runs["sup"]["total_cost"] / mpc_cost
    if not with_timing or gp_params.timing_envs == 0:  # gpc.timing_envs=0: no timing section
        return out
    # per-step compute, one environment at a time, as a user would run each controller
    k = min(gp_params.timing_envs, len(test))
    n = min(gp_params.timing_steps, sp.n_steps)
    with stage("timing"):
        ts = timing_runs(rp, model, feat, [row(test_envs, i) for i in range(k)], n, gp_params, runs["sup_params"])
    timing = timing_metrics(ts, float(np.mean(runs["share"])), cl, gp_params.variance, log)
    out.update(timing=timing, t_mpc=ts["mpc"], t_gpc=ts["gpc"])
    return out
