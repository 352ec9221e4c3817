"""Train the GP on the MPC data of some environments, then run MPC, GPC and the supervisor in
closed loop on held-out ones; per-step compute timed as a user would run each controller."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gpcjax import dataset, features, gpc, mpc, scenarios, sim
from gpcjax.gp import fit as gpfit


@dataclass(frozen=True)
class GPCParams:
    """``gpc`` config group: switching rule, split, timing."""

    alpha: float = 0.0
    std_gate: float | None = None
    split: str = "env"
    test_fraction: float = 0.2
    timing_envs: int = 3
    timing_steps: int = 100


def split_rows(ds: dataset.Dataset, sp: scenarios.ScenarioParams, how: str, test_fraction: float, seed: int):
    """(train rows, test rows) of ``ds``: by environment, or by robot trajectory (no test
    reference curve appears in training)."""
    rng = np.random.default_rng(seed)
    rows = np.arange(ds.n_envs)
    if how == "env":
        n_test = max(1, int(round(test_fraction * ds.n_envs)))
        test = np.sort(rng.choice(rows, n_test, replace=False))
    elif how == "trajectory":
        robot_traj = np.array([scenarios.env_pairs(len(sp.trajectories))[int(e)][0] for e in ds.env_id])
        trajs = np.unique(robot_traj)
        n_test = max(1, int(round(test_fraction * len(trajs))))
        held = rng.choice(trajs, n_test, replace=False)
        test = rows[np.isin(robot_traj, held)]
    else:
        raise ValueError(f"gpc.split: must be 'env' or 'trajectory', got {how!r}")
    train = np.setdiff1d(rows, test)
    if train.size == 0:
        raise ValueError("gpc.test_fraction leaves no training environment")
    return train, test


def gp_accuracy(model: gpfit.GPModel, X: np.ndarray, Y: np.ndarray) -> dict[str, float]:
    """Held-out normalised RMSE of the torques (mean over both) and the ±2σ coverage."""
    mu, _, var = (np.asarray(a) for a in gpfit.predict(model, X))
    nrmse = np.sqrt(np.mean((mu - Y) ** 2, axis=0)) / np.maximum(Y.std(axis=0), 1e-12)
    cover = np.mean(np.abs(mu - Y) <= 2 * np.sqrt(var))
    return {"test_nrmse": float(nrmse.mean()), "test_coverage_2sigma": float(cover)}


def time_policy(policy: sim.Policy, params: Any, env: scenarios.Envs, robot, cost, sp: sim.SimParams, n: int):
    """Per-step wall times (ms, (n,)) of ``policy`` on ONE environment, stepped from Python as a
    controller would run: a jitted decision + dynamics step, waited on each step. Compile time
    (the first call) is excluded and returned apart."""

    @jax.jit
    def step(params, carry):
        c, rows = sim._chunk_one(policy, params, env, robot, cost, sp, carry, 1)
        return c, rows.tau

    carry = sim._init_one(policy, params, env, sp)
    t0 = time.perf_counter()
    jax.block_until_ready(step(params, carry))
    compile_s = time.perf_counter() - t0
    out = []
    for _ in range(n):
        t = time.perf_counter()
        carry, tau = step(params, carry)
        jax.block_until_ready(tau)
        out.append(1000 * (time.perf_counter() - t))
    return np.asarray(out), compile_s


def row(envs: scenarios.Envs, i: int) -> scenarios.Envs:
    return jax.tree.map(lambda a: a[i], envs)


def evaluate(
    rp,
    ds: dataset.Dataset,
    envs_all: scenarios.Envs,
    fit_cfg: gpfit.FitConfig,
    feat: features.FeatureSpec,
    gp_params: GPCParams,
    log=print,
) -> dict[str, Any]:
    """The held-out experiment of the default pipeline. Returns metrics and arrays for figures."""
    sp = rp.scenario
    train, test = split_rows(ds, sp, gp_params.split, gp_params.test_fraction, rp.seed)
    Xtr, Ytr = dataset.training_arrays(ds, feat, train)
    Xte, Yte = dataset.training_arrays(ds, feat, test)
    log(
        f"GP: {fit_cfg.kind}/{fit_cfg.kernel} on {len(Xtr)} points from {len(train)} environments; "
        f"{len(test)} held out ({gp_params.split} split)"
    )
    model, rep = gpfit.fit(Xtr, Ytr, fit_cfg)
    acc = gp_accuracy(model, Xte, Yte)
    gp_metrics = {
        "kind": fit_cfg.kind,
        "kernel": fit_cfg.kernel,
        "n_train": int(rep.n_train),
        "n_hyper": int(rep.n_hyper),
        "seconds": float(rep.seconds),
        **acc,
    }
    if fit_cfg.kind == "sgpr":
        gp_metrics["n_inducing"] = int(fit_cfg.n_inducing)
    log(f"GP held-out: NRMSE {acc['test_nrmse']:.3f}, ±2σ coverage {acc['test_coverage_2sigma']:.3f}")

    # closed loops on the held-out environments
    test_envs = jax.tree.map(lambda a: a[jnp.asarray(test)], envs_all)
    spm = sim.SimParams(
        dt=sp.dt, n_steps=sp.n_steps, preview=max(rp.mpc.horizon, feat.max_preview), tau_max=rp.mpc.tau_max
    )
    gpol = gpc.gpc_policy(feat, rp.mpc.tau_max)
    rec_g = sim.rollout(gpol, model, test_envs, rp.robot, rp.cost, spm)
    s_g = {k: np.asarray(v) for k, v in sim.summarize(rec_g, sp.collision_radius).items()}
    mpc_cost = ds.total_cost[test]
    ratio = s_g["total_cost"] / mpc_cost
    costs_tr = ds.cost[train].ravel()
    sup_p = gpc.SupervisorParams(
        gp=model,
        mpc=(rp.robot, rp.cost),
        mu_m=jnp.asarray(costs_tr.mean()),
        sigma_m=jnp.asarray(costs_tr.std()),
        alpha=jnp.asarray(gp_params.alpha),
        std_gate=jnp.asarray(np.inf if gp_params.std_gate is None else gp_params.std_gate),
    )
    spol = gpc.supervisor_policy(feat, rp.mpc)
    rec_s = sim.rollout(spol, sup_p, test_envs, rp.robot, rp.cost, spm)
    s_s = {k: np.asarray(v) for k, v in sim.summarize(rec_s, sp.collision_radius).items()}
    share = float(np.mean(np.asarray(rec_s.info["use_gpc"])))
    cl = {
        "test_envs": int(len(test)),
        "mpc_total_cost": float(mpc_cost.sum()),
        "gpc_total_cost": float(s_g["total_cost"].sum()),
        "cost_ratio_median": float(np.median(ratio)),
        "gpc_collisions": int(s_g["collision"].sum()),
        "mpc_collisions": int(ds.collision[test].sum()),
        "supervised_gpc_share": share,
        "supervised_total_cost": float(s_s["total_cost"].sum()),
        "supervised_cost_ratio_median": float(np.median(s_s["total_cost"] / mpc_cost)),
        "supervised_collisions": int(s_s["collision"].sum()),
        "gpc_min_obstacle_distance": float(s_g["min_obstacle_distance"].min()),
    }
    log(
        f"closed loop on {len(test)} held-out envs: GPC/MPC cost ratio median {cl['cost_ratio_median']:.3f}, "
        f"GPC collisions {cl['gpc_collisions']}; supervisor: GPC share {share:.2f}, "
        f"ratio median {cl['supervised_cost_ratio_median']:.3f}, collisions {cl['supervised_collisions']}"
    )

    # per-step compute, one environment at a time, as a user would run each controller
    k = min(gp_params.timing_envs, len(test))
    n = min(gp_params.timing_steps, sp.n_steps)
    mpol = mpc.mpc_policy(rp.mpc)
    t_m, t_g = [], []
    for i in range(k):
        e = row(test_envs, i)
        t_m.append(time_policy(mpol, (rp.robot, rp.cost), e, rp.robot, rp.cost, spm, n)[0])
        t_g.append(time_policy(gpol, model, e, rp.robot, rp.cost, spm, n)[0])
    t_m, t_g = np.concatenate(t_m), np.concatenate(t_g)
    timing = {
        "mpc_step_ms_mean": float(t_m.mean()),
        "mpc_step_ms_std": float(t_m.std()),
        "gpc_step_ms_mean": float(t_g.mean()),
        "gpc_step_ms_std": float(t_g.std()),
        "speedup_mean": float(t_m.mean() / t_g.mean()),
        "steps_timed_per_controller": int(t_m.size),
        "supervisor_saved_ms_per_step_est": float(share * (t_m.mean() - t_g.mean())),
    }
    log(
        f"timing ({t_m.size} steps each, one env at a time): MPC {timing['mpc_step_ms_mean']:.2f} ± "
        f"{timing['mpc_step_ms_std']:.2f} ms, GPC {timing['gpc_step_ms_mean']:.3f} ± "
        f"{timing['gpc_step_ms_std']:.3f} ms, "
        f"speedup {timing['speedup_mean']:.1f}x"
    )
    return {
        "gp": gp_metrics,
        "closed_loop": cl,
        "timing": timing,
        "model": model,
        "test": test,
        "train": train,
        "rec_gpc": rec_g,
        "rec_sup": rec_s,
        "t_mpc": t_m,
        "t_gpc": t_g,
        "ratio": ratio,
    }
