"""The stages every experiment shares: the environments, the scenario figures and the MPC data set
(generated, or reused from the cache)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gpcjax import dataset, plots, scenarios, sim
from gpcjax.config import RunParams
from gpcjax.runio import update_metrics, write_json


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
        refs = [
            np.asarray(scenarios.reference(t, sp.dt, sp.n_steps, 0, sp.duration)) for t in scenarios._trajectories(sp)
        ]
        plots.trajectories(refs, sp.trajectories, run_dir / "figures" / "trajectories.png")
    if rp.figures and rp.robot.tracker is not None:
        # a baseline closed loop (the robot's tracker, which ignores the obstacle)
        n = sp.n_steps + 1
        spm = sim.SimParams(dt=sp.dt, n_steps=sp.n_steps, preview=0, tau_max=rp.tau_max)
        policy, params = rp.robot.tracker(rp.robot.params)
        rec = sim.rollout(policy, params, envs, rp.robot, rp.cost, spm)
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
    # absolute, so the run folder can be read from any directory
    write_json(run_dir / "dataset.json", {"path": str(folder.resolve()), "key": spec.key, **man})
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
