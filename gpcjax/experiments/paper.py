"""The paper's experiments (sec. V), each an ``experiment=<name>`` config writing into its run
directory ``metrics.json`` (computed keys only), ``report.md`` and ``figures/*.png``:

* ``s1`` (Fig. s1): GP trained on the first half of one environment's MPC run; its torques
  on the second half beside the MPC's (open loop, as the paper compares them), the predictive
  spread, and the GPC in closed loop over the second half from the MPC's state at half time.
* ``s2`` (Fig. s2): trained on one environment, tested on a slightly modified copy of it
  (``scenarios.modified``; its MPC data generated and cached like any data set).
* ``s5`` (Fig. s5): trained on six environments, tested on four others (seeded choice).
* ``table3`` (Table III): closed-loop total cost of MPC and GPC in six environments, seen and
  held out by the default split, with the ratio, minimum obstacle distance and collisions.
* ``timing`` (Tables I–II): per-step decision time of MPC (ours, and the paper's SLSQP) and
  GPC, one environment at a time, and the per-scenario totals the paper tabulates.
* ``showcase`` (Figs. gpc_1, gpc_2): the GPC's paths in the paper's two showcased
  environments beside the MPC's.

``table3``, ``timing`` and ``showcase`` use the GP of the default pipeline's split (fitted once
and cached, see :func:`gpcjax.experiments.training.train_gpc`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from gpcjax import controller, dataset, mpc, plots, scenarios, slsqp
from gpcjax.config import RunParams
from gpcjax.experiments import evaluation, gpcache, loops, report, timing, training
from gpcjax.experiments.stages import SHOWCASE, build_envs, dataset_spec, dataset_stage, log
from gpcjax.gp import fit as gpfit
from gpcjax.runio import update_metrics, write_text

# --------------------------------------------------------------------------- shared pieces


def env_row(ds: dataset.Dataset, rp: RunParams, env: int | str | None) -> int:
    """Row of ``ds`` holding environment ``env`` (index or name; None: the paper's first
    showcase environment if present, else the first row)."""
    names = scenarios.env_names(rp.scenario)
    if env is None:
        env = SHOWCASE[0] if SHOWCASE[0] in names else int(ds.env_id[0])
    e = names.index(env) if isinstance(env, str) else int(env)
    rows = np.nonzero(ds.env_id == e)[0]
    if rows.size == 0:
        raise ValueError(f"experiment.env: environment {names[e]!r} is not in the data set (see scenario.envs)")
    return int(rows[0])


def small_fit(cfg: gpfit.FitConfig, n: int) -> gpfit.FitConfig:
    """The exact GP where an SGPR would have m ≥ n/2 inducing points (it buys nothing there)."""
    if cfg.kind == "sgpr" and n < 2 * cfg.n_inducing:
        return dataclasses.replace(cfg, kind="exact", hyper_subset=None, refine_steps=0)
    return cfg


def fit_rows(rp: RunParams, X, Y, cfg: gpfit.FitConfig, rows, key_rows=None):
    """The cached GP fit (:func:`gpcache.fit_gp`) on ``X, Y`` = the data set's ``rows`` with the
    run's features; ``key_rows`` names them in the cache key (default ``rows``)."""
    return gpcache.fit_gp(
        rp.cache_dir,
        dataset_spec(rp).key,
        X,
        Y,
        cfg,
        rp.features,
        rows if key_rows is None else key_rows,
        log,
        rp.refresh_cache,
    )


def open_loop(model: gpfit.GPModel, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """GP mean (n, 2) and predictive std with noise (n, 2) at the MPC's states ``X``, with the
    NRMSE / ±2σ coverage against the MPC's torques ``Y`` and the mean and max std."""
    mu, _, var = (np.asarray(a) for a in gpfit.predict(model, X))
    sd = np.sqrt(var)
    acc = training.gp_accuracy(model, X, Y)
    return mu, sd, {**acc, "std_mean": float(sd.mean()), "std_max": float(sd.max())}


def torque_figure(
    path: Path, t: np.ndarray, Y: np.ndarray, mu: np.ndarray, sd: np.ndarray, title: str, vlines=(), xlabel="time (s)"
) -> None:
    """The paper's three panels: left and right torque (MPC vs GPC, ±2σ band) and the GP's std."""
    plots.time_series(
        t,
        [
            ("τ1 (N·m)", {"MPC": Y[:, 0], "GPC": mu[:, 0]}),
            ("τ2 (N·m)", {"MPC": Y[:, 1], "GPC": mu[:, 1]}),
            ("GP predictive std (N·m)", {"τ1": sd[:, 0], "τ2": sd[:, 1]}),
        ],
        path,
        title,
        bands={(0, "GPC"): 2 * sd[:, 0], (1, "GPC"): 2 * sd[:, 1]},
        vlines=vlines,
        xlabel=xlabel,
    )


def closed_loop_rows(names: list[str], ds: dataset.Dataset, rows, runs: dict) -> list[dict[str, Any]]:
    """Per-environment comparison rows: the MPC of ``ds`` rows ``rows`` beside the GPC alone and
    the supervisor of :func:`closed_loops` output on the same environments (same order)."""
    rows = np.atleast_1d(rows)
    env_ids, mpc_cost, mpc_dmin = ds.env_id[rows], ds.total_cost[rows], ds.min_obstacle_distance[rows]
    g, s = runs["gpc"], runs["sup"]
    return [
        {
            "env": names[int(e)],
            "mpc_total_cost": float(mpc_cost[i]),
            "gpc_total_cost": float(g["total_cost"][i]),
            "cost_ratio": float(g["total_cost"][i] / mpc_cost[i]),
            "mpc_min_obstacle_distance": float(mpc_dmin[i]),
            "gpc_min_obstacle_distance": float(g["min_obstacle_distance"][i]),
            "gpc_collision": bool(g["collision"][i]),
            "supervised_total_cost": float(s["total_cost"][i]),
            "supervised_cost_ratio": float(s["total_cost"][i] / mpc_cost[i]),
            "supervised_gpc_share": float(runs["share"][i]),
            "supervised_collision": bool(s["collision"][i]),
        }
        for i, e in enumerate(env_ids)
    ]


ROW_HEADERS = [
    "environment",
    "MPC total cost",
    "GPC total cost",
    "GPC / MPC",
    "min dist MPC (m)",
    "min dist GPC (m)",
    "GPC collision",
    "supervisor cost",
    "supervisor / MPC",
    "GPC share",
]


def row_cells(r: dict) -> list:
    return [
        r["env"],
        r["mpc_total_cost"],
        r["gpc_total_cost"],
        r["cost_ratio"],
        r["mpc_min_obstacle_distance"],
        r["gpc_min_obstacle_distance"],
        r["gpc_collision"],
        r["supervised_total_cost"],
        r["supervised_cost_ratio"],
        r["supervised_gpc_share"],
    ]


def closed_loop_summary(rows: list[dict]) -> dict[str, Any]:
    """The ``closed_loop.*`` keys of docs/metrics.md over ``rows`` (:func:`closed_loop_rows`), from
    :func:`gpcjax.experiments.loops.versus_mpc` for the GPC alone and the supervisor."""

    def col(key: str) -> np.ndarray:
        return np.asarray([r[key] for r in rows])

    mpc_cost = col("mpc_total_cost")
    g, s = (
        loops.versus_mpc({"total_cost": col(f"{c}_total_cost"), "collision": col(f"{c}_collision")}, mpc_cost)
        for c in ("gpc", "supervised")
    )
    return {
        "test_envs": len(rows),
        "mpc_total_cost": float(mpc_cost.sum()),
        "gpc_total_cost": g["total_cost"],
        "cost_ratio_median": g["cost_ratio_median"],
        "cost_ratio_p90": g["cost_ratio_p90"],
        "gpc_collisions": g["collisions"],
        "supervised_gpc_share": float(np.mean(col("supervised_gpc_share"))),
        "supervised_cost_ratio_median": s["cost_ratio_median"],
        "supervised_collisions": s["collisions"],
    }


def pick(rp: RunParams, envs: scenarios.Envs, env_ids) -> scenarios.Envs:
    """The environments with ids ``env_ids`` (e.g. ``ds.env_id[rows]``) out of ``envs``."""
    return scenarios.select(envs, [int(i) for i in np.atleast_1d(env_ids)], rp.scenario)


def split_fit(rp: RunParams, ds: dataset.Dataset) -> tuple[np.ndarray, np.ndarray, gpfit.GPModel, dict]:
    """(train rows, test rows, GP, gp metrics) of the default pipeline's split: the same GPC as
    the pipeline's (DAgger included), from the cache when the pipeline ran before."""
    train, test = training.split_rows(ds, rp.scenario, rp.gpc.split, rp.gpc.test_fraction, rp.seed)
    log(f"GP: {rp.gp.kind}/{rp.gp.kernel} on {len(train)} environments ({rp.gpc.split} split)")
    model, gm = training.train_gpc(rp, ds, build_envs(rp), train, rp.gp, rp.features, rp.gpc, dataset_spec(rp).key, log)
    Xte, Yte = dataset.training_arrays(ds, rp.features, test)
    gm.update(training.gp_accuracy(model, Xte, Yte))
    return train, test, model, gm


def final_cost(ds: dataset.Dataset, r: int) -> float:
    """Running cost at the MPC run's final state (total cost minus the per-step costs)."""
    return float(ds.total_cost[r] - ds.cost[r].sum())


def write_report(run_dir: Path, title: str, lines: list[str]) -> None:
    write_text(run_dir / "report.md", "\n".join([f"# {title}", "", *lines]))


# --------------------------------------------------------------------------- experiments


def s1(rp: RunParams, run_dir: Path) -> dict:
    """Train on the first half of one environment, test on the second half (Fig. s1)."""
    ds, _ = dataset_stage(rp, run_dir, figures=False)
    names = scenarios.env_names(rp.scenario)
    r = env_row(ds, rp, rp.experiment.env)
    e, T = int(ds.env_id[r]), ds.n_steps
    h = T // 2
    feat = rp.features
    X, Y = dataset.training_arrays(ds, feat, [r])
    cfg = small_fit(rp.gp, h)
    log(f"s1: {names[e]}, GP ({cfg.kind}) on steps 0-{h - 1}, tested on {h}-{T - 1}")
    model, gm = fit_rows(rp, X[:h], Y[:h], cfg, [r], key_rows={"row": r, "steps": [0, h]})
    mu, sd, acc = open_loop(model, X[h:], Y[h:])
    acc_tr = training.gp_accuracy(model, X[:h], Y[:h])
    # the GPC in closed loop over the second half, from the MPC's state at step h
    envs = build_envs(rp)
    one = pick(rp, envs, [e])
    shifted = scenarios.time_shift(one, jnp.array([h]), rp.scenario.dt, rp.robot)._replace(
        x0=jnp.asarray(ds.x[r, h])[None]
    )
    runs = loops.closed_loops(rp, model, ds.cost[r, :h], shifted, feat, rp.gpc, T - h, supervised=False)
    mpc_cost = float(ds.cost[r, h:].sum() + final_cost(ds, r))
    x_mpc = dataset.path(ds, r)[h:]
    mpc_dmin = float(np.linalg.norm(x_mpc[:-1, :2] - ds.obstacle[r, h:, :2], axis=1).min())
    g = runs["gpc"]
    m = {
        "env": names[e],
        "t_meet": float(np.asarray(one.t_meet)[0]),
        "train_steps": h,
        "test_steps": T - h,
        "gp_kind": cfg.kind,
        "train_nrmse": acc_tr["test_nrmse"],
        **{f"test_{k.removeprefix('test_')}": v for k, v in acc.items()},
        "mpc_cost_second_half": mpc_cost,
        "gpc_cost_second_half": float(g["total_cost"][0]),
        "cost_ratio": float(g["total_cost"][0] / mpc_cost),
        "mpc_min_obstacle_distance": mpc_dmin,
        "gpc_min_obstacle_distance": float(g["min_obstacle_distance"][0]),
        "gpc_collision": bool(g["collision"][0]),
    }
    log(
        f"s1: held-out half NRMSE {acc['test_nrmse']:.3f} (first half {acc_tr['test_nrmse']:.3f}), "
        f"coverage {acc['test_coverage_2sigma']:.3f}; closed loop GPC/MPC {m['cost_ratio']:.3f}, "
        f"collision {m['gpc_collision']}"
    )
    update_metrics(run_dir, "gp", {**gm, **acc})
    update_metrics(run_dir, "s1", m)
    if rp.figures:
        figs = run_dir / "figures"
        mu_all, sd_all, _ = open_loop(model, X, Y)
        torque_figure(
            figs / "s1_torques.png",
            ds.time,
            Y,
            mu_all,
            sd_all,
            f"s1: {names[e]}, trained on the first half",
            vlines=[(ds.time[h], "end of training data")],
        )
        plots.environment(
            np.asarray(shifted.ref[0, : T - h + 1]),
            np.asarray(shifted.obstacle[0, : T - h + 1]),
            {"MPC": x_mpc, "GPC": np.asarray(runs["rec_gpc"].x[0])},
            f"s1: second half of {names[e]}",
            figs / "s1_closed_loop.png",
            rp.scenario.collision_radius,
        )
    lines = [f"Environment `{names[e]}`; GP ({cfg.kind}/{cfg.kernel}) trained on steps 0–{h - 1}.", ""]
    lines += report.kv(m) + report.figure("s1_torques") + report.figure("s1_closed_loop")
    write_report(run_dir, "s1: train on the first half, test on the second", lines)
    return {"s1": m, "gp": gm}


def s2(rp: RunParams, run_dir: Path) -> dict:
    """Train in one environment, test in a slightly modified copy of it (Fig. s2)."""
    ds, _ = dataset_stage(rp, run_dir, figures=False)
    names = scenarios.env_names(rp.scenario)
    r = env_row(ds, rp, rp.experiment.env)
    e = int(ds.env_id[r])
    feat = rp.features
    Xtr, Ytr = dataset.training_arrays(ds, feat, [r])
    spec_m = dataclasses.replace(dataset_spec(rp), envs=(e,), modified_seed=rp.seed + 1)
    log(f"s2: {names[e]}; MPC data in its modified copy ({spec_m.key})")
    ds_m = dataset.generate(
        spec_m, rp.cache_dir / "datasets", chunk_steps=rp.chunk_steps, watchdog=rp.watchdog, refresh=rp.refresh_cache
    )
    Xte, Yte = dataset.training_arrays(ds_m, feat)
    cfg = small_fit(rp.gp, len(Xtr))
    model, gm = fit_rows(rp, Xtr, Ytr, cfg, [r])
    mu, sd, acc = open_loop(model, Xte, Yte)
    env_m = spec_m.make_envs()
    runs = loops.closed_loops(rp, model, ds.cost[r], env_m, feat, rp.gpc, lookahead=False, filtered=False)
    rows = closed_loop_rows(names, ds_m, [0], runs)
    m = {**rows[0], "modified_seed": rp.seed + 1, "gp_kind": cfg.kind, **acc}
    log(
        f"s2: modified env NRMSE {acc['test_nrmse']:.3f}, coverage {acc['test_coverage_2sigma']:.3f}; "
        f"closed loop GPC/MPC {rows[0]['cost_ratio']:.3f}, collision {rows[0]['gpc_collision']}"
    )
    update_metrics(run_dir, "gp", {**gm, **acc})
    update_metrics(run_dir, "s2", m)
    if rp.figures:
        figs = run_dir / "figures"
        torque_figure(figs / "s2_torques.png", ds_m.time, Yte, mu, sd, f"s2: trained on {names[e]}, tested modified")
        x_m = dataset.path(ds_m, 0)
        x_orig = dataset.path(ds, r)
        plots.environment(
            ds_m.ref[0, :, 0],
            ds_m.obstacle[0],
            {"MPC (modified)": x_m, "GPC (modified)": np.asarray(runs["rec_gpc"].x[0]), "MPC (training env)": x_orig},
            f"s2: {names[e]} modified (seed {rp.seed + 1})",
            figs / "s2_closed_loop.png",
            rp.scenario.collision_radius,
        )
    lines = [f"Trained on `{names[e]}` (all steps), tested on its modified copy.", ""]
    lines += report.kv(m) + report.figure("s2_torques") + report.figure("s2_closed_loop")
    write_report(run_dir, "s2: train in one environment, test in a modified one", lines)
    return {"s2": m, "gp": gm}


def s5(rp: RunParams, run_dir: Path) -> dict:
    """Train on six environments, test on four unseen ones (Fig. s5)."""
    ds, _ = dataset_stage(rp, run_dir, figures=False)
    names = scenarios.env_names(rp.scenario)
    ep = rp.experiment
    if ep.n_train + ep.n_test > ds.n_envs:
        raise ValueError(f"experiment.n_train + n_test = {ep.n_train + ep.n_test} exceeds the {ds.n_envs} environments")
    chosen = np.random.default_rng(rp.seed).choice(ds.n_envs, ep.n_train + ep.n_test, replace=False)
    train, test = np.sort(chosen[: ep.n_train]), np.sort(chosen[ep.n_train :])
    feat = rp.features
    Xtr, Ytr = dataset.training_arrays(ds, feat, train)
    Xte, Yte = dataset.training_arrays(ds, feat, test)
    cfg = small_fit(rp.gp, len(Xtr))
    log(f"s5: GP ({cfg.kind}) on {len(train)} environments, tested on {len(test)}")
    model, gm = fit_rows(rp, Xtr, Ytr, cfg, train)
    mu, sd, acc = open_loop(model, Xte, Yte)
    envs = build_envs(rp)
    test_envs = pick(rp, envs, ds.env_id[test])
    runs = loops.closed_loops(rp, model, ds.cost[train], test_envs, feat, rp.gpc, lookahead=False, filtered=False)
    rows = closed_loop_rows(names, ds, test, runs)
    cl = closed_loop_summary(rows)
    m = {
        "train_envs": [names[int(i)] for i in ds.env_id[train]],
        "test_envs": [names[int(i)] for i in ds.env_id[test]],
        "gp_kind": cfg.kind,
        **acc,
    }
    log(
        f"s5: unseen NRMSE {acc['test_nrmse']:.3f}, coverage {acc['test_coverage_2sigma']:.3f}; closed loop "
        f"GPC/MPC median {cl['cost_ratio_median']:.3f}, {cl['gpc_collisions']} collisions"
    )
    update_metrics(run_dir, "gp", {**gm, **acc})
    update_metrics(run_dir, "closed_loop", cl)
    update_metrics(run_dir, "s5", {**m, "rows": rows})
    if rp.figures:
        T = ds.n_steps
        torque_figure(
            run_dir / "figures" / "s5_torques.png",
            np.arange(len(Yte), dtype=float),
            Yte,
            mu,
            sd,
            f"s5: trained on {len(train)} environments, tested on {len(test)} unseen ones",
            vlines=[(k * T, "next environment") for k in range(1, len(test))],
            xlabel="test step (the unseen environments one after another)",
        )
    lines = [
        f"Trained on {', '.join(f'`{n}`' for n in m['train_envs'])}; tested on "
        f"{', '.join(f'`{n}`' for n in m['test_envs'])}.",
        "",
        *report.kv({k: v for k, v in m.items() if not k.endswith("_envs")}),
        "## Closed loop on the unseen environments",
        "",
        *report.table(ROW_HEADERS, [row_cells(r) for r in rows]),
        *report.figure("s5_torques"),
    ]
    write_report(run_dir, "s5: train on six environments, test on four unseen ones", lines)
    return {"s5": m, "gp": gm, "closed_loop": cl}


def table3(rp: RunParams, run_dir: Path) -> dict:
    """Closed-loop total costs of MPC and GPC in six environments (Table III)."""
    ds, _ = dataset_stage(rp, run_dir, figures=False)
    names = scenarios.env_names(rp.scenario)
    train, test, model, gm = split_fit(rp, ds)
    ep = rp.experiment
    rng = np.random.default_rng(rp.seed)
    seen = np.sort(rng.choice(train, min(ep.n_seen, len(train)), replace=False))
    held = np.sort(rng.choice(test, min(ep.n_heldout, len(test)), replace=False))
    rows_ds = np.concatenate([seen, held])
    envs = build_envs(rp)
    runs = loops.closed_loops(
        rp,
        model,
        ds.cost[train],
        pick(rp, envs, ds.env_id[rows_ds]),
        rp.features,
        rp.gpc,
        lookahead=False,  # the rows report the paper's supervisor only
        filtered=False,
    )
    rows = closed_loop_rows(names, ds, rows_ds, runs)
    for i, r in enumerate(rows):
        r["seen_in_training"] = i < len(seen)
    out = {"rows": rows}
    for label, part in (("seen", rows[: len(seen)]), ("heldout", rows[len(seen) :])):
        if part:
            out[label] = closed_loop_summary(part)
            log(
                f"table3 ({label}): GPC/MPC median {out[label]['cost_ratio_median']:.3f}, "
                f"{out[label]['gpc_collisions']} collisions; supervisor median "
                f"{out[label]['supervised_cost_ratio_median']:.3f}"
            )
    update_metrics(run_dir, "gp", gm)
    update_metrics(run_dir, "table3", out)
    lines = [
        f"GP: {rp.gp.kind}/{rp.gp.kernel} trained on {len(train)} environments ({rp.gpc.split} split, seed {rp.seed}); "
        f"{len(seen)} environments seen in training, {len(held)} held out.",
        "",
        *report.table(
            ["seen", *ROW_HEADERS, "supervisor collision"],
            [[r["seen_in_training"], *row_cells(r), r["supervised_collision"]] for r in rows],
        ),
    ]
    write_report(run_dir, "Table III: closed-loop total cost of MPC and GPC", lines)
    return {"table3": out, "gp": gm}


def timing_paths(rp: RunParams, model, rows: list, spm, n: int, run_dir: Path) -> dict[str, float]:
    """Per-step ms (mean, median, std) of every way to compute a GPC decision, each along its own
    closed loop in the environments ``rows``: the compiled JAX decision with each variance path
    (``gpc_var_<path>_step_ms_*``), the approximate float32 mean alone
    (:func:`gpcjax.controller.with_float32_mean`, ``gpc_f32mean_step_ms_*``), the mean only through
    the barrier filter (with ``gpc.barrier``: :mod:`gpcjax.barrier`, ``gpc_barrier_step_ms_*``), the numpy-only runtime
    mean only and with exact variance (``numpy_step_ms_*``, ``numpy_var_exact_step_ms_*``), and our
    MPC at 3 iterations (``mpc_iters3_step_ms_*``) beside its default."""
    from gpcjax.runtime import NumpyController

    out: dict[str, float] = {}

    def put(name, ms):
        out.update({f"{name}_step_ms_mean": float(ms.mean()), f"{name}_step_ms_median": float(np.median(ms))})
        out[f"{name}_step_ms_std"] = float(ms.std())

    ctrls = {
        v: controller.from_model(model, rp.features, rp.tau_max, v, rp.gpc.variance_rank)
        for v in controller.VARIANCE_PATHS
    }
    for v, c in ctrls.items():
        dec = controller.compile_decide(c, True, spm.preview + 1)
        put(f"gpc_var_{v}", timing.time_decider(dec, rows, rp.robot, spm, n)[0])
    dec = controller.compile_decide(controller.with_float32_mean(ctrls["exact"]), False, spm.preview + 1)
    put("gpc_f32mean", timing.time_decider(dec, rows, rp.robot, spm, n)[0])
    if rp.gpc.barrier:
        dec = loops.filtered_decide(rp, ctrls["exact"], rp.gpc, spm.preview + 1)
        put("gpc_barrier", timing.time_decider(dec, rows, rp.robot, spm, n)[0])
    npc = NumpyController.load(controller.export_npz(ctrls["exact"], run_dir / "gpc_controller.npz"))
    for name, var in (("numpy", False), ("numpy_var_exact", True)):
        dec = lambda x, r, o, var=var: npc.decide(x, r, o, var)  # noqa: E731
        put(name, timing.time_decider(dec, rows, rp.robot, spm, n, as_numpy=True)[0])
    pol = mpc.mpc_policy(rp.mpc._replace(iters=3))
    put(
        "mpc_iters3",
        timing.time_policy(pol, (rp.robot, rp.cost), rows, rp.robot, spm, n)[0],
    )
    return out


def timing_exp(rp: RunParams, run_dir: Path) -> dict:
    """Per-step compute of MPC (ours and SLSQP) and GPC, one environment at a time (Tables I–II)."""
    ds, _ = dataset_stage(rp, run_dir, figures=False)
    train, test, model, gm = split_fit(rp, ds)
    envs = build_envs(rp)
    k = min(rp.gpc.timing_envs, len(test))
    n = min(rp.gpc.timing_steps, ds.n_steps)
    picked = pick(rp, envs, ds.env_id[test[:k]])
    rows = [loops.row(picked, i) for i in range(k)]
    log(f"timing: MPC and GPC, {n} steps in each of {k} held-out environments, one at a time")
    t0 = time.perf_counter()
    ts = evaluation.timing_runs(rp, model, rp.features, rows, n, dataclasses.replace(rp.gpc, barrier=False))
    t_m, t_g, t_v = ts["mpc"], ts["gpc"], ts["gpc_var"]
    per_m, per_g = t_m.reshape(k, n).sum(1) / 1000, t_g.reshape(k, n).sum(1) / 1000
    tm, tg = timing.summary(t_m), timing.summary(t_g)
    out = {
        "mpc_step_ms_mean": tm["mean"],
        "mpc_step_ms_std": tm["std"],
        "gpc_step_ms_mean": tg["mean"],
        "gpc_step_ms_std": tg["std"],
        "speedup_mean": tm["mean"] / tg["mean"],
        "mpc_step_ms_median": tm["median"],
        "mpc_step_ms_p99": tm["p99"],
        "gpc_step_ms_median": tg["median"],
        "gpc_step_ms_p99": tg["p99"],
        "gpc_variance_step_ms_mean": float(t_v.mean()),
        "gpc_variance_step_ms_std": float(t_v.std()),
        "envs_timed": k,
        "steps_per_env": n,
        "mpc_scenario_s_mean": float(per_m.mean()),
        "mpc_scenario_s_std": float(per_m.std()),
        "gpc_scenario_s_mean": float(per_g.mean()),
        "gpc_scenario_s_std": float(per_g.std()),
    }
    samples = {"MPC (JAX Gauss-Newton)": t_m, "GPC": t_g}
    spm = loops.sim_params(rp, rp.features)
    out.update(timing_paths(rp, model, rows, spm, n, run_dir))
    k_s = min(rp.experiment.slsqp_envs, k)
    slsqp_rows = []
    if k_s:
        # SLSQP at scipy's default tolerance (the keys without a suffix) and at the tight one of the reference
        for tag, ftol in (("", 1e-6), ("_tight", slsqp.SLSQP_FTOL)):
            log(f"timing: the SLSQP MPC (the paper's solver, ftol {ftol:g}), {n} steps in each of {k_s} environments")
            t_s = np.concatenate(
                [timing.time_slsqp(rp.mpc, rp.robot, rp.cost, rows[i], spm, n, ftol=ftol) for i in range(k_s)]
            )
            ts = timing.summary(t_s)
            out.update(
                {
                    f"slsqp{tag}_ftol": ftol,
                    f"slsqp{tag}_step_ms_mean": ts["mean"],
                    f"slsqp{tag}_step_ms_std": ts["std"],
                    f"slsqp{tag}_step_ms_median": ts["median"],
                    f"speedup{tag}_vs_slsqp_mean": ts["mean"] / tg["mean"],
                }
            )
            samples[f"MPC (SLSQP, ftol {ftol:g})"] = t_s
            slsqp_rows.append([f"MPC (SLSQP, ftol {ftol:g})", ts["mean"], ts["std"], ts["median"], ts["p99"]])
        out["slsqp_envs_timed"] = k_s
    log(
        f"timing: MPC {tm['mean']:.3f} ± {tm['std']:.3f} ms, GPC {tg['mean']:.4f} ± {tg['std']:.4f} ms per step "
        f"({out['speedup_mean']:.1f}x)"
        + (
            f"; SLSQP {out['slsqp_step_ms_mean']:.1f} ms at scipy's default tolerance "
            f"({out['speedup_vs_slsqp_mean']:.0f}x), {out['slsqp_tight_step_ms_mean']:.1f} ms at ftol 1e-12"
            if k_s
            else ""
        )
        + f" [{time.perf_counter() - t0:.0f} s]"
    )
    update_metrics(run_dir, "gp", gm)
    update_metrics(run_dir, "timing", out)
    if rp.figures:
        plots.histogram(
            samples,
            "per-step decision time (ms)",
            run_dir / "figures" / "timing_hist.png",
            "one environment at a time, compile excluded",
        )
        plots.histogram(
            {"MPC (JAX)": per_m, "GPC": per_g},
            f"compute per scenario of {n} steps (s)",
            run_dir / "figures" / "timing_per_scenario.png",
            "Table I analogue",
        )
    edges = np.unique(np.quantile(np.concatenate([per_m, per_g]), np.linspace(0, 1, 6)))
    hist = [
        [f"{a:.4f}–{b:.4f}", int(np.sum((per_m >= a) & (per_m <= b))), int(np.sum((per_g >= a) & (per_g <= b)))]
        for a, b in zip(edges[:-1], edges[1:])
    ]
    lines = [
        f"Decision time per control step (features/GP prediction or the MPC solve), {n} steps in each of {k} "
        "held-out environments, stepped from Python one environment at a time; compilation excluded.",
        "",
        "## Per step (ms), Table II analogue",
        "",
        *report.table(
            ["controller", "mean", "std", "median", "p99"],
            [
                ["MPC (JAX)", tm["mean"], tm["std"], tm["median"], tm["p99"]],
                ["GPC", tg["mean"], tg["std"], tg["median"], tg["p99"]],
            ]
            + slsqp_rows,
        ),
        "## Every way to decide (ms per step, each along its own closed loop)",
        "",
        *report.table(
            ["decision", "mean", "std", "median"],
            [
                [label, out[f"{key}_step_ms_mean"], out[f"{key}_step_ms_std"], out[f"{key}_step_ms_median"]]
                for label, key in (
                    ("MPC (JAX), 3 iterations", "mpc_iters3"),
                    *((f"GPC JAX, mean + variance {v}", f"gpc_var_{v}") for v in controller.VARIANCE_PATHS),
                    ("GPC JAX, float32 mean only (approximate)", "gpc_f32mean"),
                    *((("GPC JAX, mean only + barrier filter", "gpc_barrier"),) if rp.gpc.barrier else ()),
                    ("GPC numpy runtime, mean only", "numpy"),
                    ("GPC numpy runtime, mean + exact variance", "numpy_var_exact"),
                )
            ],
        ),
        "## Per scenario (s), Table I analogue",
        "",
        *report.table(["time range (s)", "MPC", "GPC"], hist),
        *report.kv(out),
        *report.figure("timing_hist"),
        *report.figure("timing_per_scenario"),
    ]
    write_report(run_dir, "Timing: MPC vs GPC per step", lines)
    return {"timing": out, "gp": gm}


def showcase(rp: RunParams, run_dir: Path) -> dict:
    """The GPC's paths in the paper's two showcased environments beside the MPC's."""
    ds, _ = dataset_stage(rp, run_dir, figures=False)
    names = scenarios.env_names(rp.scenario)
    train, test, model, gm = split_fit(rp, ds)
    present = [n for n in SHOWCASE if n in names and names.index(n) in ds.env_id]
    if not present:
        raise ValueError(f"showcase: none of {list(SHOWCASE)} is in the data set (see scenario.trajectories)")
    rows_ds = np.array([env_row(ds, rp, n) for n in present])
    envs = build_envs(rp)
    runs = loops.closed_loops(
        rp,
        model,
        ds.cost[train],
        pick(rp, envs, ds.env_id[rows_ds]),
        rp.features,
        rp.gpc,
        lookahead=False,  # the rows report the paper's supervisor only
        filtered=False,
    )
    rows = closed_loop_rows(names, ds, rows_ds, runs)
    for r, i in zip(rows, rows_ds):
        r["seen_in_training"] = bool(i in train)
    for i, (n, r) in enumerate(zip(present, rows)):
        log(f"showcase {n} ({'seen' if r['seen_in_training'] else 'held out'}): GPC/MPC {r['cost_ratio']:.3f}")
        if rp.figures:
            x_mpc = dataset.path(ds, rows_ds[i])
            plots.environment(
                ds.ref[rows_ds[i], :, 0],
                ds.obstacle[rows_ds[i]],
                {"MPC": x_mpc, "GPC": np.asarray(runs["rec_gpc"].x[i]), "supervisor": np.asarray(runs["rec_sup"].x[i])},
                f"{n} ({'seen in training' if r['seen_in_training'] else 'held out'})",
                run_dir / "figures" / f"showcase_{n.replace('|', '_vs_')}.png",
                rp.scenario.collision_radius,
            )
    update_metrics(run_dir, "gp", gm)
    update_metrics(run_dir, "showcase", {"rows": rows})
    lines = [*report.table(["seen", *ROW_HEADERS], [[r["seen_in_training"], *row_cells(r)] for r in rows])]
    for n in present:
        lines += report.figure(f"showcase_{n.replace('|', '_vs_')}", n)
    write_report(run_dir, "Showcase: GPC beside MPC in the paper's two environments", lines)
    return {"showcase": {"rows": rows}, "gp": gm}


EXPERIMENTS: dict[str, Callable[[RunParams, Path], dict]] = {
    "s1": s1,
    "s2": s2,
    "s5": s5,
    "table3": table3,
    "timing": timing_exp,
    "showcase": showcase,
}


def run(rp: RunParams, run_dir: Path) -> dict:
    """Run the paper experiment ``rp.experiment.name`` into ``run_dir``."""
    t0 = time.perf_counter()
    out = EXPERIMENTS[rp.experiment.name](rp, Path(run_dir))
    log(f"{rp.experiment.name} done in {time.perf_counter() - t0:.1f} s -> {run_dir}")
    return out
