"""The default pipeline: environments → closed loops → report.

Stages write into ``run_dir``: ``figures/*.png``, ``metrics.json`` (only computed keys) and
``report.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gpcjax import dataset, plots, scenarios, sim
from gpcjax.config import RunParams
from gpcjax.experiments import report
from gpcjax.policies import TRACKER, TrackerParams
from gpcjax.runio import update_metrics, write_text


def log(msg: str) -> None:
    print(f"[gpcjax {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def build_envs(rp: RunParams) -> scenarios.Envs:
    envs = scenarios.make_envs(rp.scenario, rp.robot)
    if rp.envs is not None:
        envs = scenarios.select(envs, rp.envs, rp.scenario)
    return envs


def scenario_stage(rp: RunParams, envs: scenarios.Envs, run_dir: Path) -> dict:
    """Figures of the references and an environment; the obstacle-interaction share."""
    sp = rp.scenario
    d_min = np.asarray(scenarios.obstacle_interaction(envs, sp))
    share = float(np.mean(d_min < sp.collision_radius))
    log(
        f"{envs.n_envs} environments, {sp.n_steps} steps each; obstacle within "
        f"{sp.collision_radius} m of the reference in {100 * share:.0f}% of them"
    )
    metrics = {"n_envs": envs.n_envs, "n_steps": sp.n_steps, "obstacle_interaction_share": share}
    if rp.figures:
        n = sp.n_steps + 1
        refs = [
            np.asarray(scenarios.reference(t, sp.dt, sp.n_steps, 0, sp.duration)) for t in scenarios._trajectories(sp)
        ]
        plots.trajectories(refs, sp.trajectories, run_dir / "figures" / "trajectories.png")
        # a baseline closed loop (the feedback-linearising tracker, which ignores the obstacle)
        spm = sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=0, tau_max=rp.tau_max)
        rec = sim.rollout(TRACKER, TrackerParams(robot=rp.robot), envs, rp.robot, rp.cost, spm)
        names = scenarios.env_names(sp)
        e0 = 0
        plots.environment(
            np.asarray(envs.ref[e0, :n]),
            np.asarray(envs.obstacle[e0, :n]),
            {"tracker (ignores obstacle)": np.asarray(rec.x[e0])},
            f"environment {int(envs.env_id[e0])}: {names[int(envs.env_id[e0])]}",
            run_dir / "figures" / "environment_0.png",
            sp.collision_radius,
        )
        s = sim.summarize(rec, sp.collision_radius)
        metrics["tracker_tracking_rmse_mean"] = float(np.mean(s["tracking_rmse"]))
    update_metrics(run_dir, "scenario", metrics)
    return metrics


SHOWCASE = ("ellipse_1|lemniscate_1", "sine_1|ellipse_1")  # the paper's Figs. env_5 and env_2


def dataset_spec(rp: RunParams) -> dataset.DatasetSpec:
    return dataset.DatasetSpec(
        robot=rp.robot,
        scenario=rp.scenario,
        cost=rp.cost,
        mpc=rp.mpc,
        envs=None if rp.envs is None else tuple(rp.envs),
    )


def dataset_stage(rp: RunParams, run_dir: Path, figures: bool | None = None) -> tuple[dataset.Dataset, dict]:
    """Generate (or reuse) the MPC data set; its quality metrics and (unless ``figures`` is
    False; default ``rp.figures``) figures."""
    spec = dataset_spec(rp)
    log(f"MPC data set {spec.key}: {rp.mpc.solver}, horizon {rp.mpc.horizon}, {rp.scenario.n_steps} steps")
    folder = rp.cache_dir / "datasets" / spec.key
    ds = dataset.generate(
        spec, rp.cache_dir / "datasets", chunk_steps=rp.chunk_steps, watchdog=rp.watchdog, refresh=rp.refresh_cache
    )
    # reused also when another job built it while this one waited on its lock
    reused = not dataset.made_by_this_process(folder)
    man = dataset.manifest(folder)
    # seconds: the wall time of the run that generated it (this one unless reused)
    metrics = dataset.summary_metrics(ds, man.get("wall_seconds_this_run"))
    metrics["reused"] = reused
    metrics["solve_ms_per_step_median"] = float(np.median(ds.solve_ms))
    metrics["converged_share"] = float(ds.converged.mean())
    metrics["mpc_total_cost_mean"] = float(ds.total_cost.mean())  # every cost ratio's denominator
    metrics["fallback_steps"] = int(ds.fallback.sum())
    from gpcjax.runio import write_json

    write_json(run_dir / "dataset.json", {"path": str(folder), **man})
    names = scenarios.env_names(rp.scenario)
    bad = [names[int(e)] for e in ds.env_id[ds.collision]]
    log(
        f"MPC: {metrics['mpc_collisions']} collisions{(' in ' + ', '.join(bad)) if bad else ''}; "
        f"tracking RMSE mean {metrics['mpc_tracking_rmse_mean']:.3f} m; "
        f"min obstacle distance {metrics['mpc_min_obstacle_distance']:.3f} m"
    )
    if rp.figures if figures is None else figures:
        figs = run_dir / "figures"
        for name in SHOWCASE:
            if name in names and names.index(name) in ds.env_id:
                r = int(np.nonzero(ds.env_id == names.index(name))[0][0])
                x = dataset.path(ds, r)
                plots.environment(
                    ds.ref[r, :, 0],
                    ds.obstacle[r],
                    {"MPC": x},
                    f"MPC: {name}",
                    figs / f"mpc_{name.replace('|', '_vs_')}.png",
                    rp.scenario.collision_radius,
                )
        plots.env_grid(
            ds.ref[:, :, 0],
            ds.obstacle,
            ds.x,
            [names[int(e)] for e in ds.env_id],
            figs / "mpc_all_envs.png",
            ds.collision,
        )
    update_metrics(run_dir, "dataset", metrics)
    return ds, metrics


def gpc_stage(rp: RunParams, ds: dataset.Dataset, envs: scenarios.Envs, run_dir: Path) -> dict:
    """GP fit on the training environments, GPC and supervisor on held-out ones, timing."""
    from gpcjax import controller
    from gpcjax.experiments import closed_loop

    res = closed_loop.evaluate(rp, ds, envs, rp.gp, rp.features, rp.gpc, dataset_spec(rp).key, log=log)
    ctrl = closed_loop.make_controller(rp, res["model"], rp.features, rp.gpc)
    extra = {"dataset": dataset_spec(rp).key, "train_rows": res["train"].tolist()}
    controller.save(res["model"], ctrl, run_dir / "gp_checkpoint", extra)  # controller.restore() runs it
    controller.export_npz(ctrl, run_dir / "gpc_controller.npz")  # for gpcjax.runtime (numpy only)
    for k in ("gp", "closed_loop", "timing"):
        if k in res:  # no timing with gpc.timing_envs=0
            update_metrics(run_dir, k, res[k])
    if rp.figures:
        figs = run_dir / "figures"
        names = scenarios.env_names(rp.scenario)
        test = res["test"]
        r = int(test[0])
        e = int(ds.env_id[r])
        rec = res["rec_gpc"]
        x_mpc = dataset.path(ds, r)
        plots.environment(
            ds.ref[r, :, 0],
            ds.obstacle[r],
            {"MPC": x_mpc, "GPC": np.asarray(rec.x[0])},
            f"held-out env {e}: {names[e]}",
            figs / "gpc_vs_mpc_heldout.png",
            rp.scenario.collision_radius,
        )
        t = ds.time
        sd = np.sqrt(np.asarray(rec.info["var"][0]))
        plots.time_series(
            t,
            [
                ("τ1 (N·m)", {"MPC": ds.tau[r, :, 0], "GPC": np.asarray(rec.tau[0, :, 0])}),
                ("τ2 (N·m)", {"MPC": ds.tau[r, :, 1], "GPC": np.asarray(rec.tau[0, :, 1])}),
                ("GP variance", {"τ1": sd[:, 0] ** 2, "τ2": sd[:, 1] ** 2}),
            ],
            figs / "gpc_torques_heldout.png",
            f"held-out env {e}: {names[e]} (GPC in closed loop)",
        )
        if "t_mpc" in res:
            plots.histogram(
                {"MPC": res["t_mpc"], "GPC": res["t_gpc"]},
                "per-step compute (ms)",
                figs / "timing_hist.png",
                "per-step compute, one environment at a time",
            )
    return res


def run(rp: RunParams, run_dir: Path) -> dict:
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    envs = build_envs(rp)
    out = {"scenario": scenario_stage(rp, envs, run_dir)}
    ds, out["dataset"] = dataset_stage(rp, run_dir)
    res = gpc_stage(rp, ds, envs, run_dir)
    out.update({k: res[k] for k in ("gp", "closed_loop", "timing") if k in res})
    second = rp.gpc.second_split
    if second is not None and second != rp.gpc.split:
        from gpcjax.experiments import closed_loop

        res2 = closed_loop.evaluate(
            rp, ds, envs, rp.gp, rp.features, rp.gpc, dataset_spec(rp).key, split=second, with_timing=False, log=log
        )
        for k in ("gp", "closed_loop"):
            out[f"{k}_{second}"] = res2[k]
            update_metrics(run_dir, f"{k}_{second}", res2[k])
    lines = ["# gpcjax run", "", f"experiment: `{rp.experiment.name}`", "", "## Scenario", ""]
    lines += report.kv(out["scenario"]) + report.figure("trajectories") + report.figure("environment_0")
    lines += ["## MPC data set", "", *report.kv(out["dataset"]), *report.figure("mpc_all_envs")]
    for n in SHOWCASE:
        lines += report.figure(f"mpc_{n.replace('|', '_vs_')}")
    for sec in ("gp", "closed_loop", "timing"):
        if sec in out:
            lines += [f"## {sec}", "", *report.kv(out[sec])]
    if second is not None and f"closed_loop_{second}" in out:
        lines += [f"## The {second} split", ""]
        lines += report.table(
            [
                "split",
                "held-out envs",
                "GP NRMSE",
                "±2σ coverage",
                "GPC/MPC median",
                "GPC/MPC p90",
                "GPC collisions",
                "supervisor GPC share",
                "supervisor/MPC median",
                "supervisor collisions",
                "GPC + barrier/MPC median",
                "GPC + barrier collisions",
            ],
            [
                [
                    c["split"],
                    c["test_envs"],
                    g["test_nrmse"],
                    g["test_coverage_2sigma"],
                    c["cost_ratio_median"],
                    c["cost_ratio_p90"],
                    c["gpc_collisions"],
                    c["supervised_gpc_share"],
                    c["supervised_cost_ratio_median"],
                    c["supervised_collisions"],
                    c.get("barrier_cost_ratio_median", "—"),
                    c.get("barrier_collisions", "—"),
                ]
                for g, c in ((out["gp"], out["closed_loop"]), (out[f"gp_{second}"], out[f"closed_loop_{second}"]))
            ],
        )
    for name in ("gpc_vs_mpc_heldout", "gpc_torques_heldout", "timing_hist"):
        if (run_dir / "figures" / f"{name}.png").exists():
            lines += report.figure(name)
    write_text(run_dir / "report.md", "\n".join(lines))
    log(f"done in {time.perf_counter() - t0:.1f} s -> {run_dir}")
    return out
